"""The time-to-walk part: wall clock and env steps until the README's main command walks.

Runs the README's main command (`bobmimic up --motion walk --recipe strong`) in real processes,
on a fresh run directory and free ports, and follows the evaluator's history on disk
(``eval_history.jsonl``, what `metrics --plot` reads): the first evaluation whose walk success
reaches the target ends the part. The clock starts when `up` is started, so it counts what a
user waits for: start-up, training and the evaluator's own lag behind the weights. A run that
walked is then judged once more, its last checkpoint on 20 episodes at seed 1 (the evaluator's
8 at seed 0 decide the time; this says how sure that verdict is).

With candidates (learner flags, `bench time-to-walk --candidate "--lr 6e-4" --candidate ...`;
``--actor-set FIELD=VALUE``, ``--evaluator-set FIELD=VALUE``, ``--curriculum`` and
``--curriculum-set FIELD=VALUE`` among them go to `up` instead), the main command runs again
with each one's flags after `--learner-args`, and the part prints every run's figures and each
candidate's ratios to the baseline: levers measured against the baseline on the same machine,
one after the other, as every lever of the README's time-to-walk tables was.
"""

from __future__ import annotations

import shlex
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

from services.bench.system import up_command
from services.common import free_port
from services.evaluator.evaluate import evaluate_policy
from services.evaluator.history import load_history
from services.supervise import read_cpu_summary
from shared.policy import PolicyError, load_policy
from shared.rundir import RunDir

TARGET = 0.9
"""Walk success (the evaluator's 8 deterministic episodes at full mass) that counts as walking."""


CHECK_EPISODES, CHECK_SEED = 20, 1
"""The run's last policy, once it walked, judged again on more episodes at a seed other than
the evaluator's: its 8 can pass a policy that 20 put at 0.75 (docs/benchmarks.md, Session 26)."""

MAIN_COMMAND = ("--motion", "walk", "--recipe", "strong")
"""The README's main command's flags to `bobmimic up`."""


def time_to_walk(
    *,
    target: float = TARGET,
    limit_s: float = 1200.0,
    candidates: Sequence[Sequence[str]] = (),
    keep: Path | None = None,
) -> dict[str, float | str]:
    """Return minutes and env steps until the first evaluation at or above ``target``, with
    ``reached`` 0 (and the last evaluation's figures) when ``limit_s`` passed or `up` exited
    first; with ``candidates`` (each a list of learner flags), also the main command with each
    of them, one after the other (`paired`). ``keep``: a new folder that keeps every run's
    directory (``baseline``, ``candidate-1``, ...) instead of temporary ones."""
    refuse_existing(keep)
    figures: dict[str, float | str] = dict(_time_to_walk(target, limit_s, (), _kept(keep, 0)))
    for number, flags in enumerate(candidates, start=1):
        if number == 1:
            print(f"bench: time-to-walk, the main command: {_said(figures)}", file=sys.stderr)
        run = _time_to_walk(target, limit_s, flags, _kept(keep, number))
        print(f"bench: time-to-walk, {shlex.join(flags)}: {_said(run)}", file=sys.stderr)
        figures.update(paired(figures, run, number))
        figures[f"candidate_{number}_flags"] = shlex.join(flags)
    return figures


class KeepRunsExists(ValueError):
    """The folder asked to keep the runs in exists already."""


def refuse_existing(keep: Path | None) -> None:
    """Raise KeepRunsExists if ``keep`` exists: a run directory there would be resumed, not
    started fresh."""
    if keep is not None and keep.exists():
        raise KeepRunsExists(f"--keep-runs {keep} exists; name a new folder")


def _said(run: dict[str, float]) -> str:
    """Return one run's figures in words (printed as each run ends)."""
    verb = "walked after" if run["reached"] else "did not walk in"
    steps = run["time_to_walk_env_steps"] / 1e6
    said = f"{verb} {run['time_to_walk_min']:.2f} min, {steps:.2f} M env steps"
    if "time_to_walk_check_success" in run:
        said += (
            f" (v{run['time_to_walk_check_version']:.0f} on {CHECK_EPISODES} episodes at seed"
            f" {CHECK_SEED}: {run['time_to_walk_check_success']:.2f})"
        )
    prefix = "time_to_walk_cpu_cores_"
    cores = [f"{k.removeprefix(prefix)} {v:.2f}" for k, v in run.items() if k.startswith(prefix)]
    if cores:
        said += "; cores: " + ", ".join(cores)
    return said


def paired(baseline: dict, candidate: dict[str, float], number: int = 1) -> dict[str, float]:
    """Return the candidate's figures, prefixed ``candidate_N_``, and, where both it and the
    baseline walked, its minutes and env steps as fractions of the baseline's (below 1:
    faster)."""
    prefix = f"candidate_{number}_"
    figures = {prefix + k: v for k, v in candidate.items()}
    if baseline["reached"] and candidate["reached"]:
        for unit in ("min", "env_steps"):
            ratio = candidate[f"time_to_walk_{unit}"] / baseline[f"time_to_walk_{unit}"]
            figures[f"{prefix}to_baseline_{unit}_ratio"] = ratio
    return figures


UP_FLAGS = ("--actor-set", "--evaluator-set", "--curriculum-set")
"""Candidate flags (each with its value) that `up` takes itself rather than the learner."""
UP_SWITCHES = ("--curriculum",)
"""Candidate flags without a value that `up` takes itself."""


def walk_flags(candidate: Sequence[str] = ()) -> tuple[str, ...]:
    """Return `up`'s flags: the main command, the candidate's `up` flags (UP_FLAGS with their
    values, UP_SWITCHES), then its other flags after `--learner-args`."""
    own, learner, rest = [], [], list(candidate)
    while rest:
        flag = rest.pop(0)
        if flag in UP_FLAGS and rest:
            own += [flag, rest.pop(0)]
        elif flag.split("=", 1)[0] in UP_FLAGS or flag in UP_SWITCHES:
            own.append(flag)
        else:
            learner.append(flag)
    return (*MAIN_COMMAND, *own, *(("--learner-args", *learner) if learner else ()))


def _kept(keep: Path | None, number: int) -> Path | None:
    """Return where run ``number`` (0: the baseline) is kept, or None for a temporary one."""
    if keep is None:
        return None
    return keep / ("baseline" if number == 0 else f"candidate-{number}")


def _time_to_walk(
    target: float, limit_s: float, candidate: Sequence[str], keep: Path | None = None
) -> dict[str, float]:
    """Run the main command (with ``candidate`` learner flags) until it walks or times out, in
    ``keep`` or a temporary run directory."""
    with tempfile.TemporaryDirectory() as tmp:
        run_dir = RunDir(keep if keep is not None else Path(tmp) / "walk")
        argv = up_command(run_dir.root, free_port(), limit_s + 30, *walk_flags(candidate))
        log = Path(tmp) / "up_stderr.txt"  # up's status and its CPU line as it stops
        started = time.time()
        with open(log, "w") as out:
            up = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=out)
            try:
                figures = _follow(run_dir.eval_history, started, target, limit_s, up)
            finally:
                up.terminate()
                up.wait(120)
        cpu = read_cpu_summary(log.read_text())
        figures.update({f"time_to_walk_cpu_cores_{name}": v for name, v in cpu.items()})
        return {**figures, **check(run_dir)} if figures["reached"] else figures


def check(run_dir: RunDir) -> dict[str, float]:
    """Return the walk success of the run's newest checkpoint (the one `up` wrote as it
    stopped) on CHECK_EPISODES episodes at CHECK_SEED, and its version; empty without one."""
    try:
        model, version, env = load_policy(run_dir.root)
    except PolicyError:
        return {}
    figures = evaluate_policy(model, env, "walk", 1.0, CHECK_EPISODES, CHECK_SEED)
    return {
        "time_to_walk_check_success": figures["success_rate"],
        "time_to_walk_check_version": float(version),
    }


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
