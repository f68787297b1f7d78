"""What every config dataclass shares: its fields' docstrings, overrides as nested mappings.

The standard library only (no torch, no MuJoCo): the command line reads configs through it.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import json
import textwrap
from collections.abc import Mapping
from functools import cache
from typing import Any


@cache
def field_docs(cls: type) -> dict[str, str]:
    """Return {field name: the string literal written under it} for a dataclass."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body
    docs = {}
    for node, after in zip(body, body[1:], strict=False):
        is_doc = isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant)
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and is_doc:
            docs[node.target.id] = " ".join(str(after.value.value).split())
    return docs


def replace_fields(config, overrides: Mapping[str, Any]):
    """Return a copy of a config dataclass with fields (and nested sub-config fields) set."""
    names = {f.name for f in dataclasses.fields(config)}
    changes = {}
    for name, value in overrides.items():
        if name not in names:
            raise ValueError(f"{type(config).__name__} has no field {name!r}")
        current = getattr(config, name)
        nested = dataclasses.is_dataclass(current) and isinstance(value, Mapping)
        if isinstance(current, tuple) and isinstance(value, list):  # as JSON spells a tuple
            value = tuple(value)
        changes[name] = replace_fields(current, value) if nested else value
    return dataclasses.replace(config, **changes)


def parse_setting(text: str) -> dict[str, Any]:
    """Parse ``a.b.c=VALUE`` (VALUE as JSON, else a string) into {"a": {"b": {"c": VALUE}}}."""
    path, sep, raw = text.partition("=")
    if not sep or not path:
        raise ValueError(f"a setting reads FIELD.PATH=VALUE, got {text!r}")
    try:
        value = json.loads(raw)
    except json.JSONDecodeError:
        value = raw
    return nest(path, value)


def nest(path: str, value: Any) -> dict[str, Any]:
    """Return ``a.b.c`` and VALUE as {"a": {"b": {"c": VALUE}}}."""
    for name in reversed(path.split(".")):
        value = {name: value}
    return value


def merge(base: Mapping[str, Any], extra: Mapping[str, Any]) -> dict[str, Any]:
    """Return base with extra merged in, nested mappings merged key by key."""
    out = dict(base)
    for key, value in extra.items():
        both = isinstance(value, Mapping) and isinstance(out.get(key), Mapping)
        out[key] = merge(out[key], value) if both else value
    return out
