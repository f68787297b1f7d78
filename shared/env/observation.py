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
| +32 F | 32 F | with F future frames (`future_frames`): 32 per frame, below |
| +6 H | 6 H | with H past steps (`velocity_history`): pelvis velocities then, heading frame now |
| +4 | 4 | with `foot_heights`: how high each foot and its toes are above the floor (m), below |
| +3 | 3 | with `critic_sees_push`, the critic's alone: push force (x, y, heading frame), s left |
| +3 | 3 | with `critic_sees_next_push`, the critic's alone: the next push's force, s until it |

Per future frame k steps ahead: the reference pelvis at t + k dt minus Bob's (x, y in Bob's
heading frame), the reference pelvis' height, the rotation vector of q_ref(t + k dt)^-1 q, and
the reference's 26 driven joint angles (actuator order).

The past velocities show what changed them from one step to the next (a push's onset, a foot's
landing), which one step's state does not.

The foot heights are, for the left foot, the left toes, the right foot and the right toes in
that order (`FOOT_PARTS`), the bottom of each body's lowest collision sphere above the floor:
0 while it stands on it (a little below while the contact gives), positive in the air. Joint
angles and the pelvis' height hold them too, through the legs' kinematics; here they are read
off directly, as a sole's contact switch would tell a robot which foot is down.

The critic-only inputs come last, so the policy reads a prefix of the observation (the first
`policy_dim`, `shared.rl.model.ActorCritic`): training knows of a push that Bob's senses would
only show through its effect, and a value that knows it judges his answer to it more fairly.

The heading frame is Bob's pelvis yaw about +Z, so the state is invariant to where Bob stands
and which way he faces.
"""

from __future__ import annotations

import mujoco
import numpy as np

from shared.motion import quat
from shared.robot.constants import MAPPED_JOINTS
from shared.robot.model import foot_sphere_geoms

STATE_DIM = 100
PHASE_DIM = 2
COMMAND_DIM = 3
FUTURE_DIM = 6 + len(MAPPED_JOINTS)
"""Per future frame: pelvis offset and height (3), relative rotation (3), driven angles (26)."""
HISTORY_DIM = 6
"""Per past step: the pelvis' linear (3) and angular (3) velocity then, in the heading frame now."""
FOOT_PARTS = ("lFoot", "lToes", "rFoot", "rToes")
"""The bodies of the foot-height block, in its order: each the lowest of its collision spheres."""
FOOT_DIM = len(FOOT_PARTS)
CRITIC_PUSH_DIM = 3
"""The critic's own inputs under `critic_sees_push`: the push's force (2) and seconds left."""


def observation_dim(
    commands: bool,
    motions: int,
    future_frames: int = 0,
    critic_push: bool = False,
    history_steps: int = 0,
    critic_next_push: bool = False,
    feet: bool = False,
) -> int:
    """Return the observation size for a configuration."""
    return (
        STATE_DIM
        + PHASE_DIM
        + (COMMAND_DIM if commands else 0)
        + (motions if motions > 1 else 0)
        + FUTURE_DIM * future_frames
        + HISTORY_DIM * history_steps
        + (FOOT_DIM if feet else 0)
        + (CRITIC_PUSH_DIM if critic_push else 0)
        + (CRITIC_PUSH_DIM if critic_next_push else 0)
    )


def foot_spheres(model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
    """Return the foot block's collision spheres, [FOOT_DIM, K] geom ids (a body with fewer
    than K repeats its first) and their radii, for `foot_heights`."""
    spheres = foot_sphere_geoms(model)
    bodies = [model.body(name).id for name in FOOT_PARTS]
    parts = [[g for g in spheres if model.geom_bodyid[g] == body] for body in bodies]
    width = max(len(part) for part in parts)
    geoms = np.array([part + part[:1] * (width - len(part)) for part in parts])
    return geoms, model.geom_size[geoms, 0]


def foot_heights(geom_height: np.ndarray, spheres: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """Return each foot body's lowest sphere bottom above the floor [N, FOOT_DIM] (m), from the
    geoms' centre heights [N, ngeom] and `foot_spheres`."""
    geoms, radii = spheres
    return (geom_height[:, geoms] - radii).min(axis=2)


def pelvis_velocities(qvel: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """Return the pelvis' linear and angular velocity in the world [N, 2, 3] from qvel [N, nv]
    and the pelvis rotation matrices [N, 3, 3] (MuJoCo's free joint gives omega in the body
    frame)."""
    return np.stack([qvel[:, :3], (rotation @ qvel[:, 3:6, None])[..., 0]], axis=1)


def build_observation(
    qpos: np.ndarray,
    qvel: np.ndarray,
    ref_qpos: np.ndarray,
    phase: np.ndarray,
    command: np.ndarray | None,
    skill: np.ndarray | None,
    root_rotation: np.ndarray | None = None,
    relative_rotation: np.ndarray | None = None,
    future: tuple[np.ndarray, np.ndarray] | None = None,
    push: tuple[np.ndarray, np.ndarray] | None = None,
    history: np.ndarray | None = None,
    next_push: tuple[np.ndarray, np.ndarray] | None = None,
    feet: np.ndarray | None = None,
) -> np.ndarray:
    """Assemble observations [N, dim] from simulated and reference states.

    When already known: ``root_rotation``, the pelvis rotation matrices [N, 3, 3] (MuJoCo's
    xmat), and ``relative_rotation``, the pelvis quaternion relative to the reference's.
    ``future``: the reference's qpos at the future frames [F, N, nq] and the driven joints'
    qpos columns, for the future-frame block. ``history``: the pelvis' linear and angular
    velocity in the world at each past step [H, N, 2, 3], for the history block. ``feet``: the
    foot parts' heights above the floor [N, FOOT_DIM], for the foot block. ``push``: the
    push under way, its horizontal force in the world [N, 2] (N) and seconds left [N], for the
    critic's block; ``next_push``, the next random push's force [N, 2] (N) and seconds until it
    starts [N], for the block after it.
    """
    n = len(qpos)
    rotation = quat.to_matrix(qpos[:, 3:7]) if root_rotation is None else root_rotation
    yaw = np.arctan2(rotation[:, 1, 0], rotation[:, 0, 0])  # heading of the pelvis' +X axis
    c, s = np.cos(yaw), np.sin(yaw)
    to_heading = np.zeros((n, 3, 3))  # Rz(-yaw), transposed: row vectors times it
    to_heading[:, 0, 0] = to_heading[:, 1, 1] = c
    to_heading[:, 0, 1], to_heading[:, 1, 0] = -s, s
    to_heading[:, 2, 2] = 1.0
    world = np.empty((n, 3, 3))  # reference offset, linear and angular velocity (world)
    world[:, 0] = ref_qpos[:, :3] - qpos[:, :3]
    world[:, 1:] = pelvis_velocities(qvel, rotation)
    local = world @ to_heading
    dim = STATE_DIM + PHASE_DIM
    extra = (0 if command is None else COMMAND_DIM) + (0 if skill is None else skill.shape[1])
    extra += 0 if future is None else FUTURE_DIM * len(future[0])
    extra += 0 if history is None else HISTORY_DIM * len(history)
    extra += 0 if feet is None else FOOT_DIM
    extra += (0 if push is None else CRITIC_PUSH_DIM) + (
        0 if next_push is None else CRITIC_PUSH_DIM
    )
    obs = np.empty((n, dim + extra), dtype=np.float32)
    obs[:, 0:2] = local[:, 0, :2]
    obs[:, 2] = qpos[:, 2]
    if relative_rotation is None:
        relative_rotation = quat.conj_mul(ref_qpos[:, 3:7], qpos[:, 3:7])
    obs[:, 3:6] = quat.to_rotvec(relative_rotation)
    obs[:, 6:50] = qpos[:, 7:]
    obs[:, 50:56] = local[:, 1:].reshape(n, 6)
    obs[:, 56:100] = qvel[:, 6:]
    angle = 2 * np.pi * phase
    obs[:, 100], obs[:, 101] = np.sin(angle), np.cos(angle)
    if command is not None:  # columns: speed, goal heading
        delta = command[:, 1] - yaw
        obs[:, dim], obs[:, dim + 1], obs[:, dim + 2] = command[:, 0], np.cos(delta), np.sin(delta)
        dim += COMMAND_DIM
    if skill is not None:
        obs[:, dim : dim + skill.shape[1]] = skill
        dim += skill.shape[1]
    if future is not None:
        frames, driven = future
        for ahead in frames:  # the current frame's quantities, against a later reference
            offset = (ahead[:, None, :3] - qpos[:, None, :3]) @ to_heading
            obs[:, dim : dim + 2] = offset[:, 0, :2]
            obs[:, dim + 2] = ahead[:, 2]
            obs[:, dim + 3 : dim + 6] = quat.to_rotvec(quat.conj_mul(ahead[:, 3:7], qpos[:, 3:7]))
            obs[:, dim + 6 : dim + FUTURE_DIM] = ahead[:, driven]
            dim += FUTURE_DIM
    if history is not None:
        for past in history:  # [N, 2, 3]: linear and angular velocity, world
            obs[:, dim : dim + HISTORY_DIM] = (past @ to_heading).reshape(n, HISTORY_DIM)
            dim += HISTORY_DIM
    if feet is not None:
        obs[:, dim : dim + FOOT_DIM] = feet
        dim += FOOT_DIM
    for block in (push, next_push):
        if block is not None:
            (fx, fy), seconds = block[0].T, block[1]
            obs[:, dim] = c * fx + s * fy  # in Bob's heading frame, as the velocities are
            obs[:, dim + 1] = c * fy - s * fx
            obs[:, dim + 2] = seconds
            dim += CRITIC_PUSH_DIM
    return obs
