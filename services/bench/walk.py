"""The time-to-walk part: wall clock and env steps until the README's main command walks.

Runs the README's main command (`bobmimic up --motion walk --recipe strong`) in real processes,
on a fresh run directory and free ports, and follows the evaluator's history on disk
(``eval_history.jsonl``, what `metrics --plot` reads): the first evaluation whose walk success
reaches the target ends the part. The clock starts when `up` is started, so it counts what a
user waits for: start-up, training and the evaluator's own lag behind the weights.
"""

from __future__ import annotations

import subprocess
import tempfile
import time
from pathlib import Path

from services.bench.system import up_command
from services.common import free_port
from services.evaluator.history import load_history
from shared.rundir import RunDir

TARGET = 0.9
"""Walk success (the evaluator's 8 deterministic episodes at full mass) that counts as walking."""


def time_to_walk(target: float = TARGET, limit_s: float = 1200.0) -> dict[str, float]:
    """Return minutes and env steps until the first evaluation at or above ``target``, with
    ``reached`` 0 (and the last evaluation's figures) when ``limit_s`` passed or `up` exited
    first."""
    with tempfile.TemporaryDirectory() as tmp:
        run_dir = RunDir(Path(tmp) / "walk")
        flags = ("--motion", "walk", "--recipe", "strong")  # the README's main command
        argv = up_command(run_dir.root, free_port(), limit_s + 30, *flags)
        started = time.time()
        up = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            return _follow(run_dir.eval_history, started, target, limit_s, up)
        finally:
            up.terminate()
            up.wait(120)


def _follow(
    history: Path, started: float, target: float, limit_s: float, up: subprocess.Popen
) -> dict[str, float]:
    """Poll the history until an evaluation reaches ``target``, ``limit_s`` passes or `up`
    exits; return the figures of the deciding (or last) evaluation. ``started``: wall clock."""
    last: dict = {}
    while time.time() - started < limit_s and up.poll() is None:
        for entry in load_history(history):
            success = entry["eval"].get("walk", {}).get("success_rate", 0.0)
            last = {
                "success": float(success),
                "env_steps": float(entry.get("env_steps", 0.0)),
                "minutes": (entry["generated_at"] - started) / 60.0,
            }
            if success >= target:
                return {"reached": 1.0, **_named(last)}
        time.sleep(2.0)
    return {"reached": 0.0, **_named({**last, "minutes": (time.time() - started) / 60.0})}


def _named(last: dict) -> dict[str, float]:
    """Return the deciding evaluation's figures under this part's names (minutes: when that
    evaluation was written, or when the part gave up)."""
    return {
        "time_to_walk_min": last["minutes"],
        "time_to_walk_env_steps": last.get("env_steps", 0.0),
        "time_to_walk_success": last.get("success", 0.0),
    }
