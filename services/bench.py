"""`bobmimic bench`: every part of DESIGN section 7, measured in one run on this machine.

physics and env come from `shared.bench.env`, learner from `shared.rl.bench`; the actor and the
system parts need the services and a real Zenoh router, so they live here.
"""

from __future__ import annotations

import sys

from services.common import free_port
from shared.bench.env import bench_env
from shared.rl.bench import bench_all

PARTS = ("physics", "env", "learner", "actor", "system")


def run_benchmarks(parts: list[str] | None = None, quick: bool = False) -> dict:
    """Run ``parts`` (all when None), report each as it finishes, return {part: figures}."""
    parts = list(parts or PARTS)
    unknown = sorted(set(parts) - set(PARTS))
    if unknown:
        raise SystemExit(f"bobmimic bench: unknown part(s) {unknown}; choose from {list(PARTS)}")
    results: dict[str, dict] = {}
    if "physics" in parts or "env" in parts:
        print("bench: physics and env ...", file=sys.stderr, flush=True)
        sizes = (1, 8, 32) if "env" in parts else (1,)
        figures = bench_env(sizes, seconds=1.0 if quick else 3.0, rounds=1 if quick else 3)
        _report(results, "physics", {k: figures[k] for k in ("mj_step_per_s", "substeps")})
        if "env" in parts:
            env = {
                k: v
                for k, v in figures.items()
                if k.startswith(("env_", "physics_control", "free_physics"))
            }
            _report(results, "env", env)
    for part, run in (
        ("learner", lambda: bench_all(seconds=2.0 if quick else 8.0)),
        ("actor", lambda: bench_actor(quick=quick)),
        ("system", lambda: bench_system(quick=quick)),
    ):
        if part in parts:
            print(f"bench: {part} ...", file=sys.stderr, flush=True)
            _report(results, part, run())
    return results


def _report(results: dict, part: str, figures: dict) -> None:
    """Keep one part's figures and print them, one per line, on stderr."""
    results[part] = figures
    print(f"[{part}]", file=sys.stderr)
    for name, value in figures.items():
        shown = f"{value:,.3f}" if isinstance(value, float) else str(value)
        print(f"  {name:<40} {shown}", file=sys.stderr, flush=True)


def bench_actor(quick: bool = False, envs: int = 16) -> dict:
    """Measure one actor's steps/s with inference and publishing, against its own physics.

    The ratio is the share of the actor's wall time spent inside ``mj_step`` (steps counted
    in published chunks; the physics clock runs per step, so a chunk in progress at either
    end of the window makes a small difference either way).
    """
    import threading
    import time

    from services.actor.service import ActorConfig, ActorService
    from services.learner.service import LearnerConfig, LearnerService
    from shared.bench.env import bench_env
    from shared.wire.bus import ZenohBus, start_router

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    seconds = 8.0 if quick else 30.0
    with (
        start_router([endpoint]),
        ZenohBus(connect=[endpoint]) as lbus,
        ZenohBus(connect=[endpoint]) as abus,
    ):
        import tempfile

        with tempfile.TemporaryDirectory() as tmp:
            learner = LearnerService(lbus, LearnerConfig(run="bench", run_dir=tmp, resume=False))
            learner.start()  # answers config and weights; its queue overflows (counted)
            actor = ActorService(
                abus, ActorConfig(run="bench", envs=envs, seed=0, curriculum_wait_s=0.1), "bench"
            )
            actor.start()
            stop = threading.Event()
            thread = threading.Thread(target=actor.run, args=(stop,))
            thread.start()
            time.sleep(2.0)  # warm-up
            steps, physics = actor.env_steps, actor.env.physics_seconds
            started = time.perf_counter()
            time.sleep(seconds)
            wall = time.perf_counter() - started
            stepped, physics = actor.env_steps - steps, actor.env.physics_seconds - physics
            stop.set()
            thread.join()
    free = bench_env((envs,), seconds=2.0, rounds=1)[f"free_physics_control_steps_per_s_n{envs}"]
    rate = stepped / wall
    return {
        "actor_steps_per_s": rate,
        "physics_control_steps_per_s": stepped / physics,
        "actor_to_physics_ratio": physics / wall,
        "free_physics_control_steps_per_s": free,
        "actor_to_free_physics_ratio": rate / free,
        "envs": envs,
    }


def bench_system(quick: bool = False) -> dict:
    """Measure trained env steps/s with 1 and 2 actors, and weight broadcast latency."""
    import tempfile

    from services.broadcast_bench import broadcast_latency, trained_steps_per_s

    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for actors in (1, 2):
            results[f"trained_steps_per_s_{actors}_actors"] = trained_steps_per_s(
                actors, seconds=30.0 if quick else 90.0, run_dir=tmp
            )
    for subscribers in (2, 4, 8):
        p50, p99 = broadcast_latency(subscribers, messages=10 if quick else 40)
        results[f"weight_broadcast_p50_ms_{subscribers}"] = 1000 * p50
        results[f"weight_broadcast_p99_ms_{subscribers}"] = 1000 * p99
    return results
