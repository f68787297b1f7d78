"""Deterministic evaluation episodes of a policy: pure computation, no bus.

`evaluate_policy` runs one batch of episodes of one motion at one mass scale and returns the
figures of DESIGN section 6. Each of the ``episodes`` environments counts only its first episode
(what the auto-reset starts afterwards is ignored); random state initialisation stays on, seeded,
so the same seed gives the same figures. Per-step errors are averaged over each episode first,
then over episodes, so every episode weighs the same.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch

from shared.env import BobVecEnv
from shared.env.config import EnvConfig
from shared.rl import ActorCritic, model_from_bytes

FAIL_BODY_ERROR_M = 0.5
"""An episode fails once the mean distance of Bob's bodies to the reference exceeds this (m)."""


@dataclass
class _Tally:
    """Per-environment sums over the steps of each first episode."""

    n: int
    running: np.ndarray = field(init=False)
    failed: np.ndarray = field(init=False)
    steps: np.ndarray = field(init=False)
    sums: dict[str, np.ndarray] = field(init=False)
    heading_steps: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.running = np.ones(self.n, dtype=bool)
        self.failed = np.zeros(self.n, dtype=bool)
        self.steps = np.zeros(self.n, dtype=int)
        names = ("return", "body", "relative", "joint", "speed", "heading")
        self.sums = {name: np.zeros(self.n) for name in names}
        self.heading_steps = np.zeros(self.n, dtype=int)

    def add(self, name: str, values: np.ndarray, rows: np.ndarray | None = None) -> None:
        """Add values to the sums of the running environments (and rows, when given)."""
        mask = self.running if rows is None else self.running & rows
        self.sums[name] += np.where(mask, values, 0.0)

    def per_episode(self, name: str) -> np.ndarray:
        """Return each episode's mean of a per-step sum."""
        return self.sums[name] / np.maximum(self.steps, 1)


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


def _heading_errors(env: BobVecEnv, heading: np.ndarray) -> np.ndarray:
    """Return the angle between each env's horizontal velocity and its commanded heading."""
    velocity = np.stack([data.qvel[:2] for data in env.datas])
    diff = np.arctan2(velocity[:, 1], velocity[:, 0]) - heading
    return np.abs(np.angle(np.exp(1j * diff)))  # wrapped to [0, pi]


def _record(
    tally: _Tally,
    env: BobVecEnv,
    reward: np.ndarray,
    info: dict,
    done: np.ndarray,
    command: tuple[np.ndarray, np.ndarray] | None,
) -> None:
    """Add one step of every running environment to the tally (command: speed, heading)."""
    tally.steps += tally.running
    tally.failed |= tally.running & (info["fell"] | (info["body_error_m"] > FAIL_BODY_ERROR_M))
    tally.add("return", reward)
    tally.add("body", info["body_error_m"])
    tally.add("relative", info["body_error_relative_m"])
    tally.add("joint", info["joint_error_rad"])
    if command is not None:
        speed, heading = command
        tally.add("speed", np.abs(info["speed"] - speed))
        live = ~done  # a finished env was reset: its velocity is the next episode's
        tally.add("heading", _heading_errors(env, heading), rows=live)
        tally.heading_steps += tally.running & live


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
    if commands:
        out["speed_error_mps"] = float(tally.per_episode("speed").mean())
        seen = tally.heading_steps > 0
        if seen.any():
            heading = tally.sums["heading"][seen] / tally.heading_steps[seen]
            out["heading_error_rad"] = float(heading.mean())
    return out


def evaluate_policy(
    model: ActorCritic,
    env_config: EnvConfig,
    motion: str,
    mass_scale: float,
    episodes: int,
    seed: int,
) -> dict[str, float]:
    """Run deterministic first episodes of one motion at one mass scale; return its figures."""
    torch.set_num_threads(1)
    index = env_config.motions.index(motion)
    env = BobVecEnv(env_config, episodes, seed)
    env.set_mass_scale(mass_scale)
    env.pinned_motion = index
    obs = env.reset()
    if not (env.state.motion == index).all():
        raise RuntimeError(f"could not pin the environments to motion {motion!r}")
    full_steps = max_episode_steps(env)
    commands = env_config.commands.enabled
    speed, heading = env.state.speed.copy(), env.state.heading.copy()
    tally = _Tally(episodes)
    while tally.running.any():
        action = model.act(torch.as_tensor(obs, dtype=torch.float32), deterministic=True)[0]
        obs, reward, terminated, truncated, info = env.step(action.numpy())
        done = terminated | truncated
        _record(tally, env, reward, info, done, (speed, heading) if commands else None)
        tally.running &= ~done
    return {
        **_figures(tally, full_steps, env_config.control_dt, commands),
        "mass_scale": mass_scale,
    }


def evaluate_weights(
    blob: bytes, env: dict, mass_scales: Sequence[float], episodes: int, seed: int
) -> list[dict[str, dict[str, float]]]:
    """Evaluate serialised weights on every motion of env at each mass scale (figures per scale)."""
    torch.set_num_threads(1)
    model, _version = model_from_bytes(blob)
    model.eval()
    config = EnvConfig.from_dict(env)
    return [
        {m: evaluate_policy(model, config, m, scale, episodes, seed) for m in config.motions}
        for scale in mass_scales
    ]
