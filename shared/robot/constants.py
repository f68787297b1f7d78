"""Bob's constants in one place: frames, the joint mapping of the paper's Table 1, actuation.

Frames (DESIGN section 3): the MuJoCo world is Z up with Bob facing +X and his left at +Y.
Bob's `.rbs` is Y up, facing +Z, left at +X; DeepMimic is Y up, facing +X, right at +Z.
"""

from __future__ import annotations

import numpy as np

# Rotation taking `.rbs` coordinates (x left, y up, z forward) to MuJoCo (x forward, y left, z up).
RBS_TO_MJ = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
# Rotation taking DeepMimic coordinates (x forward, y up, z right) to MuJoCo.
DM_TO_MJ = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])

# DeepMimic spherical joints -> Bob's hinge chain that reproduces them, in chain order (Table 1).
# The ankles have two hinges: the decomposition projects the rotation onto them.
SPHERICAL_CHAINS: dict[str, tuple[str, ...]] = {
    "chest": ("upperback_x", "upperback_y", "upperback_z"),
    "neck": ("lowerneck_x", "lowerneck_y", "lowerneck_z"),
    "right_hip": ("rHip_1", "rHip_2", "rHip_torsion"),
    "right_ankle": ("rAnkle_1", "rAnkle_2"),
    "right_shoulder": ("rShoulder_1", "rShoulder_2", "rShoulder_torsion"),
    "left_hip": ("lHip_1", "lHip_2", "lHip_torsion"),
    "left_ankle": ("lAnkle_1", "lAnkle_2"),
    "left_shoulder": ("lShoulder_1", "lShoulder_2", "lShoulder_torsion"),
}
# DeepMimic revolute joints (about their local z axis) -> Bob's hinge.
REVOLUTE_JOINTS: dict[str, str] = {
    "right_knee": "rKnee",
    "right_elbow": "rElbow_flexion_extension",
    "left_knee": "lKnee",
    "left_elbow": "lElbow_flexion_extension",
}
# DeepMimic revolute axis (local z) expressed in MuJoCo coordinates.
DM_REVOLUTE_AXIS_MJ = DM_TO_MJ @ np.array([0.0, 0.0, 1.0])

DM_JOINT_OF: dict[str, str] = {
    hinge: joint for joint, chain in SPHERICAL_CHAINS.items() for hinge in chain
} | {hinge: joint for joint, hinge in REVOLUTE_JOINTS.items()}
"""The DeepMimic joint each mapped hinge of Bob's reproduces (Table 1)."""

MAPPED_JOINTS: frozenset[str] = frozenset(
    [j for chain in SPHERICAL_CHAINS.values() for j in chain] + list(REVOLUTE_JOINTS.values())
)
NUM_JOINTS = 44
NUM_DRIVEN = 26

# Foot and toe bodies: ground contact by any other body is a fall.
FOOT_BODIES: tuple[str, ...] = ("lFoot", "lToes", "rFoot", "rToes", "lFoot_tmp", "rFoot_tmp")

# Actuation, the paper's configuration: PD position servos on the 26 driven joints.
KP = 300.0
KD = 50.0
TORQUE_LIMIT = 50.0
# Joints held at their default angle: stiff springs with damping, not in the action.
HOLD_STIFFNESS = 300.0
HOLD_DAMPING = 30.0
# Rotor inertia on every hinge: keeps the stiff servos stable at a 120 Hz step, and at 1 % mass.
ARMATURE = 0.02
SIM_DT = 1.0 / 120.0
CONTROL_DT = 1.0 / 60.0
