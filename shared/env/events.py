"""Perturbation events: pushes on the pelvis and observation noise (`PerturbationConfig`).

Events draw from the environment's one generator in a fixed order (random pushes before the
physics, noise on each observation as it is built), so the same seed gives the same pushes.
A push lives in the episode state (`push_force`, `push_left`), so random and evaluation pushes
go through the same `push` and `apply_pushes`.
"""

from __future__ import annotations

from collections.abc import Sequence

import mujoco
import numpy as np

from shared.env.config import PerturbationConfig
from shared.env.state import EpisodeState


def push(state: EpisodeState, rows: np.ndarray, force: np.ndarray, steps: int) -> None:
    """Push the pelvis of environments ``rows`` with horizontal ``force`` [len(rows), 2] (N)
    for the next ``steps`` control steps."""
    state.push_force[rows] = force
    state.push_left[rows] = steps


def start_random_pushes(
    rng: np.random.Generator, state: EpisodeState, config: PerturbationConfig, control_dt: float
) -> None:
    """Start a push on each environment not being pushed with probability dt / interval.

    Pushes then come about once per ``push_interval_seconds``, each in a uniform direction with
    a force uniform in [push_force_min, push_force], for ``push_seconds``; none while push_force
    is 0.
    """
    if config.push_force <= 0:
        return
    idle = state.push_left == 0
    start = idle & (rng.random(len(idle)) < control_dt / config.push_interval_seconds)
    for i in np.flatnonzero(start):
        angle = rng.uniform(0, 2 * np.pi)
        force = rng.uniform(config.push_force_min, config.push_force) * np.array(
            [np.cos(angle), np.sin(angle)]
        )
        push(state, np.array([i]), force, max(1, int(round(config.push_seconds / control_dt))))


def apply_pushes(datas: Sequence[mujoco.MjData], state: EpisodeState, pushed: bool) -> bool:
    """Set each pelvis' push force for the coming step (zero where none is under way), count
    the pushes down, and return whether any force is now set.

    ``pushed``: whether the last call set a force; when neither it nor this step pushes, there
    is nothing to write or clear.
    """
    pushing = state.push_left > 0
    if not (pushing.any() or pushed):
        return False
    for i, data in enumerate(datas):
        data.xfrc_applied[1, :2] = state.push_force[i] if pushing[i] else 0.0
    state.push_left = np.maximum(state.push_left - 1, 0)
    return bool(pushing.any())


def add_observation_noise(rng: np.random.Generator, obs: np.ndarray, std: float) -> None:
    """Add Gaussian noise N(0, std^2) to observations [N, D] in place; none while std is 0."""
    if std > 0:
        obs += rng.normal(0.0, std, obs.shape).astype(np.float32)
