"""Imitation reward terms (paper eq. 2-5, 12-13) as small pure functions over batches.

Every function takes arrays whose first axis is the batch and returns one value per row.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from shared.motion import quat
from shared.robot.constants import REVOLUTE_JOINTS, SPHERICAL_CHAINS
from shared.robot.model import joint_table


@dataclass(frozen=True)
class JointGroups:
    """Bob's hinges grouped as the DeepMimic joints they reproduce, for the pose term."""

    chain_columns: np.ndarray  # [8, 3] hinge indices per chain; index 44 is a zero pad column
    chain_axes: np.ndarray  # [8, 3, 3] hinge axes per chain (pad axis for the 2-hinge ankles)
    revolute_columns: np.ndarray  # [4] knees and elbows


def joint_groups(model: mujoco.MjModel) -> JointGroups:
    """Build the chain tables of Table 1 from the model."""
    names = joint_table().names
    pad = len(names)
    columns, axes = [], []
    for chain in SPHERICAL_CHAINS.values():
        chain_axes = [model.joint(n).axis.copy() for n in chain]
        index = [names.index(n) for n in chain]
        if len(chain) == 2:
            chain_axes.append(np.cross(chain_axes[0], chain_axes[1]))
            index.append(pad)
        columns.append(index)
        axes.append(chain_axes)
    revolute = [names.index(n) for n in REVOLUTE_JOINTS.values()]
    return JointGroups(np.array(columns), np.array(axes), np.array(revolute))


def chain_quaternions(groups: JointGroups, hinges: np.ndarray) -> np.ndarray:
    """Compose each chain's hinge rotations into one quaternion per chain: [N, 8, 4]."""
    padded = np.concatenate([hinges, np.zeros((len(hinges), 1))], axis=1)
    angles = padded[:, groups.chain_columns]  # [N, 8, 3]
    q = quat.from_axis_angle(groups.chain_axes[:, 0], angles[..., 0])
    q = quat.mul(q, quat.from_axis_angle(groups.chain_axes[:, 1], angles[..., 1]))
    return quat.mul(q, quat.from_axis_angle(groups.chain_axes[:, 2], angles[..., 2]))


def joint_rotation_errors(
    groups: JointGroups,
    hinges: np.ndarray,
    ref_hinges: np.ndarray,
    root_quat: np.ndarray,
    ref_root_quat: np.ndarray,
    include_root: bool = True,
) -> np.ndarray:
    """Return the rotation angle of q_ref (-) q per DeepMimic joint (axis-angle magnitude)."""
    n = len(hinges)
    both = chain_quaternions(groups, np.concatenate([hinges, ref_hinges]))  # one batched call
    sim, ref = both[:n], both[n:]
    if include_root:  # the root orientation as a ninth spherical joint
        sim = np.concatenate([sim, root_quat[:, None]], axis=1)
        ref = np.concatenate([ref, ref_root_quat[:, None]], axis=1)
    spherical = quat.angle(quat.mul(ref, quat.conj(sim)))
    revolute = hinges[:, groups.revolute_columns] - ref_hinges[:, groups.revolute_columns]
    return np.concatenate([spherical, np.abs(revolute)], axis=1)


def pose_reward(rotation_errors: np.ndarray, scale: float) -> np.ndarray:
    """r_p = exp(-scale * sum_j |q_ref_j (-) q_j|^2) (eq. 2)."""
    return np.exp(-scale * np.sum(rotation_errors**2, axis=1))


def velocity_reward(velocity: np.ndarray, ref_velocity: np.ndarray, scale: float) -> np.ndarray:
    """r_v = exp(-scale * sum_j |qdot_ref_j - qdot_j|^2) (eq. 3)."""
    return np.exp(-scale * np.sum((ref_velocity - velocity) ** 2, axis=1))


def com_reward(com: np.ndarray, ref_com: np.ndarray, scale: float) -> np.ndarray:
    """r_c = exp(-scale * |p_ref_c - p_c|^2), world frame (eq. 4)."""
    return np.exp(-scale * np.sum((ref_com - com) ** 2, axis=1))


def end_effector_reward(
    effectors: np.ndarray, ref_effectors: np.ndarray, scale: float
) -> np.ndarray:
    """r_e = exp(-scale * sum_e |p_ref_e - p_e|^2), positions relative to the pelvis."""
    return np.exp(-scale * np.sum((ref_effectors - effectors) ** 2, axis=(1, 2)))


def goal_reward(
    root_velocity_xy: np.ndarray, heading: np.ndarray, speed: np.ndarray, scale: float
) -> np.ndarray:
    """r_goal = exp(-scale * max(v_goal - v . d_heading, 0)^2) (eq. 12-13)."""
    direction = np.stack([np.cos(heading), np.sin(heading)], axis=1)
    projected = np.sum(root_velocity_xy * direction, axis=1)
    return np.exp(-scale * np.maximum(speed - projected, 0.0) ** 2)
