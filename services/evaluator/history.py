"""The evaluator's history file (`RunDir.eval_history`): one JSON line per evaluation.

Lines are appended and fsynced one at a time, after a newline if the file ends in a torn line;
an entry is checked before it is written (`entry_problem`: complete, finite, at most
MAX_ENTRY_BYTES). On reading, a line that is not a complete evaluation (a torn write after a
crash, NaN, a foreign object, an oversized line) is skipped with a warning, never fatal.
Light on purpose (no torch): `bobmimic metrics --plot --run-dir` reads it without the service.
"""

from __future__ import annotations

import json
import logging
import math
import os
import time
from pathlib import Path
from typing import Any

from shared.wire.messages import WireError, encode

MAX_ENTRY_BYTES = 64 * 1024
"""Largest history line: a thousand of them still fit the metrics message limit thinned."""
LEARNER_NUMBERS = (
    "weights_version",
    "epoch",
    "env_steps",
    "samples_consumed",
    "policy_lag",
    "updates",
)
MAX_DROPPED_CAUSES = 16

_log = logging.getLogger(__name__)


def number(v: Any) -> float | None:
    """Return v as a finite float, or None if it is not a number."""
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        return None
    return float(v)


def load_history(path: Path) -> list[dict[str, Any]]:
    """Return the evaluations in a JSON-lines history file, skipping unreadable lines."""
    if not path.exists():
        return []
    history = []
    for n, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
        try:
            entry = json.loads(line, parse_constant=_refuse_constant)
        except (ValueError, RecursionError):
            entry = None
        if len(line) <= MAX_ENTRY_BYTES and _is_entry(entry):
            history.append(entry)
        else:
            _log.warning("%s:%d is not an evaluation (a torn write?): skipped", path, n)
    return history


def _refuse_constant(name: str) -> None:
    raise ValueError(f"{name} is not a finite number")


def _is_entry(entry: Any) -> bool:
    """Return whether entry has what the service reads back from an evaluation."""
    return (
        isinstance(entry, dict)
        and isinstance(entry.get("evaluated_version"), int)
        and number(entry.get("generated_at")) is not None
        and isinstance(entry.get("eval"), dict)
    )


def learner_figures(body: Any) -> dict[str, Any]:
    """Return the figures the evaluator keeps from a learner status: known numbers, bounded."""
    if not isinstance(body, dict):
        return {}
    figures: dict[str, Any] = {
        name: v for name in LEARNER_NUMBERS if (v := number(body.get(name))) is not None
    }
    dropped = body.get("dropped")
    if isinstance(dropped, dict):
        causes = [(k, number(v)) for k, v in dropped.items() if isinstance(k, str) and len(k) <= 64]
        figures["dropped"] = {k: v for k, v in causes[:MAX_DROPPED_CAUSES] if v is not None}
    return figures


def entry_problem(entry: dict[str, Any]) -> str | None:
    """Return why an evaluation may not be written to the history, or None if it may."""
    if not _is_entry(entry):
        return "not a complete evaluation"
    try:
        size = len(json.dumps(entry, sort_keys=True, allow_nan=False))
    except (TypeError, ValueError) as err:
        return f"not finite JSON: {err}"
    return None if size <= MAX_ENTRY_BYTES else f"{size} bytes > {MAX_ENTRY_BYTES}"


def append_history(path: Path, entry: dict[str, Any]) -> None:
    """Append one evaluation as a JSON line (after a newline ending a torn last line) and fsync."""
    torn = path.exists() and path.stat().st_size > 0 and not _ends_with_newline(path)
    with path.open("a") as f:
        f.write(("\n" if torn else "") + json.dumps(entry, sort_keys=True, allow_nan=False) + "\n")
        f.flush()
        os.fsync(f.fileno())


def _ends_with_newline(path: Path) -> bool:
    with path.open("rb") as f:
        f.seek(-1, os.SEEK_END)
        return f.read(1) == b"\n"


def fit_history(history: list[dict[str, Any]]) -> bytes:
    """Encode the history as a metrics message, thinning older entries until it fits."""
    while True:
        try:
            return encode("metrics", {"generated_at": time.time(), "body": {"history": history}})
        except WireError as err:
            if not history:
                raise  # an empty history always encodes: a bug, not data
            if err.cause != "too_large" or len(history) <= 1:
                _log.warning("history not servable (%s): serving it empty", err)
                history = []
                continue
            history = history[::-1][::2][::-1]  # keep the newest and every other one before it
