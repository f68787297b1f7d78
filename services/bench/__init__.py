"""`bobmimic bench`: every part of DESIGN section 7, measured in one run on this machine.

One module per part: physics and env in `env` (raw ``mj_step`` against the batched
environment), the learner in `learner` (PPO on synthetic chunks), one actor process in `actor`,
and the whole system in `system` (`bobmimic up` in real processes, weight broadcast latency).
This package sits above the services and may import them and `shared`; nothing imports it but
the command line and the tests.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from pathlib import Path

PARTS = ("physics", "env", "learner", "actor", "system")
"""The parts `bobmimic bench` runs by default."""
OPT_IN = ("time-to-walk", "sb3", "device")
"""Parts run only when named: the README's main command until it walks (minutes), the seed's
stack (stable-baselines3 PPO on SubprocVecEnv, the `bench` extra), and the learner on a GPU
(cuda, per update size; a clear error without one)."""


def run_benchmarks(
    parts: list[str] | None = None,
    quick: bool = False,
    candidates: Sequence[Sequence[str]] = (),
    walk_limit_s: float = 1200.0,
    keep_runs: Path | None = None,
    actor_envs: int | None = None,
) -> dict:
    """Run ``parts`` (all when None), report each as it finishes, return {part: figures};
    ``candidates``: learner flags that time-to-walk also runs the main command with, each up to
    ``walk_limit_s``, its run directories kept under ``keep_runs`` where given; ``actor_envs``:
    the actor part's environments (None: an actor's own; below 1 refused before any part)."""
    # each part's module is imported when it runs: torch, MuJoCo and the services load only then
    from services.bench.actor import bench_actor
    from services.bench.env import bench_batch, bench_env
    from services.bench.learner import bench_all, bench_update_sizes
    from services.bench.sb3 import sb3_steps_per_s
    from services.bench.system import bench_system
    from services.bench.walk import refuse_existing, time_to_walk
    from services.common import ENVS_PER_ACTOR

    parts = list(parts or PARTS)
    if actor_envs is not None and actor_envs < 1:
        raise SystemExit(f"bobmimic bench: --actor-envs must be at least 1, got {actor_envs}")
    envs = ENVS_PER_ACTOR if actor_envs is None else actor_envs
    if "time-to-walk" in parts:
        refuse_existing(keep_runs)  # before any part runs, not after the others have
    unknown = sorted(set(parts) - set(PARTS) - set(OPT_IN))
    if unknown:
        known = [*PARTS, *OPT_IN]
        raise SystemExit(f"bobmimic bench: unknown part(s) {unknown}; choose from {known}")
    results: dict[str, dict] = {}
    if "physics" in parts or "env" in parts:
        asked = " and ".join(part for part in ("physics", "env") if part in parts)
        print(f"bench: {asked} ...", file=sys.stderr, flush=True)
        sizes = (1, 8, 32) if "env" in parts else (1,)
        figures = bench_env(sizes, seconds=1.0 if quick else 3.0, rounds=1 if quick else 3)
        _report(results, "physics", {k: figures[k] for k in ("mj_step_per_s", "substeps")})
        if "env" in parts:
            env = {
                k: v
                for k, v in figures.items()
                if k.startswith(("env_", "physics_control", "free_physics"))
            }
            for n in (32, 64):  # the physics call against the loop it replaced
                env.update(bench_batch(n, steps=60 if quick else 120, rounds=2 if quick else 8))
            _report(results, "env", env)
    for part, run in (
        ("learner", lambda: bench_all(seconds=2.0 if quick else 8.0)),
        ("actor", lambda: bench_actor(quick=quick, envs=envs)),
        ("system", lambda: bench_system(quick=quick)),
        (
            "time-to-walk",
            lambda: time_to_walk(
                limit_s=120.0 if quick else walk_limit_s, candidates=candidates, keep=keep_runs
            ),
        ),
        ("sb3", lambda: sb3_steps_per_s(seconds=20.0 if quick else 90.0)),
        ("device", lambda: bench_update_sizes("cuda", seconds=1.0 if quick else 4.0)),
    ):
        if part in parts:
            print(f"bench: {part} ...", file=sys.stderr, flush=True)
            _report(results, part, run())
    if {"actor", "learner", "system"} <= results.keys():
        _report(results, "ceiling", ceiling(results))
    if {"sb3", "system"} <= results.keys():
        up = results["system"]["trained_steps_per_s_2_actors"]
        _report(results, "against_sb3", {"up_to_sb3_ratio": up / results["sb3"]["sb3_steps_per_s"]})
    return results


def ceiling(results: dict) -> dict[str, float]:
    """Return the system's ceiling on two cores and how near `up` came to it (DESIGN 7).

    With P the actor's env steps/s on one core and L the learner's samples/s on one core (both
    measured in this run, at the same settings), two cores shared between acting and learning
    can train at most 2 / (1/P + 1/L) steps/s. L is taken at 5 full epochs (the learner's
    worst case), where measured at one epoch (an update the KL guard stops after its first),
    and, where the system part recorded how many epochs its updates ran, at those epochs: an
    update's cost per sample is a fixed part plus one per epoch, drawn through the 1- and
    5-epoch figures.
    """
    actor = results["actor"]["actor_steps_per_s"]
    system = results["system"]
    trained = system["trained_steps_per_s_2_actors"]
    learner = dict(results["learner"])
    one, five = (
        learner.get("learner_1_thread_1_epoch_samples_per_s"),
        learner["learner_1_thread_samples_per_s"],
    )
    epochs = system.get("epochs_run_2_actors")
    if one is not None and epochs is not None and math.isfinite(epochs):
        per_sample = 1.0 / one + (epochs - 1.0) / 4.0 * (1.0 / five - 1.0 / one)
        learner["learner_1_thread_run_epochs_samples_per_s"] = 1.0 / per_sample
    figures = {}
    for name, key in (
        ("", "learner_1_thread_samples_per_s"),
        ("_1_epoch", "learner_1_thread_1_epoch_samples_per_s"),
        ("_run_epochs", "learner_1_thread_run_epochs_samples_per_s"),
    ):
        if key in learner:
            limit = 2.0 / (1.0 / actor + 1.0 / learner[key])
            figures[f"ceiling{name}_steps_per_s"] = limit
            figures[f"trained_to_ceiling{name}_ratio"] = trained / limit
    return figures


def _report(results: dict, part: str, figures: dict) -> None:
    """Keep one part's figures and print them, one per line, on stderr."""
    results[part] = figures
    print(f"[{part}]", file=sys.stderr)
    for name, value in figures.items():
        shown = f"{value:,.3f}" if isinstance(value, float) else str(value)
        print(f"  {name:<40} {shown}", file=sys.stderr, flush=True)
