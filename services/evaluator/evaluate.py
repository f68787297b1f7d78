"""Deterministic evaluation episodes of a policy: pure computation, no bus.

`evaluate_policy` runs one batch of episodes of one motion at one mass scale and returns the
figures of DESIGN section 6. Each of the ``episodes`` environments counts only its first episode
(what the auto-reset starts afterwards is ignored); random state initialisation stays on, seeded,
so the same seed gives the same figures. Per-step errors are averaged over each episode first,
then over episodes, so every episode weighs the same.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch

from shared.env import BobVecEnv
from shared.env.config import EnvConfig, PerturbationConfig
from shared.env.termination import FALL_CAUSES
from shared.rl import ActorCritic, model_from_bytes

FAIL_BODY_ERROR_M = 0.5
"""An episode fails once the mean distance of Bob's bodies to the reference exceeds this (m)."""


def evaluation_config(config: EnvConfig, falls_only: bool = False) -> EnvConfig:
    """Return ``config`` as the evaluator runs it (and `play` and `starts` with it): training's
    random pushes, observation noise and mass spread off, the paper's uniform starts whatever
    training weighted, and no episode ended by a training distance limit tighter than
    FAIL_BODY_ERROR_M (a margin to train under); ``falls_only``: none ended by distance at all."""
    limit = math.inf if falls_only else max(config.termination.max_body_error_m, FAIL_BODY_ERROR_M)
    return dataclasses.replace(
        config,
        perturbations=PerturbationConfig(),
        start_weighting=0.0,
        termination=dataclasses.replace(config.termination, max_body_error_m=limit),
    )


@dataclass
class _Tally:
    """Per-environment sums over the steps of each first episode."""

    n: int
    running: np.ndarray = field(init=False)
    failed: np.ndarray = field(init=False)
    cause: np.ndarray = field(init=False)
    steps: np.ndarray = field(init=False)
    sums: dict[str, np.ndarray] = field(init=False)
    windows: np.ndarray = field(init=False)
    offset: np.ndarray = field(init=False)
    failed_step: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.running = np.ones(self.n, dtype=bool)
        self.failed = np.zeros(self.n, dtype=bool)
        self.cause = np.full(self.n, -1)  # index into FALL_CAUSES of why each episode failed
        self.steps = np.zeros(self.n, dtype=int)
        names = ("return", "body", "relative", "joint", "speed", "heading")
        self.sums = {name: np.zeros(self.n) for name in names}
        self.windows = np.zeros(self.n, dtype=int)  # travel windows counted (commands)
        self.offset = np.full((self.n, 2), np.nan)  # pelvis ahead, left at the failure (m)
        self.failed_step = np.zeros(self.n, dtype=int)  # the step an episode failed on
        self.peak = np.zeros(self.n)  # each episode's largest mean body distance (m)
        self.push_phase = np.full(self.n, np.nan)  # clip phase at each push's start
        self.push_toward = np.full(self.n, np.nan)  # push direction from Bob's heading (rad)

    def add(self, name: str, values: np.ndarray, rows: np.ndarray | None = None) -> None:
        """Add values to the sums of the running environments (and rows, when given)."""
        mask = self.running if rows is None else self.running & rows
        self.sums[name] += np.where(mask, values, 0.0)

    def per_episode(self, name: str) -> np.ndarray:
        """Return each episode's mean of a per-step sum."""
        return self.sums[name] / np.maximum(self.steps, 1)


def _pelvis_offset(obs: np.ndarray, info: dict, done: np.ndarray) -> np.ndarray:
    """Return [N, 2]: Bob's pelvis ahead of and left of the reference's (m, in his heading
    frame) after the last step. An episode that just ended is read from its final observation
    (the env has started the next one in its place)."""
    last = np.where(done[:, None], info["final_obs"][:, :2], obs[:, :2]) if done.any() else obs
    return -last[:, :2]  # obs 0:2 is the reference minus Bob


def max_episode_steps(env: BobVecEnv) -> np.ndarray:
    """Return each env's full episode length in steps: the time limit, or the clip's end."""
    cfg = env.config
    limit = int(round(cfg.termination.episode_seconds / cfg.control_dt))
    out = np.full(env.num_envs, limit)
    for i, motion in enumerate(env.state.motion):
        ref = env.references[motion]
        if ref.loop != "wrap":  # a `none` clip ends when its time reaches the clip duration
            left = (ref.duration - env.state.start_time[i]) / cfg.control_dt
            out[i] = min(limit, max(1, math.ceil(left - 1e-9)))
    return out


class _Travel:
    """Speed and heading of travel under commands, over windows of one gait cycle.

    Within a stride the pelvis speeds up, slows down and sways (a good walker's instantaneous
    speed is 0.14 m/s off its mean and its direction 9 degrees off), so travel is measured by
    the pelvis' displacement over each whole cycle of the clip; an episode that ends before its
    first full cycle is measured over what it had.
    """

    def __init__(self, env: BobVecEnv, speed: np.ndarray, heading: np.ndarray) -> None:
        self.speed, self.heading, self.dt = speed, heading, env.config.control_dt
        durations = np.array([env.references[m].duration for m in env.state.motion])
        self.window = np.maximum(1, np.round(durations / self.dt)).astype(int)
        self.start = env.sim.qpos[:, :2].copy()
        self.start_step = np.zeros(env.num_envs, dtype=int)

    def record(self, tally: _Tally, before: np.ndarray, after: np.ndarray, done) -> None:
        """Count the windows that this step closes (``before``: positions before the step)."""
        end = np.where(done[:, None], before, after)  # a finished env was reset: use its last
        reached = np.where(done, tally.steps - 1, tally.steps)
        span = reached - self.start_step
        closes = tally.running & (
            (span >= self.window) | (done & (tally.windows == 0) & (span > 0))
        )
        if not closes.any():
            return
        travel = end - self.start
        velocity = travel / (np.maximum(span, 1) * self.dt)[:, None]
        speed_error = np.abs(np.hypot(velocity[:, 0], velocity[:, 1]) - self.speed)
        diff = np.arctan2(travel[:, 1], travel[:, 0]) - self.heading
        heading_error = np.abs(np.angle(np.exp(1j * diff)))  # wrapped to [0, pi]
        tally.sums["speed"] += np.where(closes, speed_error, 0.0)
        tally.sums["heading"] += np.where(closes, heading_error, 0.0)
        tally.windows += closes
        self.start = np.where(closes[:, None], end, self.start)
        self.start_step = np.where(closes, reached, self.start_step)


def _record(tally: _Tally, reward: np.ndarray, info: dict, fail_body_error_m: float) -> np.ndarray:
    """Add one step of every running environment to the tally; return which failed on it (a
    fall, or the mean body distance above ``fail_body_error_m``)."""
    tally.steps += tally.running
    far = info["body_error_m"] > fail_body_error_m
    failing = tally.running & ~tally.failed & (info["fell"] | far)
    if failing.any():
        tally.failed_step[failing] = tally.steps[failing]
        causes = info["fall_causes"]
        held = np.stack([causes.get(c, np.zeros_like(far)) for c in FALL_CAUSES])
        held[FALL_CAUSES.index("far_from_reference")] |= far
        tally.cause[failing] = np.argmax(held[:, failing], axis=0)  # the first cause in order
    tally.failed |= failing
    tally.peak = np.where(tally.running, np.maximum(tally.peak, info["body_error_m"]), tally.peak)
    tally.add("return", reward)
    tally.add("body", info["body_error_m"])
    tally.add("relative", info["body_error_relative_m"])
    tally.add("joint", info["joint_error_rad"])
    return failing


def _figures(tally: _Tally, full_steps: np.ndarray, dt: float, commands: bool) -> dict:
    """Reduce the tally to the per-motion figures."""
    out = {
        "episodes": tally.n,
        "episode_length_s": float(tally.steps.mean() * dt),
        "episode_fraction": float(np.minimum(tally.steps / full_steps, 1.0).mean()),
        "success_rate": float(1.0 - tally.failed.mean()),
        "body_pos_error_mm": float(1000.0 * tally.per_episode("body").mean()),
        "body_pos_error_relative_mm": float(1000.0 * tally.per_episode("relative").mean()),
        "joint_angle_error_rad": float(tally.per_episode("joint").mean()),
        "return": float(tally.sums["return"].mean()),
    }
    seen = tally.windows > 0
    if commands and seen.any():
        out["speed_error_mps"] = float((tally.sums["speed"][seen] / tally.windows[seen]).mean())
        heading = tally.sums["heading"][seen] / tally.windows[seen]
        out["heading_error_rad"] = float(heading.mean())
    return out


@dataclass(frozen=True)
class Push:
    """One horizontal push on the pelvis per evaluation episode (DeepMimic's robustness test)."""

    force: float
    """Magnitude (N); episode i pushes toward 2 pi i / episodes, so directions cover the circle."""
    seconds: float = 0.2
    """Duration of the push."""
    window: tuple[float, float] = (0.2, 0.6)
    """The push starts at a seeded uniform fraction of the episode's full length in this range."""

    def schedule(self, full_steps: np.ndarray, dt: float, rng: np.random.Generator):
        """Return each episode's (first step, last step, force [N, 2]) of its push."""
        n = len(full_steps)
        start = (rng.uniform(*self.window, n) * full_steps).astype(int)
        end = start + max(1, int(round(self.seconds / dt)))
        angle = 2.0 * np.pi * np.arange(n) / n
        return start, end, self.force * np.stack([np.cos(angle), np.sin(angle)], axis=1)


def evaluation_episodes(
    env_config: EnvConfig,
    motion: str,
    mass_scale: float,
    episodes: int,
    seed: int,
    push: Push | None = None,
    falls_only: bool = False,
):
    """Return the evaluation's environment, reset (its observations), each episode's full
    length in steps and, with ``push``, each one's push (`Push.schedule`): what
    `evaluate_policy` runs, for tools that replay its episodes (`bobmimic rescue`)."""
    index = env_config.motions.index(motion)
    env_config = evaluation_config(env_config, falls_only)  # only ``push`` perturbs
    env = BobVecEnv(env_config, episodes, seed)
    env.set_mass_scale(mass_scale)
    env.pinned_motion = index
    obs = env.reset()
    if not (env.state.motion == index).all():
        raise RuntimeError(f"could not pin the environments to motion {motion!r}")
    full_steps = max_episode_steps(env)
    pushes = None
    if push is not None:
        rng = np.random.default_rng([seed, 1])  # its own stream: the episodes stay the same
        pushes = push.schedule(full_steps, env_config.control_dt, rng)
    return env, obs, full_steps, pushes


def evaluate_policy(
    model: ActorCritic,
    env_config: EnvConfig,
    motion: str,
    mass_scale: float,
    episodes: int,
    seed: int,
    push: Push | None = None,
    on_step=None,
    start_bins: int = 0,
    causes: bool = False,
    falls_only: bool = False,
) -> dict[str, float]:
    """Run deterministic first episodes of one motion at one mass scale; return its figures.

    ``push``: one push per episode; ``on_step(done, total)`` follows the episodes' progress;
    ``start_bins`` > 0 adds ``by_start_phase``: episodes and successes per start-phase bin;
    ``causes`` adds ``failures``: failed episodes per cause (FALL_CAUSES, the first that held;
    an episode the evaluator fails beyond the training's own distance limit counts as
    far_from_reference), and ``failed_at``: for each failed episode (its index), where Bob's
    pelvis was against the reference's (ahead_m, left_m: in his heading frame), the phase and
    the seconds from the episode's start to the failure (after_start_s); under a push also the
    seconds from the push's start (after_push_s, negative where the episode failed before its
    push), and ``pushes``: every episode's push (`_pushes`).
    ``falls_only``: only a fall fails an episode, however far Bob strays from the reference
    (DeepMimic's push test; the figures say ``falls_only``).
    """
    torch.set_num_threads(1)
    fail_body_error_m = math.inf if falls_only else FAIL_BODY_ERROR_M
    env, obs, full_steps, pushes = evaluation_episodes(
        env_config, motion, mass_scale, episodes, seed, push, falls_only
    )
    env_config = env.config
    start_phase = env.phase()
    commands = env_config.commands.enabled
    travel = _Travel(env, env.state.speed.copy(), env.state.heading.copy()) if commands else None
    tally = _Tally(episodes)
    while tally.running.any():
        if pushes is not None:
            _start_pushes(env, tally, *pushes)
        action = model.act(torch.as_tensor(obs, dtype=torch.float32), deterministic=True)[0]
        before = env.sim.qpos[:, :2].copy()
        obs, reward, terminated, truncated, info = env.step(action.numpy())
        done = terminated | truncated
        failing = _record(tally, reward, info, fail_body_error_m)
        if causes and failing.any():
            tally.offset[failing] = _pelvis_offset(obs, info, done)[failing]
        if travel is not None:
            travel.record(tally, before, env.sim.qpos[:, :2], done)
        tally.running &= ~done
        if on_step is not None:
            on_step(int(np.minimum(tally.steps, full_steps).sum()), int(full_steps.sum()))
    figures = _figures(tally, full_steps, env_config.control_dt, commands)
    if push is not None:
        figures["push_force_n"] = push.force
    if falls_only:
        figures["falls_only"] = True
    if start_bins > 0:
        figures["by_start_phase"] = _by_start_phase(start_phase, ~tally.failed, start_bins)
    if causes:
        counts = np.bincount(tally.cause[tally.failed], minlength=len(FALL_CAUSES))
        failures = zip(FALL_CAUSES, counts, strict=True)
        figures["failures"] = {cause: int(n) for cause, n in failures if n}
        figures["failed_at"] = _failed_at(env, tally, start_phase, pushes)
        if pushes is not None:
            figures["pushes"] = _pushes(tally)
    return {**figures, "mass_scale": mass_scale}


def _failed_at(env: BobVecEnv, tally: _Tally, start_phase: np.ndarray, pushes) -> dict:
    """Return each failed episode's index (under a push: its direction), its pelvis offset from
    the reference's, the clip phase it failed at, the seconds from its start and, with
    ``pushes`` (their schedule), from its push's start."""
    rows = np.flatnonzero(tally.failed)
    dt = env.config.control_dt
    durations = np.array([env.references[m].duration for m in env.state.motion[rows]])
    elapsed = tally.failed_step[rows] * dt / durations
    at = {
        "episode": rows.tolist(),
        "ahead_m": tally.offset[rows, 0].tolist(),
        "left_m": tally.offset[rows, 1].tolist(),
        "phase": ((start_phase[rows] + elapsed) % 1.0).tolist(),
        "after_start_s": (tally.failed_step[rows] * dt).tolist(),
    }
    if pushes is not None:
        at["after_push_s"] = ((tally.failed_step[rows] - pushes[0][rows]) * dt).tolist()
    return at


def _pushes(tally: _Tally) -> dict[str, list]:
    """Return every episode's push: its direction from Bob's heading (degrees, 90 his left),
    the clip phase it started at (None: the episode failed before it), whether the episode
    succeeded and its largest mean body distance to the reference (m; how near the 0.5 m rule
    a pushed episode that succeeded came)."""
    pushed = np.isfinite(tally.push_phase)
    toward, phase = np.degrees(tally.push_toward), tally.push_phase
    return {
        "toward_deg": [float(a) if p else None for a, p in zip(toward, pushed, strict=True)],
        "phase": [float(x) if p else None for x, p in zip(phase, pushed, strict=True)],
        "succeeded": (~tally.failed).tolist(),
        "peak_m": tally.peak.tolist(),
    }


def _by_start_phase(phase: np.ndarray, succeeded: np.ndarray, bins: int) -> dict[str, list]:
    """Return the episodes and successes per bin of their start phase over [0, 1)."""
    index = np.minimum((phase * bins).astype(int), bins - 1)
    return {
        "bins": bins,
        "episodes": np.bincount(index, minlength=bins).tolist(),
        "successes": np.bincount(index, weights=succeeded, minlength=bins).astype(int).tolist(),
    }


def _start_pushes(env: BobVecEnv, tally: _Tally, start, end, force) -> None:
    """Start the push of each running episode that reaches its first push step now, noting
    the clip phase and the push's direction from Bob's heading."""
    rows = np.flatnonzero(tally.running & (tally.steps == start))
    if len(rows):
        env.push(rows, force[rows], int(end[rows[0]] - start[rows[0]]))
        toward = np.arctan2(force[rows, 1], force[rows, 0]) - env.headings(rows)
        tally.push_toward[rows] = np.mod(toward, 2 * np.pi)
        tally.push_phase[rows] = env.phase(rows)


def evaluate_weights(
    blob: bytes,
    env: dict,
    mass_scales: Sequence[float],
    episodes: int,
    seed: int,
    push: Push | None = None,
    push_episodes: int = 0,
) -> tuple[list[dict[str, dict[str, float]]], dict[str, dict[str, float]]]:
    """Evaluate serialised weights on every motion of env at each mass scale, and with ``push``
    also ``push_episodes`` episodes of every motion at full mass under one push each.

    Returns (figures per scale, figures under the push: empty without one).
    """
    torch.set_num_threads(1)
    model, _version = model_from_bytes(blob)
    model.eval()
    config = EnvConfig.from_dict(env)
    by_scale = [
        {m: evaluate_policy(model, config, m, scale, episodes, seed) for m in config.motions}
        for scale in mass_scales
    ]
    pushed = {}
    if push is not None and push_episodes > 0:
        pushed = {
            m: evaluate_policy(model, config, m, 1.0, push_episodes, seed, push=push)
            for m in config.motions
        }
    return by_scale, pushed
