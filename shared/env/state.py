"""The batch state that the environment's parts read: Bob, his reference and the episodes.

One row per environment in every array. The parts (reference, rewards, termination, events)
read these containers and own none of them; `BobVecEnv` allocates and fills them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np


@dataclass(frozen=True)
class SimState:
    """What the reward, termination and observation read of every simulation, one row each.

    Views into buffers that every step overwrites: read them, never keep them.
    """

    qpos: np.ndarray  # [N, nq]
    qvel: np.ndarray  # [N, nv]
    body_pos: np.ndarray  # [N, nbody-1, 3] world positions of Bob's bodies
    body_quat: np.ndarray  # [N, nbody, 4] world orientations (world body first)
    pelvis_rotation: np.ndarray  # [N, 3, 3]
    geom_height: np.ndarray  # [N, ngeom] world z of every geom's centre


class ReferenceSample(NamedTuple):
    """The reference of every environment at one time, in its command frame."""

    qpos: np.ndarray  # [N, nq]
    qvel: np.ndarray  # [N, nv]
    body_pos: np.ndarray  # [N, nbody-1, 3] world positions of the reference's bodies
    chains: np.ndarray  # [N, 8, 4] rotation of each spherical joint chain (the pose term's)


@dataclass
class EpisodeState:
    """Per-environment episode variables, one row per environment."""

    motion: np.ndarray  # [N] index into config.motions
    start_time: np.ndarray  # [N] reference time at reset (s)
    steps: np.ndarray  # [N] control steps taken
    heading: np.ndarray  # [N] commanded heading (rad); 0 without commands
    speed: np.ndarray  # [N] commanded speed (m/s); the clip's own without commands
    speed_ratio: np.ndarray  # [N] commanded speed / clip speed
    returns: np.ndarray  # [N] undiscounted return so far
    push_left: np.ndarray  # [N] control steps of the current push still to apply
    push_force: np.ndarray  # [N, 2] current push (N)

    @classmethod
    def zeros(cls, num_envs: int) -> EpisodeState:
        """Return the state of ``num_envs`` environments before their first reset."""
        return cls(
            motion=np.zeros(num_envs, dtype=int),
            start_time=np.zeros(num_envs),
            steps=np.zeros(num_envs, dtype=int),
            heading=np.zeros(num_envs),
            speed=np.zeros(num_envs),
            speed_ratio=np.ones(num_envs),
            returns=np.zeros(num_envs),
            push_left=np.zeros(num_envs, dtype=int),
            push_force=np.zeros((num_envs, 2)),
        )
