"""Atomic learner checkpoints in safetensors + JSON, with fallback past corrupt ones.

A checkpoint of policy version V is two files in one directory (V zero-padded to 12 digits):

- ckpt-<V>.safetensors: model state (prefix "model.") and the optimiser's per-parameter tensors
  ("optimizer.<param index>.<name>", e.g. Adam's exp_avg, exp_avg_sq, step);
- ckpt-<V>.json: format, version, counters, model metadata, the optimiser's param_groups and
  non-tensor state, and the size and SHA-256 of the safetensors file.

Each file is written to a temporary name, fsynced and renamed; the JSON goes last, so a
checkpoint exists once its JSON does and a crash mid-save leaves the previous ones intact.
"""

from __future__ import annotations

import hashlib
import json
import logging
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import safetensors.torch
import torch
from torch import Tensor

from shared.atomic import write_atomic
from shared.rl.model import ActorCritic
from shared.rl.serialize import (
    WeightsError,
    check_state,
    model_metadata,
    read_model_metadata,
    read_safetensors,
    state_tensors,
)

FORMAT = "bobmimic.checkpoint"
FORMAT_VERSION = 1
_NAME = re.compile(r"^ckpt-(\d+)\.json$")
log = logging.getLogger(__name__)


class CheckpointError(RuntimeError):
    """A checkpoint is unreadable, corrupt, or does not fit the model or optimiser."""


@dataclass(frozen=True)
class Checkpoint:
    """What load_latest restored besides the tensors."""

    version: int
    """Policy version at save time."""
    counters: dict[str, float]
    """Step counters saved with it (samples, updates, ...)."""
    path: Path
    """The checkpoint's JSON file."""


def save_checkpoint(
    directory: str | Path,
    model: ActorCritic,
    optimizer: torch.optim.Optimizer,
    version: int,
    counters: dict[str, float],
    keep: int = 3,
    keep_every: int = 0,
) -> Path:
    """Write a checkpoint atomically, delete all but the newest `keep` (and, with
    ``keep_every``, the first of every ``keep_every`` versions), return its JSON path."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    optim_tensors, optim_json = _flatten_optimizer(optimizer)
    tensors = {**{f"model.{k}": v for k, v in state_tensors(model).items()}, **optim_tensors}
    blob = safetensors.torch.save(tensors)
    stem = f"ckpt-{int(version):012d}"
    doc = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "version": int(version),
        "counters": dict(counters),
        "model": model_metadata(model),
        "optimizer": optim_json,
        "tensors_size": len(blob),
        "tensors_sha256": hashlib.sha256(blob).hexdigest(),
    }
    text = json.dumps(doc, indent=1, allow_nan=False).encode()
    path, tensors_path = directory / f"{stem}.json", directory / f"{stem}.safetensors"
    try:
        write_atomic(tensors_path, blob)
        write_atomic(path, text)
    except BaseException:  # not saved: leave no file of this checkpoint behind
        path.unlink(missing_ok=True)
        tensors_path.unlink(missing_ok=True)
        raise
    _prune(directory, keep, keep_every)
    return path


def remove_stale_temporaries(directory: str | Path) -> int:
    """Delete the temporary files that saves killed mid-write left in directory; return how many.

    Call it only while no save runs there (the learner holds its run-directory lock).
    """
    directory = Path(directory)
    if not directory.is_dir():
        return 0
    stale = [p for p in directory.glob(".ckpt-*.tmp") if p.is_file()]
    for path in stale:
        path.unlink(missing_ok=True)
    return len(stale)


def _version(path: Path) -> int:
    """Return the version a checkpoint's file name carries."""
    return int(_NAME.match(path.name)[1])


def list_checkpoints(directory: str | Path) -> list[Path]:
    """Return the checkpoint JSON files in directory, newest version first."""
    directory = Path(directory)
    if not directory.is_dir():
        return []
    found = [(int(m[1]), p) for p in directory.iterdir() if (m := _NAME.match(p.name))]
    return [p for _, p in sorted(found, reverse=True)]


def load_latest(
    directory: str | Path,
    model: ActorCritic,
    optimizer: torch.optim.Optimizer | None = None,
) -> Checkpoint | None:
    """Restore the newest valid checkpoint into model (and optimizer), warning past bad ones.

    Returns None when the directory holds no checkpoint; raises CheckpointError when it holds
    some but none is valid. Nothing is modified unless a checkpoint validates completely.
    """
    candidates = list_checkpoints(directory)
    for path in candidates:
        try:
            return load_checkpoint(path, model, optimizer)
        except CheckpointError as err:
            log.warning("skipping corrupt checkpoint %s: %s", path, err)
    if candidates:
        raise CheckpointError(f"none of the {len(candidates)} checkpoints in {directory} is valid")
    return None


def load_checkpoint(
    path: str | Path, model: ActorCritic, optimizer: torch.optim.Optimizer | None = None
) -> Checkpoint:
    """Restore the checkpoint ``path`` (its JSON) into model (and optimizer); raise
    CheckpointError, modifying nothing, when it does not validate completely."""
    path = Path(path)
    doc, model_state, optim_state = _read(path, model, optimizer)
    model.load_state_dict(model_state)
    if optimizer is not None:
        optimizer.load_state_dict(optim_state)
    return Checkpoint(doc["version"], doc["counters"], path)


def _read(
    path: Path, model: ActorCritic, optimizer: torch.optim.Optimizer | None
) -> tuple[dict[str, Any], dict[str, Tensor], dict[str, Any]]:
    try:
        doc = json.loads(path.read_bytes())
        blob = path.with_suffix(".safetensors").read_bytes()
    except (OSError, ValueError) as err:
        raise CheckpointError(f"unreadable: {err!r}") from err
    _check_doc(doc, model, blob)
    try:
        _, tensors = read_safetensors(blob)
        model_state = {k[6:]: v for k, v in tensors.items() if k.startswith("model.")}
        check_state(model, model_state)
    except WeightsError as err:
        raise CheckpointError(str(err)) from err
    optim_tensors = {k: v for k, v in tensors.items() if k.startswith("optimizer.")}
    if len(model_state) + len(optim_tensors) != len(tensors):
        raise CheckpointError("tensor names outside the model. and optimizer. prefixes")
    optim_state = _unflatten_optimizer(optimizer, optim_tensors, doc["optimizer"])
    return doc, model_state, optim_state


def _check_doc(doc: Any, model: ActorCritic, blob: bytes) -> None:
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise CheckpointError(f"not a {FORMAT} JSON document")
    if doc.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"format_version {doc.get('format_version')!r} unsupported")
    found = (len(blob), hashlib.sha256(blob).hexdigest())
    if found != (doc.get("tensors_size"), doc.get("tensors_sha256")):
        raise CheckpointError("safetensors file: size or SHA-256 differs from the JSON")
    try:
        saved = read_model_metadata(doc.get("model"))
    except WeightsError as err:
        raise CheckpointError(f"model: {err}") from err
    if saved != model_metadata(model):
        raise CheckpointError(f"model {saved} differs from {model_metadata(model)}")
    version, counters = doc.get("version"), doc.get("counters")
    if not isinstance(version, int) or version < 0:
        raise CheckpointError(f"version {version!r} is not a non-negative integer")
    if not isinstance(counters, dict) or not all(
        isinstance(v, (int, float)) for v in counters.values()
    ):
        raise CheckpointError("counters must map names to numbers")


def _flatten_optimizer(optimizer: torch.optim.Optimizer) -> tuple[dict[str, Tensor], dict]:
    """Split optimizer.state_dict() into safetensors tensors and a JSON-able rest."""
    state = optimizer.state_dict()
    tensors: dict[str, Tensor] = {}
    scalars: dict[str, dict[str, Any]] = {}
    for index, entries in state["state"].items():
        for name, value in entries.items():
            if isinstance(value, Tensor):
                tensors[f"optimizer.{index}.{name}"] = value.detach().cpu().contiguous()
            else:
                scalars.setdefault(str(index), {})[name] = value
    return tensors, {"param_groups": state["param_groups"], "scalars": scalars}


def _unflatten_optimizer(
    optimizer: torch.optim.Optimizer | None, tensors: dict[str, Tensor], saved: Any
) -> dict[str, Any]:
    """Rebuild and validate an optimizer state_dict from _flatten_optimizer's two halves.

    Saved under other parameter groups over the same parameters (`ppo.critic_learning_rate`
    set or unset since), the per-parameter state is restored and the groups, their learning
    rates among them, are this optimizer's: the parameters keep their order either way.
    """
    if optimizer is None:
        return {}
    params = [p for group in optimizer.param_groups for p in group["params"]]
    try:
        groups = [
            {k: tuple(v) if k == "betas" else v for k, v in g.items()}
            for g in saved["param_groups"]
        ]
        sizes = [len(g["params"]) for g in groups]
        if sizes != [len(g["params"]) for g in optimizer.param_groups]:
            if sum(sizes) != len(params):
                raise CheckpointError("optimizer param_groups differ from this optimizer's")
            log.warning(
                "the checkpoint's optimizer has %d parameter group(s), this one %d: Adam's "
                "state restored, learning rates from the config",
                len(sizes),
                len(optimizer.param_groups),
            )
            groups = optimizer.state_dict()["param_groups"]
        state: dict[int, dict[str, Any]] = {
            int(i): dict(entries) for i, entries in saved["scalars"].items()
        }
    except (KeyError, TypeError, ValueError, AttributeError) as err:
        raise CheckpointError(f"optimizer JSON malformed: {err!r}") from err
    for key, value in tensors.items():
        _, index, name = key.split(".", 2)
        if not index.isdigit() or int(index) >= len(params):
            raise CheckpointError(f"{key}: no parameter {index} in this optimizer")
        if value.ndim and value.shape != params[int(index)].shape:
            raise CheckpointError(f"{key}: shape {list(value.shape)} differs from its parameter")
        if value.is_floating_point() and not torch.isfinite(value).all():
            raise CheckpointError(f"{key}: contains NaN or infinite values")
        state.setdefault(int(index), {})[name] = value
    return {"state": state, "param_groups": groups}


def _prune(directory: Path, keep: int, keep_every: int = 0) -> None:
    """Delete checkpoints beyond the newest `keep` (JSON first, so none is ever half visible),
    but with ``keep_every`` > 0 not the oldest of each span of ``keep_every`` versions (a long
    run's history, to evaluate offline)."""
    checkpoints = list_checkpoints(directory)
    spans = {}  # span -> its oldest checkpoint (the list runs newest first: the last one wins)
    if keep_every > 0:
        spans = {_version(path) // keep_every: path for path in checkpoints}
    kept = set(spans.values())
    for path in checkpoints[max(keep, 1) :]:
        if path in kept:
            continue
        path.unlink(missing_ok=True)
        path.with_suffix(".safetensors").unlink(missing_ok=True)
