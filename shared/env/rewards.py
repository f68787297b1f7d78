"""Imitation reward terms (paper eq. 2-5, 12-13) as small pure functions over batches.

Every function takes arrays whose first axis is the batch and returns one value per row.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import mujoco
import numpy as np

from shared.motion import quat
from shared.robot.constants import REVOLUTE_JOINTS, SPHERICAL_CHAINS
from shared.robot.model import joint_table

_COS_SIN_SHIFT = np.array([0.5 * np.pi, 0.0])


@dataclass(frozen=True)
class JointGroups:
    """Bob's hinges grouped as the DeepMimic joints they reproduce, for the pose term."""

    chain_columns: np.ndarray  # [8, 3] hinge indices per chain; index 44 is a zero pad column
    chain_axes: np.ndarray  # [8, 3, 3] hinge axes per chain (pad axis for the 2-hinge ankles)
    revolute_columns: np.ndarray  # [4] knees and elbows
    chain_basis: np.ndarray  # [8, 8, 4] see chain_quaternions
    chain_bodies: np.ndarray  # [8, 2] body before each chain's first hinge, body of its last


def joint_groups(model: mujoco.MjModel) -> JointGroups:
    """Build the chain tables of Table 1 from the model."""
    names = joint_table().names
    pad = len(names)
    columns, axes, bodies = [], [], []
    for chain in SPHERICAL_CHAINS.values():
        first, last = (model.jnt_bodyid[model.joint(n).id] for n in (chain[0], chain[-1]))
        bodies.append((model.body_parentid[first], last))
        chain_axes = [model.joint(n).axis.copy() for n in chain]
        index = [names.index(n) for n in chain]
        if len(chain) == 2:
            chain_axes.append(np.cross(chain_axes[0], chain_axes[1]))
            index.append(pad)
        columns.append(index)
        axes.append(chain_axes)
    revolute = [names.index(n) for n in REVOLUTE_JOINTS.values()]
    axes = np.array(axes)
    return JointGroups(
        np.array(columns), axes, np.array(revolute), _chain_basis(axes), np.array(bodies)
    )


def _chain_basis(axes: np.ndarray) -> np.ndarray:
    """Return the 8 quaternions B[c, m] that expand each chain's product (see below)."""
    basis = np.empty((len(axes), 8, 4))
    for c, chain in enumerate(axes):
        # Hinge k is cos(t_k/2) * 1 + sin(t_k/2) * (0, axis_k): pick one factor per hinge.
        factors = [(np.array([1.0, 0.0, 0.0, 0.0]), np.r_[0.0, axis]) for axis in chain]
        for m, picks in enumerate(itertools.product((0, 1), repeat=3)):
            first, second, third = (factors[k][p] for k, p in enumerate(picks))
            basis[c, m] = quat.mul(quat.mul(first, second), third)
    return basis


def chain_quaternions(groups: JointGroups, hinges: np.ndarray) -> np.ndarray:
    """Compose each chain's hinge rotations into one quaternion per chain: [N, 8, 4].

    q1 q2 q3 with q_k = c_k + s_k (0, a_k) expands into 8 products c/s x c/s x c/s, each times
    a constant quaternion of the chain: one matmul instead of two quaternion products.
    """
    # cos(t/2) = sin(t/2 + pi/2): one sine gives both factors of every hinge; the pad
    # column (index -1 of the padded angles, always 0) gives cos 1, sin 0.
    padded = np.concatenate([hinges, np.zeros((len(hinges), 1))], axis=1)
    f = np.sin(0.5 * padded[:, groups.chain_columns, None] + _COS_SIN_SHIFT)  # [N, 8, 3, 2]
    terms = (f[:, :, 0, :, None] * f[:, :, 1, None, :]).reshape(len(hinges), -1, 4, 1)
    terms = terms * f[:, :, 2, None, :]  # [N, 8, 4, 2]: in itertools.product order
    return (terms.reshape(len(hinges), -1, 1, 8) @ groups.chain_basis)[:, :, 0]


def body_chain_quaternions(groups: JointGroups, body_quat: np.ndarray) -> np.ndarray:
    """Return each chain's rotation [N, 8, 4] from MuJoCo's world body orientations [N, nbody, 4].

    Bob's bodies have no rest rotation and each chain's hinges are the only joints between its
    two bodies, so this equals `chain_quaternions` of the hinge angles, with no trigonometry.
    """
    ends = body_quat[:, groups.chain_bodies]  # [N, 8, 2, 4]
    return quat.conj_mul(ends[:, :, 0], ends[:, :, 1])


def joint_rotation_errors(
    groups: JointGroups,
    hinges: np.ndarray,
    ref_hinges: np.ndarray,
    root_quat: np.ndarray,
    ref_root_quat: np.ndarray,
    include_root: bool = True,
    chains: np.ndarray | None = None,
    ref_chains: np.ndarray | None = None,
) -> np.ndarray:
    """Return the rotation angle of q_ref (-) q per DeepMimic joint (axis-angle magnitude).

    ``chains``, ``ref_chains``: the chain rotations of each side when already known (from
    `body_chain_quaternions` or an earlier `chain_quaternions`).
    """
    if chains is None:
        chains = chain_quaternions(groups, hinges)
    if ref_chains is None:
        ref_chains = chain_quaternions(groups, ref_hinges)
    # |q_ref . q| is the cosine of half the angle of q_ref (-) q = q_ref q^-1.
    cos_half = np.einsum("ncj,ncj->nc", chains, ref_chains)
    if include_root:  # the root orientation as a ninth spherical joint
        root = np.einsum("nj,nj->n", root_quat, ref_root_quat)
        cos_half = np.concatenate([cos_half, root[:, None]], axis=1)
    spherical = 2.0 * np.arccos(np.minimum(np.abs(cos_half), 1.0))
    revolute = hinges[:, groups.revolute_columns] - ref_hinges[:, groups.revolute_columns]
    return np.concatenate([spherical, np.abs(revolute)], axis=1)


def pose_reward(rotation_errors: np.ndarray, scale: float) -> np.ndarray:
    """r_p = exp(-scale * sum_j |q_ref_j (-) q_j|^2) (eq. 2)."""
    return np.exp(-scale * _sum_squares(rotation_errors))


def velocity_reward(velocity: np.ndarray, ref_velocity: np.ndarray, scale: float) -> np.ndarray:
    """r_v = exp(-scale * sum_j |qdot_ref_j - qdot_j|^2) (eq. 3)."""
    return np.exp(-scale * _sum_squares(ref_velocity - velocity))


def com_reward(com: np.ndarray, ref_com: np.ndarray, scale: float) -> np.ndarray:
    """r_c = exp(-scale * |p_ref_c - p_c|^2), world frame (eq. 4)."""
    return np.exp(-scale * _sum_squares(ref_com - com))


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


def _sum_squares(rows: np.ndarray) -> np.ndarray:
    """Return the sum of squares of each row [N, K] (one einsum: fast on small batches)."""
    return np.einsum("ij,ij->i", rows, rows)
