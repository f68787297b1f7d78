"""Command-line flags generated from config dataclasses, and configs built from the flags given.

Every field of a config becomes one flag named by its dotted path (``ppo.init_log_std`` is
``--ppo.init-log-std``), parsed as its annotation says (a bool is ``--x`` / ``--no-x``, a tuple
takes several values, ``X | None`` also takes ``none``), its --help the docstring under the field
(DESIGN section 8: CleanRL's ``Args``). A flag has no argparse default: one that is not given
leaves its field to the layer below. A service's config is built in layers, each over the last:

    dataclass defaults < --config FILE < flags given < --set FIELD.PATH=VALUE

(`services.learner.service` puts its ``--recipe`` between the file and the flags).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import types
import typing
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from shared.configs import field_docs, merge, nest, parse_setting, replace_fields

Config = TypeVar("Config")
DEST = "field:"
"""Prefix of the argparse destinations of field flags: ``field:ppo.gamma``."""
_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Flag:
    """How one field's flag differs from the generated one."""

    aliases: tuple[str, ...] = ()
    """More option strings for it, e.g. the short ``--gamma`` beside ``--ppo.gamma``."""
    choices: Sequence[Any] | None = None
    """The values it accepts, where the annotation (a plain ``str``) does not list them."""
    parse: Callable[[str], Any] | None = None
    """What turns the text into the value, where the annotation's type does not."""
    note: str = ""
    """Said in --help after the field's docstring."""


def add_config_flags(
    parser: argparse.ArgumentParser,
    defaults: Any,
    flags: Mapping[str, Flag] | None = None,
    title: str | None = None,
) -> None:
    """Add one flag per field of ``defaults`` and of its sub-configs, a group per sub-config.

    ``flags`` customises fields by dotted path; naming a field that does not exist is an error.
    """
    flags = dict(flags or {})
    _add_group(parser, defaults, "", flags, title)
    if flags:
        raise ValueError(f"no such field for a flag: {', '.join(sorted(flags))}")


LAYERS = "the defaults < --config FILE < the flags given < --set FIELD.PATH=VALUE"
"""The order in which a service's config is built, as --help says it."""


def add_layer_flags(
    parser: argparse.ArgumentParser,
    name: str,
    layers: str = LAYERS,
    files: str = "",
    example: str = "",
) -> None:
    """Add --config FILE and --set FIELD.PATH=VALUE, the layers around the field flags.

    ``files`` says which files are such configs, ``example`` shows a setting, both for --help.
    """
    parser.usage = "%(prog)s [options] [--config FILE.json] [--FIELD.PATH VALUE ...]"
    parser.epilog = (
        f"Every {name} config field is a flag. The config is built in layers, each over the "
        f"last: {layers}; a field not given keeps the value of the layer below."
    )
    parser.add_argument(
        "--config",
        metavar="FILE.json",
        help=f"start from the {name} config in this JSON file{files}; keys that are no fields "
        "are named and skipped; the flags given win over it",
    )
    parser.add_argument(
        "--set",
        action="append",
        metavar="FIELD.PATH=VALUE",
        help="set any config field by its dotted path, the value as JSON (repeatable"
        + (f"; e.g. {example}" if example else "")
        + "); wins over every other flag",
    )


def given(args: argparse.Namespace) -> dict[str, Any]:
    """Return the fields that flags on the command line set, as a nested mapping."""
    values: dict[str, Any] = {}
    for dest, value in vars(args).items():
        if dest.startswith(DEST):  # lists become tuples in replace_fields
            values = merge(values, nest(dest[len(DEST) :], value))
    return values


def from_file(defaults: Config, path: str | Path | None) -> Config:
    """Return ``defaults`` with the fields of a JSON config file set; None: ``defaults``."""
    if path is None:
        return defaults
    data = json.loads(Path(path).read_text())
    names = {f.name for f in dataclasses.fields(defaults)}
    if extra := sorted(set(data) - names):
        _log.warning("%s: not %s fields, skipped: %s", path, type(defaults).__name__, extra)
    return replace_fields(defaults, {k: v for k, v in data.items() if k in names})


def with_settings(config: Config, args: argparse.Namespace) -> Config:
    """Return ``config`` with the --set FIELD.PATH=VALUE settings applied, the last one winning."""
    settings: dict[str, Any] = {}
    for text in args.set or []:
        settings = merge(settings, parse_setting(text))
    return replace_fields(config, settings)


def build_config(args: argparse.Namespace, defaults: Config) -> Config:
    """Return ``defaults`` under --config FILE, then the flags given, then --set."""
    return with_settings(replace_fields(from_file(defaults, args.config), given(args)), args)


def _add_group(
    parser: argparse.ArgumentParser,
    config: Any,
    prefix: str,
    flags: dict[str, Flag],
    title: str | None,
) -> None:
    """Add the flags of one config's plain fields as a group, then recurse into sub-configs."""
    cls = type(config)
    summary = (cls.__doc__ or "").strip().splitlines()[0]
    name = title or prefix.rstrip(".")
    group = parser.add_argument_group(f"{name} ({cls.__name__})" if name else cls.__name__, summary)
    hints, docs = typing.get_type_hints(cls), field_docs(cls)
    nested = []
    for field in dataclasses.fields(config):
        path, value = prefix + field.name, getattr(config, field.name)
        if dataclasses.is_dataclass(value):
            nested.append((value, path + "."))
            continue
        flag = flags.pop(path, Flag())
        options = [f"--{path.replace('_', '-')}", *flag.aliases]
        keywords = _parsing(hints[field.name], flag, path)
        help_text = " ".join(filter(None, [docs.get(field.name, ""), flag.note]))
        group.add_argument(
            *options,
            dest=DEST + path,
            default=argparse.SUPPRESS,
            help=f"{help_text} (default: {_shown(value)})".replace("%", "%%"),
            **keywords,
        )
    for value, path in nested:
        _add_group(parser, value, path, flags, None)


def _parsing(hint: Any, flag: Flag, path: str) -> dict[str, Any]:
    """Return add_argument's keywords that parse the field at ``path`` of this annotation."""
    optional = _is_union(hint) and type(None) in typing.get_args(hint)
    if _is_union(hint):
        (hint,) = [arg for arg in typing.get_args(hint) if arg is not type(None)]
    if hint is bool:
        return {"action": argparse.BooleanOptionalAction}
    origin, items = typing.get_origin(hint), typing.get_args(hint)
    choices = flag.choices
    if origin is typing.Literal:
        hint, choices = type(items[0]), choices or items
    nargs = None
    if origin is tuple:
        hint, nargs = items[0], ("+" if items[1:] == (Ellipsis,) else len(items))
    if hint not in (int, float, str):
        raise TypeError(f"no flag for {path}: fields of type {hint} are not supported")
    parse = flag.parse or hint
    keywords: dict[str, Any] = {"type": _or_none(parse) if optional else parse}
    if choices is not None:
        keywords["choices"] = tuple(choices)
    else:
        metavar = path.rpartition(".")[2].upper()
        keywords["metavar"] = f"{metavar}|none" if optional else metavar
    if nargs == "+":
        keywords.update(nargs="+", action="extend")  # --x A B, or --x A --x B
    elif nargs is not None:
        keywords["nargs"] = nargs
    return keywords


def _is_union(hint: Any) -> bool:
    """Return whether an annotation is ``X | Y`` or ``Optional[X]``."""
    return typing.get_origin(hint) in (typing.Union, types.UnionType)


def _or_none(parse: Callable[[str], Any]) -> Callable[[str], Any]:
    """Return a parser that reads ``none`` as None and anything else with ``parse``."""

    def parse_or_none(text: str) -> Any:
        return None if text.lower() == "none" else parse(text)

    parse_or_none.__name__ = getattr(parse, "__name__", "value")  # argparse's error names it
    return parse_or_none


def _shown(value: Any) -> str:
    """Return a default as --help shows it: tuples as their values, None as none."""
    if isinstance(value, tuple):
        return " ".join(map(str, value))
    return "none" if value is None else str(value) or '""'
