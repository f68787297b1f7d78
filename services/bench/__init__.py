"""`bobmimic bench`: every part of DESIGN section 7, measured in one run on this machine.

One module per part: physics and env in `env` (raw ``mj_step`` against the batched
environment), the learner in `learner` (PPO on synthetic chunks), one actor process in `actor`,
and the whole system in `system` (`bobmimic up` in real processes, weight broadcast latency).
This package sits above the services and may import them and `shared`; nothing imports it but
the command line and the tests.
"""

from __future__ import annotations

import sys

PARTS = ("physics", "env", "learner", "actor", "system")


def run_benchmarks(parts: list[str] | None = None, quick: bool = False) -> dict:
    """Run ``parts`` (all when None), report each as it finishes, return {part: figures}."""
    # each part's module is imported when it runs: torch, MuJoCo and the services load only then
    from services.bench.actor import bench_actor
    from services.bench.env import bench_env
    from services.bench.learner import bench_all
    from services.bench.system import bench_system

    parts = list(parts or PARTS)
    unknown = sorted(set(parts) - set(PARTS))
    if unknown:
        raise SystemExit(f"bobmimic bench: unknown part(s) {unknown}; choose from {list(PARTS)}")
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
