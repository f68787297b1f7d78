"""`bobmimic evaluate`: the evaluator's figures for a policy folder or run directory, offline.

The same deterministic episodes as the evaluator service (`evaluate_policy`), at full mass by
default, optionally with one horizontal push on the pelvis per episode, directions spread over
the circle, at one seed or several (`--seed 123 --seed 7 --seed 2024`, or `--seed 1000-1039`: a
table per seed and the successes over all of them; `--jobs 2` runs the seeds in two processes).
The README's results table is made with it. ``--plot`` draws where the pushed episodes failed:
each episode's push direction from Bob's heading against the clip phase it came at, over all
seeds.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import sys
from concurrent.futures import ProcessPoolExecutor, as_completed

import numpy as np
import torch
from tqdm import tqdm

from services.evaluator.evaluate import FAIL_BODY_ERROR_M, Push, evaluate_policy
from shared.policy import PolicyError, load_policy

CLOSE_CALL_M = 0.1
"""A pushed episode that succeeded with its largest mean body distance within this of the
0.5 m rule is a close call (`margin`)."""
SIDES = ("ahead", "left", "behind", "right")
"""The push directions of `by_push`, from Bob's heading: quarters of the circle, each centred
on its name (ahead: -45 to 45 degrees; left, 90, his left)."""

_COLUMNS = (
    ("success_rate", "success", "{:.2f}"),
    ("episode_length_s", "length s", "{:.2f}"),
    ("body_pos_error_mm", "body mm", "{:.0f}"),
    ("body_pos_error_relative_mm", "rel. mm", "{:.0f}"),
    ("joint_angle_error_rad", "joint rad", "{:.3f}"),
    ("speed_error_mps", "speed m/s", "{:.3f}"),
    ("heading_error_deg", "heading deg", "{:.1f}"),
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of `bobmimic evaluate`."""
    parser.add_argument("policy", help="policy folder (policies/*), run directory or ckpt-*.json")
    parser.add_argument(
        "--motion", action="append", help="motion to evaluate (repeatable; default: all of them)"
    )
    parser.add_argument("--episodes", type=int, default=20, help="episodes per motion")
    parser.add_argument(
        "--push",
        type=float,
        default=0.0,
        metavar="NEWTONS",
        help="one 0.2 s horizontal push on the pelvis per episode, of this force",
    )
    parser.add_argument(
        "--falls-only",
        action="store_true",
        help="fail an episode only when Bob falls, not when his mean body distance to the "
        "reference passes 0.5 m: DeepMimic's push test (did he stay up?), not the evaluator's "
        "success (did he stay on the clip?); the episodes run on however far he strays",
    )
    parser.add_argument("--mass-scale", type=float, default=1.0, help="mass scale to run at")
    parser.add_argument(
        "--seed",
        type=_seeds,
        action="append",
        metavar="S or FIRST-LAST",
        help="seed of the start phases, or an inclusive range of them (repeatable: each seed's "
        "figures, then the successes over all; default 0). `--seed 1000-1039` is forty seeds",
    )
    parser.add_argument(
        "--jobs",
        type=int,
        default=1,
        help="evaluate the seeds in this many processes at once (one per core; the figures are "
        "the same as in one process, seed by seed)",
    )
    parser.add_argument(
        "--by-start",
        type=int,
        default=0,
        metavar="BINS",
        help="also count episodes and successes per start phase, in BINS equal bins of the clip",
    )
    parser.add_argument(
        "--by-push",
        type=int,
        default=0,
        metavar="BINS",
        help="with --push: also count pushed episodes and successes by the push's direction "
        "from Bob's heading (ahead, left, behind, right) and the clip phase it came at, in "
        "BINS equal bins of the clip (over several seeds: over all of them)",
    )
    parser.add_argument(
        "--plot",
        metavar="FILE.png",
        help="with --push: draw each episode's push, direction from Bob's heading against the "
        "clip phase it came at, as a success or a failure (all seeds; one panel per motion)",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON document")


def _seeds(text: str) -> list[int]:
    """Parse one --seed: a seed, or FIRST-LAST, every seed from FIRST to LAST inclusive."""
    first, dash, last = text.partition("-")
    try:
        seeds = [int(first)] if not dash else list(range(int(first), int(last) + 1))
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a seed or FIRST-LAST range: {text!r}") from None
    if not seeds:
        raise argparse.ArgumentTypeError(f"empty range {text!r}: FIRST must not exceed LAST")
    return seeds


def evaluate(args: argparse.Namespace) -> dict:
    """Evaluate the policy on each asked motion at each seed; return the report of one seed
    ({motion: figures} with its version), or of several: each one's and the successes over all.
    """
    seeds = [seed for given in args.seed or [[0]] for seed in given]
    jobs = getattr(args, "jobs", 1)
    if jobs < 1:
        raise PolicyError("--jobs must be at least 1")
    bins = getattr(args, "by_push", 0)
    if len(seeds) == 1:
        report = evaluate_seed(args, seeds[0])
        if bins:
            for figures in report["eval"].values():
                figures["by_push"] = by_push([figures["pushes"]], bins)
        return report
    if jobs == 1:
        reports = [evaluate_seed(args, seed) for seed in seeds]
    else:
        reports = _evaluate_in_processes(args, seeds, jobs)
    return {
        "policy": str(args.policy),
        "version": reports[0]["version"],
        "seeds": seeds,
        "reports": reports,
        "total": _total(reports, bins),
    }


def _evaluate_in_processes(args: argparse.Namespace, seeds: list[int], jobs: int) -> list[dict]:
    """Return each seed's report, in the order of ``seeds``, evaluated in ``jobs`` processes
    (spawned: each loads the policy itself), with one progress bar over the seeds."""
    load_policy(args.policy)  # a policy that cannot load fails here, once, with its error
    options = argparse.Namespace(**{k: v for k, v in vars(args).items() if not callable(v)})
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(jobs, mp_context=context, initializer=_one_thread) as pool:
        futures = [pool.submit(evaluate_seed, options, seed, False) for seed in seeds]
        with tqdm(total=len(seeds), desc="seeds", unit="seed", leave=False, disable=None) as bar:
            for future in as_completed(futures):
                future.result()  # an error in one seed ends the command here
                bar.update()
        return [future.result() for future in futures]


def _one_thread() -> None:
    """Keep each evaluation process on one core (torch would start a thread per core)."""
    torch.set_num_threads(1)


def _total(reports: list[dict], by_push_bins: int = 0) -> dict[str, dict]:
    """Return per motion the episodes and successes summed over the seeds' reports (with
    ``by_push_bins``, the pushed ones also by direction and phase: `by_push`)."""
    total = {}
    for motion in reports[0]["eval"]:
        runs = [r["eval"][motion] for r in reports]
        episodes = sum(f["episodes"] for f in runs)
        successes = sum(round(f["success_rate"] * f["episodes"]) for f in runs)
        total[motion] = {
            "episodes": episodes,
            "successes": successes,
            "success_rate": successes / episodes,
            "success_interval": success_interval(successes, episodes),
        }
        if all(map(_judged_pushes, runs)):
            total[motion]["margin"] = margin([f["pushes"] for f in runs])
        if by_push_bins:
            total[motion]["by_push"] = by_push([f["pushes"] for f in runs], by_push_bins)
    return total


def success_interval(successes: int, episodes: int, z: float = 1.96) -> list[float]:
    """Return Wilson's score interval [low, high] for a success rate from ``successes`` of
    ``episodes`` (z 1.96: 95 %): where the rate itself may lie, so that a figure near a goal
    says whether the goal is inside it. Unlike the plain rate +- z standard errors it stays
    inside [0, 1] and is not zero-wide at 0 or all successes."""
    n, z2 = episodes, z * z
    rate = successes / n
    centre = (rate + z2 / (2 * n)) / (1 + z2 / n)
    half = z / (1 + z2 / n) * math.sqrt(rate * (1 - rate) / n + z2 / (4 * n * n))
    return [max(centre - half, 0.0), min(centre + half, 1.0)]


def _judged_pushes(figures: dict) -> bool:
    """Whether a motion's figures have pushed episodes judged by the 0.5 m rule (not falls
    only), so that how near the rule they came means something."""
    return "pushes" in figures and not figures.get("falls_only")


def margin(pushes: list[dict]) -> dict:
    """Return how near the 0.5 m rule the pushed episodes that succeeded came, over one seed's
    ``pushes`` or several: how many succeeded, the median of their largest mean body distance
    to the reference (m) and how many came within CLOSE_CALL_M of the rule (close calls)."""
    succeeded = np.concatenate([p["succeeded"] for p in pushes]).astype(bool)
    peaks = np.concatenate([p["peak_m"] for p in pushes])[succeeded]
    return {
        "succeeded": int(succeeded.sum()),
        "peak_median_m": float(np.median(peaks)) if len(peaks) else None,
        "close_calls": int((peaks > FAIL_BODY_ERROR_M - CLOSE_CALL_M).sum()),
    }


def by_push(pushes: list[dict], bins: int) -> dict:
    """Return the pushed episodes and their successes, over one seed's ``pushes`` or several,
    by the push's direction from Bob's heading (rows: SIDES) and the clip phase it came at
    (columns: ``bins`` equal bins). Episodes that failed before their push are not counted."""
    episodes = np.zeros((len(SIDES), bins), dtype=int)
    successes = np.zeros_like(episodes)
    for push in pushes:
        for toward, phase, ok in zip(
            push["toward_deg"], push["phase"], push["succeeded"], strict=True
        ):
            if toward is None:
                continue
            side = int(((toward + 45.0) % 360.0) // 90.0)
            column = min(int(phase * bins), bins - 1)
            episodes[side, column] += 1
            successes[side, column] += bool(ok)
    return {
        "bins": bins,
        "sides": list(SIDES),
        "episodes": episodes.tolist(),
        "successes": successes.tolist(),
    }


def evaluate_seed(args: argparse.Namespace, seed: int, bars: bool = True) -> dict:
    """Evaluate the policy on each asked motion at one seed; return {motion: figures} with its
    version (``bars``: a progress bar per motion)."""
    model, version, env = load_policy(args.policy)
    motions = args.motion or list(env.motions)
    unknown = [m for m in motions if m not in env.motions]
    if unknown:
        raise PolicyError(f"the policy was trained on {list(env.motions)}, not {unknown}")
    if args.episodes < 1:
        raise PolicyError("--episodes must be at least 1")
    if args.by_start < 0:
        raise PolicyError("--by-start must be 0 (off) or a number of bins")
    if args.plot and args.push <= 0:
        raise PolicyError("--plot draws where pushes fail: add --push NEWTONS")
    if args.by_push < 0:
        raise PolicyError("--by-push must be 0 (off) or a number of bins")
    if args.by_push and args.push <= 0:
        raise PolicyError("--by-push counts pushed episodes: add --push NEWTONS")
    push = Push(args.push) if args.push > 0 else None
    results = {}
    for motion in motions:
        quiet = None if bars else True
        with tqdm(desc=f"{motion} seed {seed}", unit="step", leave=False, disable=quiet) as bar:

            def follow(done: int, total: int, bar=bar) -> None:
                bar.total = total
                bar.update(done - bar.n)

            figures = evaluate_policy(
                model,
                env,
                motion,
                args.mass_scale,
                args.episodes,
                seed,
                push,
                follow,
                args.by_start,
                causes=True,
                falls_only=args.falls_only,
            )
        if "heading_error_rad" in figures:
            figures["heading_error_deg"] = math.degrees(figures["heading_error_rad"])
        results[motion] = figures
    return {"policy": str(args.policy), "version": version, "seed": seed, "eval": results}


def text(report: dict) -> str:
    """Format a report of one seed as its table; of several, each table then the totals."""
    if "reports" not in report:
        return table(report)
    seeds = " / ".join(str(seed) for seed in report["seeds"])
    cells = [_total_cell(motion, t) for motion, t in report["total"].items()]
    reports, motions = report["reports"], report["total"]
    where = [
        _where_line(m, _failed_over(reports, m))
        for m in motions
        if any(r["eval"][m].get("failures") for r in reports)
    ]
    margins = [_margin_line(m, t["margin"]) for m, t in motions.items() if "margin" in t]
    grids = [_push_grid(m, t["by_push"]) for m, t in motions.items() if "by_push" in t]
    totals = [f"successes over seeds {seeds}: " + ", ".join(cells), *where, *margins, *grids]
    return "\n\n".join([*(table(r) for r in reports), "\n".join(totals)])


def _total_cell(motion: str, total: dict) -> str:
    """Format one motion's successes over the seeds with their rate and its 95 % interval."""
    low, high = total["success_interval"]
    return (
        f"{motion} {total['successes']} of {total['episodes']} ({total['success_rate']:.2f}, "
        f"95 % interval {low:.2f}-{high:.2f})"
    )


def _failed_over(reports: list[dict], motion: str) -> dict:
    """Return one motion's ``failed_at`` over several seeds' reports, its lists joined."""
    parts = [r["eval"][motion]["failed_at"] for r in reports if r["eval"][motion].get("failures")]
    return {key: [x for part in parts for x in part[key]] for key in parts[0]}


def table(report: dict) -> str:
    """Format a report as one row per motion."""
    rows = report["eval"]
    columns = [c for c in _COLUMNS if any(c[0] in f for f in rows.values())]
    header = ["motion", *(title for _, title, _ in columns)]
    lines = [header]
    for motion, figures in rows.items():
        lines.append([motion, *(fmt.format(figures[key]) for key, _, fmt in columns)])
    widths = [max(len(line[i]) for line in lines) for i in range(len(header))]
    first = next(iter(rows.values()))
    push = f", push {first['push_force_n']:.0f} N" if "push_force_n" in first else ""
    rule = ", falls only (no 0.5 m rule)" if first.get("falls_only") else ""
    title = (
        f"{report['policy']} v{report['version']}: {first['episodes']} episodes per motion, "
        f"mass {first['mass_scale']:.2f}{push}{rule}, seed {report['seed']}"
    )
    body = [
        "  ".join(cell.rjust(w) for cell, w in zip(line, widths, strict=True)) for line in lines
    ]
    failures = [
        f"{motion} failures: " + ", ".join(f"{n} {cause}" for cause, n in f["failures"].items())
        for motion, f in rows.items()
        if f.get("failures")
    ]
    where = [_where_line(m, f["failed_at"]) for m, f in rows.items() if f.get("failures")]
    starts = [_start_line(m, f["by_start_phase"]) for m, f in rows.items() if "by_start_phase" in f]
    margins = [_margin_line(m, margin([f["pushes"]])) for m, f in rows.items() if _judged_pushes(f)]
    grids = [_push_grid(m, f["by_push"]) for m, f in rows.items() if "by_push" in f]
    return "\n".join([title, *body, *failures, *where, *starts, *margins, *grids])


def _margin_line(motion: str, near: dict) -> str:
    """Say how near the 0.5 m rule the pushed episodes that succeeded came."""
    if not near["succeeded"]:
        return f"{motion} pushed episodes that succeeded: none"
    return (
        f"{motion} pushed episodes that succeeded: {near['succeeded']}, their largest mean body "
        f"distance median {near['peak_median_m']:.2f} m, {near['close_calls']} within "
        f"{CLOSE_CALL_M:.1f} m of the {FAIL_BODY_ERROR_M:.1f} m rule"
    )


def _where_line(motion: str, at: dict) -> str:
    """Say where the failed episodes' pelvises were against the reference's: ahead of it,
    behind it or beside it (whichever offset is larger), with the median distance of each."""
    ahead, left = np.array(at["ahead_m"]), np.array(at["left_m"])
    distance = np.hypot(ahead, left)
    along = np.abs(ahead) >= np.abs(left)
    groups = {"ahead": along & (ahead > 0), "behind": along & (ahead <= 0), "beside": ~along}
    cells = [
        f"{name} in {n} (median {np.median(distance[rows]):.2f} m)"
        for name, rows in groups.items()
        if (n := int(rows.sum()))
    ]
    phase = np.array(at["phase"])
    line = (
        f"{motion} failed with the pelvis " + ", ".join(cells) + " of the reference's, at "
        f"phases {phase.min():.2f}-{phase.max():.2f}"
    )
    if "after_push_s" in at:
        after = np.array(at["after_push_s"])
        line += (
            f", {after.min():.1f}-{after.max():.1f} s after the push's start "
            f"(median {np.median(after):.1f})"
        )
    return line


def _start_line(motion: str, by_start: dict) -> str:
    """Format one motion's successes per start-phase bin as 'lo-hi k/n' cells."""
    width = 1.0 / by_start["bins"]
    cells = [
        f"{i * width:.2f}-{(i + 1) * width:.2f} {k}/{n}"
        for i, (k, n) in enumerate(zip(by_start["successes"], by_start["episodes"], strict=True))
        if n
    ]
    return f"{motion} successes by start phase: " + ", ".join(cells)


def _push_grid(motion: str, grid: dict) -> str:
    """Format one motion's `by_push` counts as a table of successes/episodes: a row per push
    direction, a column per clip-phase bin."""
    width = 1.0 / grid["bins"]
    header = ["", *(f"{i * width:.2f}-{(i + 1) * width:.2f}" for i in range(grid["bins"]))]
    rows = [header] + [
        [side, *(f"{k}/{n}" for k, n in zip(wins, runs, strict=True))]
        for side, wins, runs in zip(grid["sides"], grid["successes"], grid["episodes"], strict=True)
    ]
    widths = [max(len(row[i]) for row in rows) for i in range(len(header))]
    lines = ["  " + "  ".join(c.rjust(w) for c, w in zip(row, widths, strict=True)) for row in rows]
    title = f"{motion} pushed successes by the push's direction (rows) and clip phase (columns):"
    return "\n".join([title, *lines])


def plot_pushes(report: dict, out_path: str) -> str:
    """Draw every pushed episode of a report (one seed or several) on a polar panel per motion:
    the push's direction from Bob's heading (ahead up, his left to the left) against the clip
    phase it came at (the radius), a green dot where the episode succeeded, a red cross where
    it failed. Return the path written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    reports = report.get("reports", [report])
    motions = list(reports[0]["eval"])
    fig = plt.figure(figsize=(5.2 * len(motions), 5.6))
    for k, motion in enumerate(motions):
        ax = fig.add_subplot(1, len(motions), k + 1, projection="polar")
        ax.set_theta_zero_location("N")  # ahead up, counter-clockwise: his left to the left
        pushes = [r["eval"][motion]["pushes"] for r in reports]
        rows = [
            (math.radians(a), p, ok)
            for push in pushes
            for a, p, ok in zip(push["toward_deg"], push["phase"], push["succeeded"], strict=True)
            if a is not None
        ]
        for ok, style in (
            (True, dict(c="tab:green", marker="o")),
            (False, dict(c="tab:red", marker="x")),
        ):
            chosen = [(a, p) for a, p, good in rows if good is ok]
            if chosen:
                label = f"{'succeeded' if ok else 'failed'} ({len(chosen)})"
                ax.scatter(*zip(*chosen, strict=True), s=28, label=label, **style)
        ax.set_rlim(0.0, 1.0)
        ax.set_rlabel_position(200)
        ax.set_thetagrids(range(0, 360, 45), ["ahead", "", "left", "", "behind", "", "right", ""])
        force = reports[0]["eval"][motion].get("push_force_n", 0.0)
        ax.set_title(f"{motion}: {force:.0f} N pushes; radius: clip phase at the push", pad=18)
        ax.legend(loc="lower left", bbox_to_anchor=(-0.1, -0.12), fontsize="small")
    seeds = ", ".join(str(r["seed"]) for r in reports)
    fig.suptitle(f"{report['policy']} v{report['version']}, seeds {seeds}")
    fig.tight_layout()
    fig.savefig(out_path, dpi=100)
    plt.close(fig)
    return out_path


def main(args: argparse.Namespace) -> int:
    """Print the figures as a table or JSON (and draw the pushes with --plot); 2 on a policy
    that cannot be loaded."""
    try:
        report = evaluate(args)
    except PolicyError as error:
        print(f"bobmimic evaluate: {error}", file=sys.stderr)
        return 2
    print(json.dumps(report, indent=2) if args.json else text(report))
    if args.plot:
        print(
            f"wrote {plot_pushes(report, args.plot)}", file=sys.stderr if args.json else sys.stdout
        )
    return 0
