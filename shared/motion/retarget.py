"""Retarget DeepMimic clips onto Bob and precompute reference trajectories at the control rate.

Every DeepMimic spherical rotation is decomposed into the hinge axes of Bob's matching chain, in
chain order (exact for the 3-hinge chains; the 2-hinge ankles keep the first two angles, which
projects the rotation). Revolute knees and elbows map with the sign of their axes' dot product.
Both skeletons' joint frames are aligned with the world at their rest poses, so the local
rotations carry over unchanged once expressed in MuJoCo coordinates.

Leg-length rule: Bob's hips stand higher than the humanoid's, so the clip's root translation
(all three axes) is scaled by the ratio of the two rest hip-to-sole heights; then a height offset
puts Bob's lowest foot point on the humanoid's own lowest foot point, in the median over the frames
where the humanoid's feet touch the ground (within ``CONTACT_HEIGHT``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cache, cached_property
from pathlib import Path

import mujoco
import numpy as np

from shared.motion import quat
from shared.motion.clip import Clip, interpolate
from shared.motion.flight import flight_momentum_per_kg
from shared.motion.humanoid import (
    humanoid_lowest_points,
    humanoid_model,
    humanoid_poses,
    rest_hip_to_sole,
)
from shared.motion.limit_ik import solve_clamped_frames
from shared.motion.seams import mend_seam, seam_figures
from shared.motion.takeoff import flights, takeoff_gaps
from shared.robot.constants import (
    CONTROL_DT,
    DM_REVOLUTE_AXIS_MJ,
    REVOLUTE_JOINTS,
    SPHERICAL_CHAINS,
)
from shared.robot.model import foot_sphere_geoms, joint_table, load_model

CONTACT_HEIGHT = 0.02


@dataclass(frozen=True)
class HingeAngles:
    """Bob's 44 hinge angles for each clip frame, and how exact the mapping was."""

    angles: np.ndarray  # [N, 44] radians, clamped to Bob's limits
    unclamped: np.ndarray  # [N, 44] the same before clamping
    max_rotation_error: float  # 3-hinge chains, before clamping
    ankle_projection_error: float  # largest rotation the 2-hinge ankles cannot follow
    limit_violation_fraction: float  # of mapped values beyond Bob's limits (then clamped)
    clamped: int


def chain_axes(model: mujoco.MjModel, chain: tuple[str, ...]) -> np.ndarray:
    """Return the hinge axes of a chain in MuJoCo coordinates (rest frames are world-aligned)."""
    return np.array([model.joint(name).axis for name in chain])


def hinge_angles(model: mujoco.MjModel, clip: Clip) -> HingeAngles:
    """Map every frame of ``clip`` onto Bob's hinges (unmapped joints at their default)."""
    table = joint_table()
    angles = np.tile(table.default, (clip.frames, 1))
    mapped = np.zeros(len(table.names), dtype=bool)
    rotation_error, projection_error = 0.0, 0.0
    for dm_joint, chain in SPHERICAL_CHAINS.items():
        q = clip.spherical[dm_joint]
        axes = chain_axes(model, chain)
        if len(chain) == 2:  # complete the basis with the missing third axis, then drop it
            full = np.vstack([axes, np.cross(axes[0], axes[1])])
            values = quat.decompose(quat.to_matrix(q), full)[:, :2]
            error = quat.angle(quat.mul(quat.conj(q), quat.compose(axes, values)))
            projection_error = max(projection_error, float(error.max()))
        else:
            values = quat.decompose(quat.to_matrix(q), axes)
            error = quat.angle(quat.mul(quat.conj(q), quat.compose(axes, values)))
            rotation_error = max(rotation_error, float(error.max()))
        columns = [table.names.index(name) for name in chain]
        # Of the angles equal modulo 2 pi, take the one nearest the middle of the joint's range.
        centre = 0.5 * (table.lower[columns] + table.upper[columns])
        angles[:, columns] = centre + (values - centre + np.pi) % (2 * np.pi) - np.pi
        mapped[columns] = True
    for dm_joint, name in REVOLUTE_JOINTS.items():
        column = table.names.index(name)
        sign = float(np.dot(DM_REVOLUTE_AXIS_MJ, model.joint(name).axis))
        angles[:, column] = sign * clip.revolute[dm_joint]
        mapped[column] = True
    outside = (angles < table.lower) | (angles > table.upper)
    clamped = int(outside[:, mapped].sum())
    return HingeAngles(
        angles=np.clip(angles, table.lower, table.upper),
        unclamped=angles,
        max_rotation_error=rotation_error,
        ankle_projection_error=projection_error,
        limit_violation_fraction=clamped / (clip.frames * int(mapped.sum())),
        clamped=clamped,
    )


@dataclass(frozen=True)
class Reference:
    """A clip retargeted onto Bob, sampled every ``dt`` over one cycle (plus one row).

    Rows cover times 0, dt, ..., K dt with K dt >= duration; ``at(t)`` interpolates between rows
    and, for ``wrap`` clips, carries the root on by ``cycle_offset`` every cycle.
    """

    motion: str
    loop: str
    dt: float
    duration: float
    qpos: np.ndarray  # [K+1, nq] MuJoCo order: root position, root quaternion, 44 hinges
    qvel: np.ndarray  # [K+1, nv] consistent with qpos (central differences, mj_differentiatePos)
    body_pos: np.ndarray  # [K+1, nbody-1, 3] world positions of Bob's bodies (no world body)
    cycle_offset: np.ndarray  # [3] root displacement per cycle (zero for `none` clips)
    joint_names: tuple[str, ...]
    stats: dict = field(default_factory=dict)

    def save(self, path: str | Path) -> Path:
        """Write the trajectory as a numpy ``.npz`` (the format of docs/retargeted_clips.md)."""
        model = load_model()
        np.savez(
            path,
            motion=np.array(self.motion),
            loop=np.array(self.loop),
            dt=np.array(self.dt),
            duration=np.array(self.duration),
            qpos=self.qpos,
            qvel=self.qvel,
            body_pos=self.body_pos,
            cycle_offset=self.cycle_offset,
            joint_names=np.array(self.joint_names),
            body_names=np.array([model.body(b).name for b in range(1, model.nbody)]),
        )
        return Path(path)

    def phase_time(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Split times into (completed cycles, time within the cycle); `none` clips clamp."""
        t = np.asarray(t, dtype=float)
        if self.loop == "wrap":
            cycles = np.floor(t / self.duration)
            return cycles, t - cycles * self.duration
        return np.zeros_like(t), np.clip(t, 0.0, self.duration)

    @cached_property
    def _packed(self) -> tuple[np.ndarray, np.ndarray]:
        """Return qpos, qvel and body positions side by side, and each row's step to the next."""
        rows = np.concatenate(
            [self.qpos, self.qvel, self.body_pos.reshape(len(self.qpos), -1)], axis=1
        )
        return rows[:-1], np.diff(rows, axis=0)

    def at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return (qpos, qvel, body_pos) of the reference at times ``t`` [B]."""
        cycles, tau = self.phase_time(t)
        position = tau * (1.0 / self.dt)
        i0 = np.minimum(position.astype(np.intp), len(self.qpos) - 2)  # tau >= 0: astype floors
        rows, steps = self._packed
        packed = rows[i0]
        packed += (position - i0)[:, None] * steps[i0]  # lerp every column at once
        nq, nv = self.qpos.shape[1], self.qvel.shape[1]
        qpos, qvel = packed[:, :nq], packed[:, nq : nq + nv]
        # Rows are 1/60 s apart and sign-continuous (see build_reference), so normalising the
        # lerped quaternion (nlerp) equals slerp to about 1e-6 rad at a fraction of the cost.
        root = qpos[:, 3:7]
        root /= np.sqrt(np.einsum("ij,ij->i", root, root))[:, None]
        body = packed[:, nq + nv :].reshape(len(t), -1, 3)
        if self.loop == "wrap":
            shift = cycles[:, None] * self.cycle_offset
            qpos[:, :3] += shift
            body += shift[:, None, :]
        return qpos, qvel, body


@cache
def leg_scale() -> float:
    """Return the ratio of Bob's rest hip-to-sole height to the DeepMimic humanoid's."""
    model = load_model()
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    bob = data.qpos[2] - lowest_foot_point(model, data)
    return float(bob / rest_hip_to_sole())


def lowest_foot_point(model: mujoco.MjModel, data: mujoco.MjData) -> float:
    """Return the height of the lowest point of Bob's foot and toe spheres."""
    geoms = foot_sphere_geoms(model)
    return float(np.min(data.geom_xpos[geoms, 2] - model.geom_size[geoms, 0]))


def bob_qpos(clip: Clip, angles: np.ndarray, scale: float, height: float) -> np.ndarray:
    """Assemble Bob's qpos rows from the clip root (scaled, lifted) and hinge angles."""
    root = clip.root_pos * scale + np.array([0.0, 0.0, height])
    return np.concatenate([root, clip.root_quat, angles], axis=1)


def close_the_loop(
    model: mujoco.MjModel, clip: Clip, tau: np.ndarray, qpos: np.ndarray, clamp: bool = True
) -> None:
    """Make a `wrap` clip exactly periodic: spread its end-to-start mismatch over the cycle.

    Mocap loops do not end where they start (the walk's root yaw drifts by 7 degrees): the hinge
    angles, root height and root orientation get a correction ramped by tau / duration, so the
    pose at the end of a cycle equals the pose at its start (the root xy is carried by the
    cycle offset instead). ``clamp``: clamp the corrected hinges to Bob's limits.
    """
    ends = interpolate(clip, np.array([0.0, clip.duration]))
    end_angles = hinge_angles(model, ends).angles
    weight = (tau / clip.duration)[:, None]
    qpos[:, 7:] -= weight * (end_angles[1] - end_angles[0])
    qpos[:, 2] -= weight[:, 0] * (ends.root_pos[1, 2] - ends.root_pos[0, 2]) * leg_scale()
    delta = quat.mul(ends.root_quat[0], quat.conj(ends.root_quat[1]))  # end -> start rotation
    identity = np.broadcast_to([1.0, 0.0, 0.0, 0.0], (len(tau), 4))
    qpos[:, 3:7] = quat.mul(
        quat.slerp(identity, np.broadcast_to(delta, (len(tau), 4)), weight[:, 0]), qpos[:, 3:7]
    )
    if clamp:
        table = joint_table()
        qpos[:, 7:] = np.clip(qpos[:, 7:], table.lower, table.upper)


def _cycle_offset(clip: Clip, scale: float) -> np.ndarray:
    """Return the horizontal root displacement of one cycle of a `wrap` clip, scaled."""
    if clip.loop != "wrap":
        return np.zeros(3)
    delta = (clip.root_pos[-1] - clip.root_pos[0]) * scale
    delta[2] = 0.0
    return delta


def _sample_times(clip: Clip, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Return the table's times -dt..(K+1)dt as (cycle index, time within the cycle)."""
    rows = int(np.ceil(clip.duration / dt - 1e-9))
    t = np.arange(-1, rows + 2) * dt
    if clip.loop == "wrap":
        cycles = np.floor(t / clip.duration)
        return cycles, t - cycles * clip.duration
    return np.zeros_like(t), np.clip(t, 0.0, clip.duration)


def build_reference(
    clip: Clip,
    dt: float = CONTROL_DT,
    model: mujoco.MjModel | None = None,
    limit_ik: bool = False,
    mend: bool = False,
) -> Reference:
    """Retarget ``clip`` onto Bob and precompute its reference trajectory every ``dt``.

    ``limit_ik``: solve the frames that hit Bob's joint limits by whole-body IK instead of
    leaving them clamped (`shared.motion.limit_ik`), after the height rule. ``mend``: mend the
    clip's seam first (`shared.motion.seams`); the figures' ``seam`` says what it did.
    """
    seam = None
    if mend:
        mended, frame = mend_seam(clip)
        seam = seam_figures(clip, mended, frame)
        clip = mended
    model = model or load_model()
    data = mujoco.MjData(model)
    scale = leg_scale()
    raw = hinge_angles(model, clip)  # statistics on the clip's own frames

    cycles, tau = _sample_times(clip, dt)
    samples = interpolate(clip, tau)
    angles = hinge_angles(model, samples)
    offset = _cycle_offset(clip, scale)
    qpos = bob_qpos(samples, angles.angles, scale, 0.0)
    unclamped = bob_qpos(samples, angles.unclamped, scale, 0.0)
    if clip.loop == "wrap":
        close_the_loop(model, clip, tau, qpos)
        close_the_loop(model, clip, tau, unclamped, clamp=False)
    qpos[:, :3] += cycles[:, None] * offset

    # Height rule: Bob's lowest foot point meets the humanoid's where the humanoid stands.
    dm_poses = humanoid_poses(samples)
    dm_low = humanoid_lowest_points(dm_poses)
    bob_low = _lowest_points(model, data, qpos)
    contact = dm_low < CONTACT_HEIGHT
    height = float(np.median((dm_low - bob_low)[contact])) if contact.any() else 0.0
    qpos[:, 2] += height
    bob_low += height
    unclamped[:, :3] = qpos[:, :3]  # the same root: the loop's correction, cycles, height
    if limit_ik:
        qpos = solve_clamped_frames(model, qpos, unclamped)
        bob_low = _lowest_points(model, data, qpos)

    qpos[:, 3:7] = _sign_continuous(qpos[:, 3:7])
    qvel = _velocities(model, qpos, dt, clip.loop)
    from shared.motion.fk import BobFK  # here: pytorch-kinematics (and pyplot) cost every
    # process that imports the environment 0.7 s of CPU, and only building a reference needs it

    fk = BobFK(model)
    body_pos = fk.body_positions(qpos)
    table = slice(1, len(qpos) - 1)  # drop the padding rows used for central differences
    airborne = flights(dm_low, dt)
    stats = {
        "motion": clip.name,
        "frames": clip.frames,
        "duration_s": clip.duration,
        "loop": clip.loop,
        "max_rotation_error_rad": raw.max_rotation_error,
        "ankle_projection_error_rad": raw.ankle_projection_error,
        "limit_violation_fraction": raw.limit_violation_fraction,
        "clamped_values": raw.clamped,
        "largest_clamp_rad": _largest_clamps(raw),
        "root_scale": scale,
        "height_offset_m": height,
        "limit_ik": limit_ik,
        "seam": seam,
        "foot_penetration_m": float(max(0.0, -bob_low.min())),
        "foot_float_m": float(np.mean(np.maximum(bob_low[contact], 0.0))) if contact.any() else 0.0,
        "feet_off_clip_m": _feet_off(model, data, qpos, unclamped),
        "feet_up_at_takeoff_m": max(takeoff_gaps(bob_low, airborne), default=0.0),
        "flight_momentum_per_kg": flight_momentum_per_kg(model, qpos, dt, airborne),
        "humanoid_flight_momentum_per_kg": flight_momentum_per_kg(
            humanoid_model(), dm_poses, dt, airborne
        ),
        "fk_agreement_m": fk.agreement(qpos[table], body_pos[table], data),
        **_fastest_spin(qvel[table], dt, clip.duration),
    }
    return Reference(
        motion=clip.name,
        loop=clip.loop,
        dt=dt,
        duration=clip.duration,
        qpos=qpos[table],
        qvel=qvel[table],
        body_pos=body_pos[table],
        cycle_offset=offset,
        joint_names=joint_table().names,
        stats=stats,
    )


def _fastest_spin(qvel: np.ndarray, dt: float, duration: float) -> dict[str, float]:
    """Return the pelvis' largest angular speed over the table (rad/s) and the clip phase it
    comes at: what a start there hands Bob (a stitched clip's seam spins it; `mend_seam`)."""
    speed = np.linalg.norm(qvel[:, 3:6], axis=1)
    row = int(np.argmax(speed))
    return {"root_spin_max_rad_s": float(speed[row]), "root_spin_max_phase": row * dt / duration}


def _sign_continuous(q: np.ndarray) -> np.ndarray:
    """Flip quaternion rows (q and -q are one rotation) so that neighbours are never opposed."""
    flips = np.sum(q[1:] * q[:-1], axis=1) < 0.0
    signs = np.concatenate([[1.0], np.where(np.cumsum(flips) % 2 == 1, -1.0, 1.0)])
    return q * signs[:, None]


def _lowest_points(model: mujoco.MjModel, data: mujoco.MjData, qpos: np.ndarray) -> np.ndarray:
    """Return Bob's lowest foot point for every qpos row."""
    lows = np.empty(len(qpos))
    for row, q in enumerate(qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        lows[row] = lowest_foot_point(model, data)
    return lows


def _largest_clamps(angles: HingeAngles) -> dict[str, float]:
    """Return, per hinge that clamping moved by more than 0.01 rad on some frame, the most it
    moved it (rad), largest first."""
    moved = np.abs(angles.unclamped - angles.angles).max(axis=0)
    names = joint_table().names
    order = np.argsort(-moved)
    return {names[i]: round(float(moved[i]), 3) for i in order if moved[i] > 0.01}


def _feet_off(model: mujoco.MjModel, data: mujoco.MjData, qpos: np.ndarray, unclamped) -> float:
    """Return the largest over frames of the mean distance of Bob's foot spheres from where the
    unclamped angles put them (what clamping, or the IK after it, leaves of the clip's feet)."""
    spheres = foot_sphere_geoms(model)
    worst = 0.0
    for q, target in zip(qpos, unclamped, strict=True):
        data.qpos[:] = target
        mujoco.mj_kinematics(model, data)
        wanted = data.geom_xpos[spheres].copy()
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        worst = max(worst, float(np.linalg.norm(data.geom_xpos[spheres] - wanted, axis=1).mean()))
    return worst


def _velocities(model: mujoco.MjModel, qpos: np.ndarray, dt: float, loop: str) -> np.ndarray:
    """Differentiate qpos rows (padded by one row each side) into qvel by central differences."""
    forward = np.empty((len(qpos) - 1, model.nv))
    for row in range(len(qpos) - 1):
        mujoco.mj_differentiatePos(model, forward[row], dt, qpos[row], qpos[row + 1])
    qvel = np.empty((len(qpos), model.nv))
    qvel[1:-1] = 0.5 * (forward[:-1] + forward[1:])
    qvel[0], qvel[-1] = forward[0], forward[-1]
    if loop == "none":  # clamped ends: the padding rows repeat, so use one-sided differences
        qvel[1], qvel[-2] = forward[1], forward[-3]
    return qvel
