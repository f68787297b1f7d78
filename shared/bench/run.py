"""Run the selected benchmark parts and print a readable report on stderr."""

from __future__ import annotations

import sys

PARTS = ("physics", "env", "learner", "actor", "system")


def run_benchmarks(parts: list[str] | None = None, quick: bool = False) -> dict:
    """Run ``parts`` (all when None) and return {part: figures}."""
    parts = list(parts or PARTS)
    unknown = sorted(set(parts) - set(PARTS))
    if unknown:
        raise SystemExit(f"bobmimic bench: unknown part(s) {unknown}; choose from {list(PARTS)}")
    results: dict[str, dict] = {}
    if "physics" in parts or "env" in parts:
        from shared.bench.env import bench_env

        sizes = (1, 8, 32) if "env" in parts else (1,)
        figures = bench_env(sizes, seconds=1.0 if quick else 3.0, rounds=1 if quick else 3)
        results["physics"] = {
            "mj_step_per_s": figures["mj_step_per_s"],
            "substeps": figures["substeps"],
        }
        if "env" in parts:
            results["env"] = {
                k: v
                for k, v in figures.items()
                if k.startswith("env_") or k.startswith("physics_control")
            }
    if "learner" in parts:
        from shared.rl.bench import bench_all

        results["learner"] = bench_all(seconds=2.0 if quick else 8.0)
    for part in ("actor", "system"):
        if part in parts:
            from shared.bench import services

            results[part] = getattr(services, f"bench_{part}")(quick=quick)
    _report(results)
    return results


def _report(results: dict) -> None:
    """Print every figure, one per line, on stderr."""
    for part, figures in results.items():
        print(f"[{part}]", file=sys.stderr)
        for name, value in figures.items():
            shown = f"{value:,.3f}" if isinstance(value, float) else str(value)
            print(f"  {name:<40} {shown}", file=sys.stderr)
