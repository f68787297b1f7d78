"""The evaluator's files: one JSON line per evaluation in ``eval_history.jsonl``, its config.

Lines are appended and fsynced one at a time; on reading, a line that is not a complete
evaluation (a torn write after a crash, NaN, a foreign object) is skipped with a warning.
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

HISTORY_FILE = "eval_history.jsonl"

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
    for n, line in enumerate(path.read_text().splitlines(), 1):
        try:
            entry = json.loads(line, parse_constant=_refuse_constant)
        except ValueError:
            entry = None
        if _is_entry(entry):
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


def append_history(path: Path, entry: dict[str, Any]) -> None:
    """Append one evaluation as a JSON line and flush it to disk."""
    with path.open("a") as f:
        f.write(json.dumps(entry, sort_keys=True, allow_nan=False) + "\n")
        f.flush()
        os.fsync(f.fileno())


def fit_history(history: list[dict[str, Any]]) -> bytes:
    """Encode the history as a metrics message, thinning older entries until it fits."""
    while True:
        try:
            return encode("metrics", {"generated_at": time.time(), "body": {"history": history}})
        except WireError as err:
            if err.cause != "too_large" or len(history) <= 1:
                raise
            history = history[::-1][::2][::-1]  # keep the newest and every other one before it
