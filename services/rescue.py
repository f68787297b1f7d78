"""`bobmimic rescue`: could the pushed episodes a policy fails have been saved by any actions?

The pushed walk has stayed at about three in four pushed episodes through more than twenty
changes of how it learns. This command asks the question under all of them: is the failure the
policy's, or Bob's? For each episode that `bobmimic evaluate --push` fails, it replays the same
episode (start, push and all) in a batch of copies and searches, by the cross-entropy method,
for offsets to the policy's actions over a window from the push's start (piecewise linear, one
knot every ``knot_s``): each iteration runs every copy to the end of the episode, keeps the
``elites`` that lasted longest (then: the nearest to the reference) and draws the next offsets
around them. Before the push nothing is changed, so nothing anticipates it; after the window the
policy acts alone, so a rescue must leave Bob where the policy can carry on. An episode is
rescued when one copy meets the evaluator's rule (no fall, the mean body distance to the
reference never above 0.5 m) to its end. With ``refine`` the search goes on after the first
rescue and keeps the smallest offsets that still rescue: the least correction that saves the
episode, for a policy to learn, rather than the first random one, which moves every joint.

A rescue shows the push can be caught by this body from that state: what is missing is the
policy's. An episode the search cannot rescue is evidence, not proof, that it cannot be caught
(the search is local and open-loop). Copy 0 of the first iteration is the policy alone: the
report says whether it failed as the evaluator's episode did, so the replay is checked.

With ``--push 0`` the same question for the episodes that fail without a push (the run's, which
fail soon after starting at a few clip phases): the window then opens at the episode's start,
so the search asks whether any actions carry Bob from that start state to the episode's end.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from services.common import write_json_atomic
from services.evaluator.evaluate import (
    FAIL_BODY_ERROR_M,
    Push,
    evaluate_policy,
    evaluation_config,
    evaluation_episodes,
)
from shared.atomic import write_npz_atomic
from shared.env.config import EnvConfig
from shared.env.vec_env import BobVecEnv
from shared.policy import PolicyError, learner_config_file, load_policy
from shared.rl import ActorCritic
from shared.rl.checkpoint import save_checkpoint
from shared.rl.imitate import ImitateConfig, imitate, load_rescues, stack_rescues
from shared.robot.model import joint_table
from shared.rundir import RunDir

MOVED_MOST = 3
"""How many of the joints the best offsets move most each row names."""


@dataclass(frozen=True)
class Search:
    """The cross-entropy search over action offsets of one episode."""

    samples: int = 32
    """Copies of the episode run per iteration (one of them the best offsets so far)."""
    iterations: int = 10
    """Iterations at most; the search stops at the first copy that succeeds."""
    elites: int = 6
    """Copies whose offsets the next iteration draws around."""
    window_s: float = 1.0
    """The offsets act from the push's start for this long (s)."""
    knot_s: float = 0.1
    """One knot of the piecewise linear offsets every this many seconds."""
    sigma: float = 0.2
    """Initial spread of each knot's offsets (actions span [-1, 1])."""
    min_sigma: float = 0.02
    """The spread never narrows below this."""
    refine: int = 0
    """Iterations after the first rescue that look for the smallest offsets that still rescue
    the episode (0: the first rescue is the answer, random in every joint the search drew)."""

    def __post_init__(self) -> None:
        """Refuse a search that cannot run, naming the field."""
        if self.samples < 2 or not 1 <= self.elites < self.samples:
            raise ValueError(
                f"need samples >= 2 and 1 <= elites < samples, got {self.samples} / {self.elites}"
            )
        if self.iterations < 1 or self.refine < 0:
            raise ValueError(
                f"need iterations >= 1 and refine >= 0, got {self.iterations} / {self.refine}"
            )
        if not (self.window_s > 0 and self.knot_s > 0 and self.sigma > 0 and self.min_sigma > 0):
            raise ValueError("window_s, knot_s, sigma and min_sigma must be positive")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of `bobmimic rescue`."""
    parser.add_argument("policy", help="policy folder (policies/*), run directory or ckpt-*.json")
    parser.add_argument("--motion", help="motion to look at (default: the policy's first)")
    parser.add_argument(
        "--push",
        type=float,
        default=300.0,
        help="push force, N (default 300; 0: the episodes failed without a push, each searched "
        "from its start)",
    )
    parser.add_argument(
        "--seed", type=int, action="append", help="evaluation seed (repeatable; default 123)"
    )
    parser.add_argument("--episodes", type=int, default=20, help="episodes per seed (default 20)")
    parser.add_argument(
        "--only", help="comma-separated episode numbers to search (default: every failed one)"
    )
    defaults = Search()
    parser.add_argument(
        "--samples", type=int, default=defaults.samples, help="copies per iteration"
    )
    parser.add_argument("--iterations", type=int, default=defaults.iterations, help="at most")
    parser.add_argument("--elites", type=int, default=defaults.elites, help="copies kept")
    parser.add_argument(
        "--window", type=float, default=defaults.window_s, help="seconds searched from the push"
    )
    parser.add_argument("--knot", type=float, default=defaults.knot_s, help="seconds per knot")
    parser.add_argument("--sigma", type=float, default=defaults.sigma, help="initial spread")
    parser.add_argument(
        "--refine",
        type=int,
        default=defaults.refine,
        help="iterations after the first rescue that look for the smallest offsets that still "
        "rescue the episode; the smallest found is the one saved and learnt (default 0: the "
        "first rescue)",
    )
    parser.add_argument(
        "--save",
        type=Path,
        metavar="FILE.npz",
        help="keep the rescued episodes' steps (written after each seed: a search stopped early "
        "keeps every finished seed's)",
    )
    parser.add_argument(
        "--learn",
        type=Path,
        metavar="DIR",
        help="fit the policy's actions to the rescued episodes (the windows' corrected actions; "
        "the other steps, the policy's own, hold it in place) and write it as a policy folder",
    )
    fitting = ImitateConfig()
    parser.add_argument("--epochs", type=int, default=fitting.epochs, help="with --learn")
    parser.add_argument(
        "--anchor-weight",
        type=float,
        default=fitting.anchor_weight,
        help="with --learn: weight of a step outside the windows against one inside",
    )
    parser.add_argument(
        "--rescues",
        type=Path,
        action="append",
        metavar="FILE.npz",
        help="with --learn: learn from these saved rescues (repeatable) instead of searching",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON document")


@dataclass(frozen=True)
class Episode:
    """One evaluation episode to replay: where it starts and how it is pushed."""

    start_time: float
    steps: int
    push_step: int
    push_steps: int
    force: np.ndarray
    heading: float
    speed: float
    speed_ratio: float
    start_phase: float


def knot_basis(steps: int, knot_steps: int) -> np.ndarray:
    """Return [steps, K]: the weights of K knots, one every ``knot_steps`` steps from step 0,
    for linear interpolation between them (the last knot at or past the last step)."""
    knots = math.ceil((steps - 1) / knot_steps) + 1 if steps > 1 else 1
    at = np.arange(steps)[:, None] / knot_steps - np.arange(knots)[None, :]
    return np.maximum(0.0, 1.0 - np.abs(at))


def offsets(basis: np.ndarray, knots: np.ndarray) -> np.ndarray:
    """Return the offsets [S, W, A] of knots [S, K, A] (or [K, A]: [W, A]) at every step of the
    window (``basis``: `knot_basis`)."""
    return np.einsum("wk,...ka->...wa", basis, knots)


def rollout(
    model: ActorCritic,
    config: EnvConfig,
    index: int,
    episode: Episode,
    added: np.ndarray,
    log: list | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Run copies of ``episode``, copy j adding ``added[j]`` [W, A] to the policy's actions
    from the push's start (the episode's, without one); return each copy's steps before it
    failed (``episode.steps`` where it never did) and its mean body distance to the reference
    over them (m). ``log``, when given, receives (observations, actions sent) [copies, D] and
    [copies, A] of every step."""
    copies = len(added)
    env = BobVecEnv(config, copies, seed=0)
    env.pinned_motion = index
    env.reset()
    st = env.state
    st.heading[:], st.speed[:], st.speed_ratio[:] = (
        episode.heading,
        episode.speed,
        episode.speed_ratio,
    )
    rows = np.arange(copies)
    obs = env.place(rows, np.full(copies, episode.start_time))
    lasted = np.full(copies, episode.steps)
    error = np.zeros(copies)
    running = np.ones(copies, dtype=bool)
    window = added.shape[1]
    for t in range(episode.steps):
        if t == episode.push_step and episode.push_steps:
            env.push(rows, np.tile(episode.force, (copies, 1)), episode.push_steps)
        action = model.act(torch.as_tensor(obs, dtype=torch.float32), deterministic=True)[0]
        action = action.numpy()
        if 0 <= t - episode.push_step < window:
            action = action + added[:, t - episode.push_step]
        if log is not None:
            log.append((obs.copy(), np.asarray(action, np.float32).copy()))
        obs, _, terminated, truncated, info = env.step(action)
        error += np.where(running, info["body_error_m"], 0.0)
        failed = running & (info["fell"] | (info["body_error_m"] > FAIL_BODY_ERROR_M))
        lasted[failed] = t
        running &= ~(failed | terminated | truncated)
        if not running.any():
            break
    return lasted, error / np.maximum(lasted, 1)


SHRINK = (0.75, 0.5, 0.25)
"""While refining, copies 1-3 of each iteration run the smallest rescue so far scaled by these
(the rest are drawn around the elites as before)."""


def search(
    model: ActorCritic,
    config: EnvConfig,
    index: int,
    episode: Episode,
    plan: Search,
    rng: np.random.Generator,
) -> dict:
    """Search offsets that carry ``episode`` to its end, then (``plan.refine`` iterations) the
    smallest offsets that still do; return what the search found."""
    dt = config.control_dt
    window = max(1, min(int(round(plan.window_s / dt)), episode.steps - episode.push_step))
    knot_steps = max(1, int(round(plan.knot_s / dt)))
    basis = knot_basis(window, knot_steps)
    act_dim = model.act_dim
    mean = np.zeros((basis.shape[1], act_dim))
    sigma = np.full_like(mean, plan.sigma)
    best, best_score, replayed, by_chance = mean.copy(), -np.inf, None, 0.0
    steps = None  # the kept rescue's observations and actions
    sizes: list[float] = []  # mean squared offset of each rescue kept, the first one first
    lasted_by_iteration, found_at = [], None  # found_at: the iteration of the first rescue
    for iteration in range(plan.iterations + plan.refine):
        refining = found_at is not None
        knots = mean + sigma * rng.standard_normal((plan.samples, *mean.shape))
        knots[0] = best if iteration else 0.0  # copy 0: the policy alone, then the best so far
        if refining:  # the smallest rescue so far, scaled down
            shrunk = min(len(SHRINK), plan.samples - 1)
            knots[1 : 1 + shrunk] = best * np.array(SHRINK[:shrunk])[:, None, None]
        log: list = []
        added = offsets(basis, knots)
        lasted, error = rollout(model, config, index, episode, added, log)
        if iteration == 0:  # copy 0 the policy alone, the rest random offsets around it
            replayed = int(lasted[0])
            by_chance = float(np.mean(lasted[1:] >= episode.steps))
        lasted_by_iteration.append(int(lasted.max()))
        rescues, size = lasted >= episode.steps, (added**2).mean(axis=(1, 2))
        if refining:  # the rescues first, the smallest first; then the longest lasting
            order = np.lexsort((np.where(rescues, size, error - lasted), ~rescues))
        else:
            score = lasted - error  # longest first, then nearest (error < 0.5 m: never a step)
            order = np.argsort(-score)
            if score[order[0]] > best_score:
                best, best_score = knots[order[0]].copy(), float(score[order[0]])
        if rescues.any():
            # the first rescue: its first copy, as it came; then only a smaller one replaces it
            kept = int(order[0]) if refining else int(np.argmax(lasted))
            if not refining or size[kept] < sizes[-1]:
                best, steps = knots[kept].copy(), _rescue_steps(log, kept, episode, window)
                sizes.append(float(size[kept]))
            found_at = iteration if found_at is None else found_at
        if found_at is None and iteration + 1 == plan.iterations:
            break  # not rescued
        if found_at is not None and iteration - found_at == plan.refine:
            break  # refined for as many iterations as asked (none: the first rescue)
        elite = knots[order[: plan.elites]]
        mean, sigma = elite.mean(axis=0), np.maximum(elite.std(axis=0), plan.min_sigma)
    table = joint_table()
    half_range = 0.5 * (table.upper - table.lower)[table.driven]
    rms = np.sqrt((offsets(basis, best) ** 2).mean(axis=0)) * half_range  # rad per joint
    return {
        # the step the policy alone failed on, counted as the evaluator counts (None: it did not)
        "replayed_failed_after_s": (
            (replayed + 1 - episode.push_step) * dt if replayed < episode.steps else None
        ),
        "rescued": bool(sizes),
        # the share of the first iteration's random offsets (spread ``sigma``) that carried
        # the episode to its end: high, and the failure is a near thing, not a lost cause
        "saved_by_chance": by_chance,
        "iterations": len(lasted_by_iteration),
        "best_lasted_after_push_s": [(n - episode.push_step) * dt for n in lasted_by_iteration],
        "largest_offset": float(np.abs(best).max()),
        # the kept rescue's root mean square offset (action units) as first found and as kept
        # (smaller after refining; equal without)
        "offset_rms_first": math.sqrt(sizes[0]) if sizes else None,
        "offset_rms": math.sqrt(sizes[-1]) if sizes else None,
        # the joints the best offsets move most: root mean square over the window (rad, as
        # the actions span each joint's range; under residual actions, off the reference's)
        "moved_most_rad": {
            table.driven_names[j]: float(rms[j]) for j in np.argsort(-rms)[:MOVED_MOST]
        },
        "knots": best.tolist(),  # the best offsets: `offsets(knots, window)` replays them
        "window_steps": window,
        "knot_steps": knot_steps,
        "steps": steps,
    }


def _rescue_steps(log: list, copy: int, episode: Episode, window: int) -> dict[str, np.ndarray]:
    """Return one copy's observations and actions at every step of a rollout's ``log``, and
    which steps lie in the searched window."""
    t = np.arange(len(log))
    return {
        "obs": np.stack([o[copy] for o, _ in log]),
        "actions": np.stack([a[copy] for _, a in log]),
        "window": (t >= episode.push_step) & (t < episode.push_step + window),
    }


def failed_episodes(
    model: ActorCritic,
    config: EnvConfig,
    motion: str,
    push: Push | None,
    seed: int,
    episodes: int,
) -> tuple[dict, list[Episode]]:
    """Evaluate as `bobmimic evaluate --push` does (``push`` None: as without it); return its
    figures and every episode, an unpushed one with its window at its start."""
    figures = evaluate_policy(model, config, motion, 1.0, episodes, seed, push=push, causes=True)
    env, _, full_steps, pushes = evaluation_episodes(config, motion, 1.0, episodes, seed, push)
    if pushes is None:  # no push: each window opens at step 0, and nothing is pushed
        none = np.zeros(episodes, dtype=int)
        pushes = (none, none, np.zeros((episodes, 2)))
    start, end, force = pushes
    st, start_phase = env.state, env.phase()
    plans = [
        Episode(
            float(st.start_time[i]),
            int(full_steps[i]),
            int(start[i]),
            int(end[i] - start[i]),
            force[i].copy(),
            float(st.heading[i]),
            float(st.speed[i]),
            float(st.speed_ratio[i]),
            float(start_phase[i]),
        )
        for i in range(episodes)
    ]
    return figures, plans


def rescue(
    policy: str,
    motion: str | None,
    force: float,
    seeds: list[int],
    episodes: int,
    only: list[int] | None,
    plan: Search,
    progress=None,
    save: Path | None = None,
) -> tuple[dict, list[dict]]:
    """Search every failed pushed episode of ``policy`` at ``seeds`` (``force`` 0: every failed
    episode without a push, from its start); return the report and the steps of each rescued
    episode (obs, actions, window: `search`). ``save``: a file that holds the rescues so far
    after each seed (written whole and renamed, so a search stopped or killed at any moment
    keeps every finished seed's)."""
    if not force >= 0:  # NaN included
        raise ValueError(f"--push must be a force >= 0 N (0: no push), got {force}")
    torch.set_num_threads(1)
    model, version, config = load_policy(policy)
    motion = motion or config.motions[0]
    if motion not in config.motions:
        raise PolicyError(f"the policy was trained on {list(config.motions)}, not {motion!r}")
    index = config.motions.index(motion)
    replay = evaluation_config(config)
    push = Push(force) if force > 0 else None
    rows, rescued = [], []
    for seed in seeds:
        figures, plans = failed_episodes(model, config, motion, push, seed, episodes)
        at, pushed = figures["failed_at"], figures.get("pushes")
        after_window = at["after_start_s"] if push is None else at["after_push_s"]
        chosen = [
            (e, after)
            for e, after in zip(at["episode"], after_window, strict=True)
            if after >= 0 and (only is None or e in only)  # failed after its push
        ]
        for e, after in chosen:
            if progress is not None:
                progress(f"seed {seed} episode {e}")
            found = search(model, replay, index, plans[e], plan, np.random.default_rng([seed, e]))
            steps = found.pop("steps")
            if steps is not None:
                rescued.append(steps)
            rows.append(
                {
                    "seed": seed,
                    "episode": e,
                    # without a push: no direction, and the phase the episode started at
                    "toward_deg": None if push is None else pushed["toward_deg"][e],
                    "phase": plans[e].start_phase if push is None else pushed["phase"][e],
                    "failed_after_s": after,
                    **found,
                }
            )
        if save is not None and rescued:
            save_rescues(save, rescued)
    report = {
        "policy": policy,
        "version": version,
        "motion": motion,
        "push_n": force,
        "seeds": seeds,
        "episodes": episodes,
        "search": asdict(plan),
        "searched": len(rows),
        "rescued": sum(r["rescued"] for r in rows),
        "rows": rows,
    }
    return report, rescued


def save_rescues(path: Path, rescued: list[dict]) -> None:
    """Write the rescued episodes' steps (`stack_rescues`) to ``path`` (``.npz`` added if it
    lacks it, as numpy does) through a temporary file and a rename."""
    named = path if path.suffix == ".npz" else path.with_name(path.name + ".npz")
    write_npz_atomic(named, stack_rescues(rescued), compress=True)


def learn(policy: str, data: dict[str, np.ndarray], out: Path, config: ImitateConfig) -> dict:
    """Fit ``policy`` to the rescues ``data`` (`imitate`) and write it to ``out`` as a policy
    folder (its learner_config.json the policy's own, plus how it was fitted)."""
    model, version, _env = load_policy(policy)
    history = imitate(model, data["obs"], data["actions"], data["window"], config)
    optimizer = torch.optim.Adam(model.parameters())
    out.mkdir(parents=True, exist_ok=True)
    save_checkpoint(
        out, model, optimizer, version=version, counters={"rescue_steps": len(data["obs"])}
    )
    source = json.loads(learner_config_file(policy).read_text())
    source["rescue"] = {"from": policy, "version": version, "imitate": asdict(config)}
    write_json_atomic(RunDir(out).config("learner"), source)
    return {"out": str(out), "before": history[0], "after": history[-1], "steps": len(data["obs"])}


def table(report: dict) -> str:
    """Format a report: one row per searched episode (without a push: the phase it started at,
    the seconds counted from its start)."""
    plan, pushed = report["search"], report["push_n"] > 0
    under = f"under {report['push_n']:g} N" if pushed else "without a push"
    kind, since = ("pushed ", "push") if pushed else ("", "start")
    origin = "push" if pushed else "episode's start"
    lines = [
        f"{report['policy']} v{report['version']}, {report['motion']} {under} "
        f"(seeds {', '.join(map(str, report['seeds']))}): rescued {report['rescued']} of "
        f"{report['searched']} failed {kind}episodes, searching {plan['window_s']:g} s of "
        f"action offsets from each {origin} "
        f"({plan['samples']} copies x up to {plan['iterations']} iterations)",
        f"seed  episode  toward  phase  failed after  replayed  by chance  rescued  lasted after "
        f"{since}, per iteration (s); joints moved most (rms rad)",
    ]
    for r in report["rows"]:
        lasted = " ".join(f"{s:.2f}" for s in r["best_lasted_after_push_s"])
        replayed = r["replayed_failed_after_s"]
        replayed = "never" if replayed is None else f"{replayed:.2f} s"
        toward = "-" if r["toward_deg"] is None else f"{r['toward_deg']:.0f}d"
        lines.append(
            f"{r['seed']:>4}  {r['episode']:>7}  {toward:>6}  {r['phase']:>5.2f}  "
            f"{r['failed_after_s']:>10.2f} s  {replayed:>8}  {r['saved_by_chance']:>9.2f}  "
            f"{'yes' if r['rescued'] else 'no':>7}  {lasted}; "
            + ", ".join(f"{name} {rad:.2f}" for name, rad in r["moved_most_rad"].items())
            + _sizes(r)
        )
    return "\n".join(lines)


def _sizes(row: dict) -> str:
    """Return a rescued row's offset size in words (first and kept, once refining shrank it)."""
    if not row["rescued"]:
        return ""
    said = f"; offsets rms {row['offset_rms']:.3f}"
    if row["offset_rms"] < row["offset_rms_first"]:
        said += f" (first rescue {row['offset_rms_first']:.3f})"
    return said


def main(args: argparse.Namespace) -> int:
    """Print the report as a table or JSON (with --save and --learn: keep and learn from the
    rescues); 2 on a policy or option that cannot be used."""
    try:
        plan = Search(
            samples=args.samples,
            iterations=args.iterations,
            elites=args.elites,
            window_s=args.window,
            knot_s=args.knot,
            sigma=args.sigma,
            refine=args.refine,
        )
        fitting = ImitateConfig(epochs=args.epochs, anchor_weight=args.anchor_weight)
        only = [int(e) for e in args.only.split(",")] if args.only else None
        if args.rescues:
            if not args.learn:
                raise ValueError("--rescues needs --learn DIR")
            report = learn(args.policy, load_rescues(args.rescues), args.learn, fitting)
            print(json.dumps(report, indent=2))
            return 0
        report, rescued = rescue(
            args.policy,
            args.motion,
            args.push,
            args.seed or [123],
            args.episodes,
            only,
            plan,
            progress=lambda what: print(f"bobmimic rescue: searching {what}", file=sys.stderr),
            save=args.save,
        )
        if not rescued and (args.save or args.learn):
            print(
                "bobmimic rescue: no episode was rescued: nothing to save or learn", file=sys.stderr
            )
        elif args.learn:
            report["learnt"] = learn(args.policy, stack_rescues(rescued), args.learn, fitting)
    except (ValueError, PolicyError) as error:
        print(f"bobmimic rescue: {error}", file=sys.stderr)
        return 2
    print(json.dumps(report, indent=2) if args.json else table(report))
    return 0
