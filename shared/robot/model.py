"""Load Bob's committed MJCF model and answer questions about its joints and masses."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import mujoco
import numpy as np

from shared.robot.constants import FOOT_BODIES, MAPPED_JOINTS
from shared.robot.mjcf import MODEL_PATH

ROOT_QPOS = 7  # free joint: position (3) and quaternion (4)
ROOT_QVEL = 6  # free joint: linear (3, world frame) and angular (3, body frame) velocity


def load_model() -> mujoco.MjModel:
    """Load a fresh copy of Bob's model (each environment owns its own)."""
    return mujoco.MjModel.from_xml_path(str(MODEL_PATH))


@cache
def _nominal() -> tuple[np.ndarray, np.ndarray]:
    """Return the real body masses and inertias, as the `.rbs` gives them."""
    model = load_model()
    return model.body_mass.copy(), model.body_inertia.copy()


def set_mass_scale(model: mujoco.MjModel, scale: float) -> None:
    """Scale every body's mass and inertia to ``scale`` times the real value, scale in (0, 1]."""
    if not 0.0 < scale <= 1.0 or not np.isfinite(scale):
        raise ValueError(f"mass scale must be in (0, 1], got {scale}")
    mass, inertia = _nominal()
    model.body_mass[:] = mass * scale  # always from the nominal values: exactly reversible
    model.body_inertia[:] = inertia * scale


def spread_masses(model: mujoco.MjModel, scaled: mujoco.MjModel, factors: np.ndarray) -> None:
    """Set ``model``'s body masses and inertias to ``scaled``'s times one factor per body
    (mass randomisation on top of the curriculum's scale)."""
    model.body_mass[:] = scaled.body_mass * factors
    model.body_inertia[:] = scaled.body_inertia * factors[:, None]


@dataclass(frozen=True)
class JointTable:
    """Bob's 44 hinges in MJCF order, with limits, defaults and which of them the policy drives."""

    names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    default: np.ndarray
    driven: np.ndarray  # indices (into the 44) of the 26 joints in the action, actuator order
    held: np.ndarray  # indices of the 18 joints held at their default angle

    @property
    def driven_names(self) -> tuple[str, ...]:
        """Return the names of the driven joints, in action order."""
        return tuple(self.names[i] for i in self.driven)


@cache
def joint_table() -> JointTable:
    """Read Bob's joint table from the model."""
    model = load_model()
    hinges = range(1, model.njnt)  # joint 0 is the free root
    names = tuple(model.joint(j).name for j in hinges)
    actuated = [names.index(model.actuator(a).name) for a in range(model.nu)]
    return JointTable(
        names=names,
        lower=model.jnt_range[1:, 0].copy(),
        upper=model.jnt_range[1:, 1].copy(),
        default=model.qpos_spring[ROOT_QPOS:].copy(),
        driven=np.array(actuated),
        held=np.array([i for i, n in enumerate(names) if n not in MAPPED_JOINTS]),
    )


def foot_body_ids(model: mujoco.MjModel) -> np.ndarray:
    """Return the ids of the bodies allowed to touch the ground (feet and toes)."""
    return np.array([model.body(name).id for name in FOOT_BODIES])


def foot_sphere_geoms(model: mujoco.MjModel) -> np.ndarray:
    """Return the ids of the collision spheres on the feet and toes."""
    feet = set(foot_body_ids(model).tolist())
    return np.array(
        [g for g in range(model.ngeom) if model.geom_bodyid[g] in feet and model.geom_group[g] == 3]
    )


def ankle_sphere_geoms(model: mujoco.MjModel) -> np.ndarray:
    """Return the collision spheres centred on an ankle: on a foot's parent, at the foot's joint.

    The `.rbs` gives each lower leg one sphere, centred where the foot hangs; it touches the
    ground when the foot rolls onto its heel or toes, which is stepping, not falling.
    """
    feet = foot_body_ids(model)
    found = []
    for foot in feet:
        parent = model.body_parentid[foot]
        if parent in feet:
            continue
        for g in range(model.ngeom):
            at_ankle = np.allclose(model.geom_pos[g], model.body_pos[foot], atol=1e-9)
            if model.geom_bodyid[g] == parent and model.geom_group[g] == 3 and at_ankle:
                found.append(g)
    return np.array(sorted(set(found)), dtype=int)
