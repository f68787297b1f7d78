"""What a clip's flights ask of a body: the angular momentum that turns it as the clip turns.

In the air nothing but gravity acts on a body, and gravity has no moment about the centre of
mass, so the angular momentum L about it is fixed from the take-off on. How far the body turns
with that L depends on how compact it is: at every moment it turns at about L / I, I its
inertia about the turning axis in the pose it holds. A clip's flight turns its root by an angle
theta through poses whose inertias it gives, so it needs

    L = theta / integral(dt / I)

at the take-off. The humanoid's backflip tucks its knees to its chest; Bob's hips stop at
1.2 rad, so the same flight on his poses needs more L per kilogram than the humanoid's own clip
(`flight_momentum_per_kg` in each reference's figures; docs/results/backflip.md): pushed off
the floor with strength that scales with his mass, he turns too slowly.
"""

from __future__ import annotations

import mujoco
import numpy as np

from shared.motion import quat


def inertia_about_com(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    """Return the whole body's 3 x 3 inertia about its centre of mass, world frame, from the
    body frames of the last ``mj_kinematics``."""
    mass = model.body_mass[1:]
    centres = data.xipos[1:]  # [B, 3] each body's centre of mass
    com = mass @ centres / mass.sum()
    frames = data.ximat[1:].reshape(-1, 3, 3)  # each body's principal axes
    own = np.einsum("bij,bj,bkj->ik", frames, model.body_inertia[1:], frames)
    r = centres - com
    shifted = np.einsum("b,bi,bj->ij", mass, r, r)  # parallel axes: sum m (|r|^2 E - r r^T)
    return own + np.trace(shifted) * np.eye(3) - shifted


def flight_momentum(
    model: mujoco.MjModel, qpos: np.ndarray, dt: float, takeoff: int, landing: int
) -> float:
    """Return the angular momentum (N m s) that carries the body of ``model`` through frames
    ``takeoff`` to ``landing`` of ``qpos`` (rows ``dt`` apart, the root a free joint): the
    root's rotation over the flight about its axis, over the integral of dt / I there."""
    frames = qpos[takeoff : landing + 1]
    steps = quat.mul(frames[1:, 3:7], quat.conj(frames[:-1, 3:7]))  # world frame, frame to frame
    rotation = quat.to_rotvec(steps).sum(axis=0)
    angle = float(np.linalg.norm(rotation))
    if angle == 0.0:
        return 0.0
    axis = rotation / angle
    data = mujoco.MjData(model)
    about_axis = []
    for mid in 0.5 * (frames[1:] + frames[:-1]):  # the pose halfway from a frame to the next
        data.qpos[:] = mid
        data.qpos[3:7] = quat.normalize(mid[3:7])
        mujoco.mj_kinematics(model, data)
        about_axis.append(axis @ inertia_about_com(model, data) @ axis)
    return angle / float(np.sum(dt / np.array(about_axis)))


def flight_momentum_per_kg(
    model: mujoco.MjModel, qpos: np.ndarray, dt: float, flights: list[tuple[int, int]]
) -> float:
    """Return the most that any of ``flights`` (take-off and landing frames of ``qpos``) asks,
    in N m s per kilogram of the body (0 without flights)."""
    mass = float(model.body_mass.sum())
    return max((flight_momentum(model, qpos, dt, *f) / mass for f in flights), default=0.0)
