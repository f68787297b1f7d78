"""The observation: the paper's 100-dimensional state plus phase, commands and skill.

Layout, in order (all in SI units; the learner's running normaliser standardises them):

| slice | size | what |
| --- | --- | --- |
| 0:3 | 3 | reference pelvis minus Bob's pelvis (x, y in Bob's heading frame); pelvis height |
| 3:6 | 3 | rotation vector of q_ref^-1 q: Bob's pelvis relative to the reference's |
| 6:50 | 44 | joint angles, MJCF order (rad) |
| 50:53 | 3 | root linear velocity in Bob's heading frame (m/s) |
| 53:56 | 3 | root angular velocity in Bob's heading frame (rad/s) |
| 56:100 | 44 | joint velocities, MJCF order (rad/s) |
| 100:102 | 2 | phase as (sin 2 pi phi, cos 2 pi phi): continuous across the loop seam |
| +3 | 3 | with commands: goal speed (m/s), cos and sin of goal heading minus Bob's heading |
| +M | M | with the skill selector: one-hot of the episode's motion |

The heading frame is Bob's pelvis yaw about +Z, so the state is invariant to where Bob stands
and which way he faces.
"""

from __future__ import annotations

import numpy as np

from shared.motion import quat

STATE_DIM = 100
PHASE_DIM = 2
COMMAND_DIM = 3


def observation_dim(commands: bool, motions: int) -> int:
    """Return the observation size for a configuration."""
    return (
        STATE_DIM + PHASE_DIM + (COMMAND_DIM if commands else 0) + (motions if motions > 1 else 0)
    )


def to_heading_frame(yaw: np.ndarray, vectors: np.ndarray) -> np.ndarray:
    """Rotate world vectors [N, 3] by -yaw about +Z."""
    c, s = np.cos(yaw), np.sin(yaw)
    x, y = vectors[:, 0], vectors[:, 1]
    return np.stack([c * x + s * y, -s * x + c * y, vectors[:, 2]], axis=1)


def build_observation(
    qpos: np.ndarray,
    qvel: np.ndarray,
    ref_qpos: np.ndarray,
    phase: np.ndarray,
    command: np.ndarray | None,
    skill: np.ndarray | None,
) -> np.ndarray:
    """Assemble observations [N, dim] from simulated and reference states."""
    root_q = qpos[:, 3:7]
    yaw = quat.yaw(root_q)
    offset = to_heading_frame(yaw, ref_qpos[:, :3] - qpos[:, :3])
    offset[:, 2] = qpos[:, 2]
    relative = quat.to_rotvec(quat.mul(quat.conj(ref_qpos[:, 3:7]), root_q))
    angular_world = quat.rotate(root_q, qvel[:, 3:6])  # MuJoCo's free joint: body-frame omega
    parts = [
        offset,
        relative,
        qpos[:, 7:],
        to_heading_frame(yaw, qvel[:, :3]),
        to_heading_frame(yaw, angular_world),
        qvel[:, 6:],
        np.stack([np.sin(2 * np.pi * phase), np.cos(2 * np.pi * phase)], axis=1),
    ]
    if command is not None:  # columns: speed, goal heading
        delta = command[:, 1] - yaw
        parts.append(np.stack([command[:, 0], np.cos(delta), np.sin(delta)], axis=1))
    if skill is not None:
        parts.append(skill)
    return np.concatenate(parts, axis=1).astype(np.float32)
