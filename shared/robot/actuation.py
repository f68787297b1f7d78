"""Servo torque limits (the paper's 50 N m, or DeepMimic's per joint scaled to Bob's mass), the
held joints' springs and a factor on the servos' gains.

The paper gives every servo 50 N m. DeepMimic's humanoid (45 kg) gives its hips 200 N m, knees
150, ankles 90, chest 200, neck 50, shoulders 100 and elbows 60 (`characters/humanoid3d.txt`,
read from the assets). Bob weighs 72.3 kg, so 50 N m is a quarter of the humanoid's hip torque
for 1.6 times the mass: under the paper's limits Bob's ankles and hips cannot produce the
torques of a human gait (peak ankle push-off about 1.5 N m/kg). ``deepmimic`` gives each of
Bob's servos the limit of the DeepMimic joint it reproduces (Table 1), times the mass ratio.
"""

from __future__ import annotations

import mujoco
import numpy as np

from shared.robot.constants import (
    DM_JOINT_OF,
    HOLD_DAMPING,
    HOLD_STIFFNESS,
    MAPPED_JOINTS,
    TORQUE_LIMIT,
)

MODES = ("paper", "deepmimic")


def torque_limits(model: mujoco.MjModel, mode: str, assets: str | None = None) -> np.ndarray:
    """Return each actuator's torque limit (N m) under ``mode``."""
    if mode == "paper":
        return np.full(model.nu, TORQUE_LIMIT)
    if mode != "deepmimic":
        raise ValueError(f"torque_limits must be one of {MODES}, got {mode!r}")
    from shared.motion.humanoid import load_character  # the assets' DeepMimic character

    character = load_character(assets)
    dm_limits = {j["Name"]: j.get("TorqueLim") or 0.0 for j in character["Skeleton"]["Joints"]}
    dm_mass = sum(body["Mass"] for body in character["BodyDefs"])
    bob_mass = float(model.body_mass[1:].sum())
    limits = np.empty(model.nu)
    for i in range(model.nu):
        joint = model.joint(model.actuator_trnid[i, 0]).name
        limits[i] = dm_limits[DM_JOINT_OF[joint]] * bob_mass / dm_mass
    return limits


def set_torque_limits(model: mujoco.MjModel, limits: np.ndarray) -> None:
    """Clamp every actuator's force to +-limits."""
    model.actuator_forcerange[:, 0] = -limits
    model.actuator_forcerange[:, 1] = limits


def set_held_stiffness(model: mujoco.MjModel, stiffness: float) -> None:
    """Give the springs that hold the unmapped hinges at their default angles this stiffness
    (N m/rad), and damping in the MJCF's proportion (HOLD_DAMPING / HOLD_STIFFNESS)."""
    if not stiffness > 0:
        raise ValueError(f"held_stiffness must be positive, got {stiffness}")
    for j in range(1, model.njnt):
        if model.joint(j).name not in MAPPED_JOINTS:
            model.jnt_stiffness[j] = stiffness
            model.dof_damping[model.jnt_dofadr[j]] = stiffness * (HOLD_DAMPING / HOLD_STIFFNESS)


def scale_servo_gains(model: mujoco.MjModel, scale: float) -> None:
    """Multiply every servo's kp and kd by ``scale`` (their ratio, and so the velocity
    feed-forward's kd / kp, unchanged); the torque limits stay as they are."""
    model.actuator_gainprm[:, 0] *= scale  # kp on the target
    model.actuator_biasprm[:, 1:3] *= scale  # -kp q and -kd qdot
