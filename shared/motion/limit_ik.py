"""Whole-body IK for the frames where copying the clip's angles ran past Bob's joint limits.

Copying angles and clamping them changes the pose where a limit is hit and nowhere else: in the
jump's crouch the clip's ankles bend up to 0.58 rad past Bob's 0.5 rad stop and its hips 0.24
rad past 1.2, so the clamped shins stand straighter than the clip's, the toes sink into the
floor (52 mm) and the body above the knees keeps the clip's lean over feet that are no longer
where the clip has them. Here each such frame is solved again: the root, the legs and the
chest, within their limits, are moved to bring every body, and the feet above all, as near as
they can to where the unclamped angles put them, with no foot sphere below the floor. Frames that
clamp none of those hinges come out unchanged, but for the share of a neighbour's correction that
the smoothing gives them.

Damped least squares on MuJoCo's body Jacobians, from the clamped pose, with a hinge that sits on
a limit taken out of any step that would push it past (an active set), and a weak pull back
toward the clamped pose so that what the solve does not need stays as the clip has it.
"""

from __future__ import annotations

import mujoco
import numpy as np

from shared.robot.model import ROOT_QPOS, ROOT_QVEL, foot_sphere_geoms, joint_table

FOOT_WEIGHT = 5.0
"""Weight of each foot and toe sphere's position error against one body's."""
FLOOR_WEIGHT = 20.0
"""Weight of a foot sphere's depth below the floor against one body's position error."""
DAMPING = 1e-3
"""Levenberg damping of each step (m^2)."""
PRIOR_WEIGHT = 0.05
"""Metres of body error that one radian away from the clamped pose costs (root turn, hinges)."""
ROOT_TURN_WEIGHT = 2.0
"""The same for the pelvis' roll and yaw, which no clamped hinge calls for."""
SOLVED = ("Hip", "Knee", "Ankle", "upperback")
"""The hinges the solve may move (by name): the legs and the chest; the arms keep their angles."""


def solve_clamped_frames(
    model: mujoco.MjModel,
    qpos: np.ndarray,
    unclamped: np.ndarray,
    iterations: int = 40,
) -> np.ndarray:
    """Return ``qpos`` [T, nq] with every frame whose hinges differ from ``unclamped`` (the same
    frames before clamping) solved for the unclamped body positions within Bob's limits."""
    table = joint_table()
    lower, upper = table.lower, table.upper
    solved = np.array([i for i in table.driven if any(p in table.names[i] for p in SOLVED)])
    dofs = np.concatenate([np.arange(ROOT_QVEL), ROOT_QVEL + solved])
    prior = np.full(len(dofs), PRIOR_WEIGHT)
    prior[:3] = 0.0  # the root's position is free
    prior[3:6] = (ROOT_TURN_WEIGHT, PRIOR_WEIGHT, ROOT_TURN_WEIGHT)  # pelvis frame: x, y, z
    spheres = foot_sphere_geoms(model)
    radii = model.geom_size[spheres, 0]
    bodies = np.arange(1, model.nbody)
    data = mujoco.MjData(model)
    jac = np.zeros((3, model.nv))
    out = qpos.copy()
    # Only the solved hinges' clamping is undone in the targets: the arms cannot move here, and
    # a clamped shoulder must not send the legs after the hand it moved.
    targets_qpos = qpos.copy()
    targets_qpos[:, ROOT_QPOS + solved] = unclamped[:, ROOT_QPOS + solved]
    clamped = np.abs(targets_qpos - qpos).max(axis=1) > 1e-9
    for row in np.flatnonzero(clamped):
        data.qpos[:] = targets_qpos[row]
        mujoco.mj_kinematics(model, data)
        targets = data.xpos[bodies].copy()
        foot_targets = data.geom_xpos[spheres].copy()
        q = qpos[row].copy()
        start = q.copy()
        for _ in range(iterations):
            data.qpos[:] = q
            mujoco.mj_kinematics(model, data)
            mujoco.mj_comPos(model, data)
            residuals, jacobians = [], []
            for k, body in enumerate(bodies):
                mujoco.mj_jacBody(model, data, jac, None, body)
                residuals.append(targets[k] - data.xpos[body])
                jacobians.append(jac[:, dofs])
            for k, g in enumerate(spheres):
                mujoco.mj_jacGeom(model, data, jac, None, g)
                residuals.append(FOOT_WEIGHT * (foot_targets[k] - data.geom_xpos[g]))
                jacobians.append(FOOT_WEIGHT * jac[:, dofs])
            depth = radii - data.geom_xpos[spheres, 2]  # > 0: below the floor
            for g, d in zip(spheres[depth > 0], depth[depth > 0], strict=True):
                mujoco.mj_jacGeom(model, data, jac, None, g)
                residuals.append(np.array([FLOOR_WEIGHT * d]))
                jacobians.append(FLOOR_WEIGHT * jac[2:3, dofs])
            away = np.zeros(model.nv)  # from the clamped pose, in velocity coordinates
            mujoco.mj_differentiatePos(model, away, 1.0, start, q)
            residuals.append(-prior * away[dofs])
            jacobians.append(np.diag(prior))
            velocity = np.zeros(model.nv)
            J, r = np.concatenate(jacobians), np.concatenate(residuals)
            velocity[dofs] = _step(J, r, q[ROOT_QPOS:][solved], lower[solved], upper[solved])
            mujoco.mj_integratePos(model, q, velocity, 1.0)
            q[ROOT_QPOS:] = np.clip(q[ROOT_QPOS:], lower, upper)
        out[row] = q
    return _smoothed(model, qpos, out, table)


SMOOTHING = np.array([1.0, 4.0, 6.0, 4.0, 1.0]) / 16.0
"""Binomial kernel over neighbouring frames for the solve's corrections: frames solved one by one
can settle on slightly different compromises, and the reference's velocities differentiate them."""


def _smoothed(model: mujoco.MjModel, qpos: np.ndarray, solved: np.ndarray, table) -> np.ndarray:
    """Return ``solved`` with its corrections to ``qpos`` smoothed over neighbouring frames
    (the first and last frames repeated beyond the ends), hinges clamped to their limits."""
    corrections = np.zeros((len(qpos), model.nv))
    for row in range(len(qpos)):
        mujoco.mj_differentiatePos(model, corrections[row], 1.0, qpos[row], solved[row])
    half = len(SMOOTHING) // 2
    padded = np.concatenate(
        [corrections[:1].repeat(half, 0), corrections, corrections[-1:].repeat(half, 0)]
    )
    smooth = sum(w * padded[k : k + len(qpos)] for k, w in enumerate(SMOOTHING))
    out = qpos.copy()
    for row in range(len(qpos)):
        mujoco.mj_integratePos(model, out[row], smooth[row], 1.0)
    out[:, ROOT_QPOS:] = np.clip(out[:, ROOT_QPOS:], table.lower, table.upper)
    return out


def _step(
    J: np.ndarray, r: np.ndarray, hinge: np.ndarray, lower: np.ndarray, upper: np.ndarray
) -> np.ndarray:
    """Return the damped least-squares step over the root and driven hinges, with every hinge
    that sits on a limit and would be pushed past it taken out of the step (an active set):
    clamping such a hinge after the step would undo the part of the step it carried."""
    at_lower = hinge <= lower + 1e-9
    at_upper = hinge >= upper - 1e-9
    free = np.ones(J.shape[1], dtype=bool)
    for _ in range(J.shape[1]):
        step = np.zeros(J.shape[1])
        A = J[:, free]
        step[free] = np.linalg.solve(A.T @ A + DAMPING * np.eye(int(free.sum())), A.T @ r)
        pushed = np.zeros_like(free)
        hinge_step = step[ROOT_QVEL:]
        pushed[ROOT_QVEL:] = (at_lower & (hinge_step < 0)) | (at_upper & (hinge_step > 0))
        if not pushed.any():
            return step
        free &= ~pushed
    return step
