"""The angular momentum a clip's flights ask of a body, against MuJoCo's own and the clips."""

import mujoco
import numpy as np
import pytest

from shared.motion import quat
from shared.motion.clip import load_clip
from shared.motion.flight import flight_momentum, flight_momentum_per_kg, inertia_about_com
from shared.motion.retarget import build_reference
from shared.robot.model import load_model

DT = 1.0 / 60.0

BOX = """
<mujoco><worldbody><body><freejoint/>
  <geom type="box" size="0.1 0.2 0.4" mass="6"/>
</body></worldbody></mujoco>
"""


def _spinning(pose: np.ndarray, omega: float, frames: int) -> np.ndarray:
    """Return ``frames`` rows of ``pose`` with the root turned about world y at ``omega``."""
    rows = np.repeat(pose[None], frames, axis=0)
    angles = omega * DT * np.arange(frames)
    rows[:, 3:7] = quat.mul(quat.from_axis_angle(np.array([0.0, 1.0, 0.0]), angles), pose[3:7])
    return rows


def test_a_rigid_box_turning_through_a_flight_needs_its_inertia_times_its_rate():
    """A 6 kg box of 0.2 x 0.4 x 0.8 m turning about y at 9 rad/s, one and a half turns:
    I_yy = m (x^2 + z^2) / 12 = 0.34 kg m^2, so L = 3.06 N m s."""
    model = mujoco.MjModel.from_xml_string(BOX)
    pose = np.r_[0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0]
    rows = _spinning(pose, 9.0, 64)
    assert flight_momentum(model, rows, DT, 0, 63) == pytest.approx(3.06, rel=1e-6)
    assert flight_momentum_per_kg(model, rows, DT, [(0, 20), (10, 63)]) == pytest.approx(0.51)
    assert flight_momentum_per_kg(model, rows, DT, []) == 0.0
    still = np.repeat(pose[None], 10, axis=0)
    assert flight_momentum(model, still, DT, 0, 9) == 0.0


def test_bobs_inertia_about_his_centre_of_mass_is_mujocos():
    """Bob held in the jump's crouch and turned as one rigid body: I omega equals MuJoCo's own
    angular momentum of the whole tree about its centre of mass (`mj_subtreeVel`)."""
    model = load_model()
    data = mujoco.MjData(model)
    reference = build_reference(load_clip("jump"))
    data.qpos[:] = reference.qpos[40]
    omega = np.array([0.5, -6.0, 1.5])  # world frame
    rotation = quat.to_matrix(data.qpos[3:7])
    data.qvel[:] = 0.0
    data.qvel[3:6] = rotation.T @ omega  # a free joint's angular velocity is in its own frame
    mujoco.mj_forward(model, data)
    com = data.subtree_com[1].copy()
    data.qvel[:3] = np.cross(omega, data.qpos[:3] - com)  # the centre of mass stays put
    mujoco.mj_forward(model, data)
    mujoco.mj_subtreeVel(model, data)
    np.testing.assert_allclose(inertia_about_com(model, data) @ omega, data.subtree_angmom[1])


def test_the_backflip_asks_bob_for_more_turn_per_kilogram_than_the_humanoid_the_jump_does_not():
    """The humanoid tucks through its flip; Bob's hips stop at 1.2 rad, so his flight needs
    over 1.5 times the humanoid's angular momentum per kilogram. The jump barely turns, and
    asks both about the same; the walk never leaves the floor."""

    def asks(motion: str) -> tuple[float, float]:
        stats = build_reference(load_clip(motion)).stats
        return stats["flight_momentum_per_kg"], stats["humanoid_flight_momentum_per_kg"]

    (bob_flip, humanoid_flip), (bob_jump, humanoid_jump) = asks("backflip"), asks("jump")
    assert bob_flip > 1.5 * humanoid_flip
    assert bob_jump == pytest.approx(humanoid_jump, rel=0.25)
    assert bob_jump < 0.2 * bob_flip
    assert asks("walk") == (0.0, 0.0)
