"""The generated MJCF against the `.rbs` it came from: every body, joint, sphere and mass."""

import xml.etree.ElementTree as ET

import mujoco
import numpy as np
import pytest

from shared.assets import asset_path
from shared.env.config import EnvConfig
from shared.env.vec_env import BobVecEnv
from shared.robot import constants as C
from shared.robot.actuation import torque_limits
from shared.robot.mjcf import RBS_ASSET, build_mjcf, mj, mj_inertia, rest_layout
from shared.robot.model import joint_table, load_model, set_mass_scale
from shared.robot.rbs import RbsError, parse_rbs


@pytest.fixture(scope="module")
def rbs():
    return parse_rbs(asset_path(RBS_ASSET))


def test_frame_rotation_is_proper_and_maps_rbs_axes():
    assert np.isclose(np.linalg.det(C.RBS_TO_MJ), 1.0)
    assert np.isclose(np.linalg.det(C.DM_TO_MJ), 1.0)
    up, forward, left = np.eye(3)[1], np.eye(3)[2], np.eye(3)[0]  # .rbs: y up, z forward, x left
    assert np.allclose(C.RBS_TO_MJ @ up, [0, 0, 1])
    assert np.allclose(C.RBS_TO_MJ @ forward, [1, 0, 0])
    assert np.allclose(C.RBS_TO_MJ @ left, [0, 1, 0])


def test_counts(rbs, bob_model):
    assert len(rbs.joints) == C.NUM_JOINTS == bob_model.njnt - 1
    assert bob_model.nbody - 1 == len(rbs.bodies)
    assert bob_model.nu == C.NUM_DRIVEN
    assert bob_model.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE


def test_masses_and_inertias(rbs, bob_model):
    for body in rbs.bodies:
        b = bob_model.body(body.name)
        assert b.mass[0] == pytest.approx(body.mass, rel=1e-12), body.name
        # MuJoCo stores principal inertia; our bodies are diagonal in the .rbs frame.
        expected = np.sort(np.diag(mj_inertia(body.moi)))
        assert np.allclose(np.sort(b.inertia), expected, rtol=1e-9), body.name
    total = sum(b.mass for b in rbs.bodies)
    assert bob_model.body_mass.sum() == pytest.approx(total, rel=1e-12)
    # The pelvis block gives mass twice; the loader keeps the last value.
    assert rbs.body("pelvis").mass == pytest.approx(6.4072265625)


def test_joints_axes_limits_and_attach_points(rbs, bob_model):
    data = mujoco.MjData(bob_model)
    mujoco.mj_kinematics(bob_model, data)
    com, origin = rest_layout(rbs)
    for joint in rbs.joints:
        j = bob_model.joint(joint.name)
        assert np.allclose(j.axis, mj(joint.axis)), joint.name
        assert np.allclose(j.range, joint.limits), joint.name
        anchor = data.xanchor[j.id]
        # The joint sits at parent COM + jointPPos and at child COM + jointCPos (rest pose).
        assert np.allclose(anchor, mj(com[joint.parent] + joint.parent_pos)), joint.name
        child_com = data.xipos[bob_model.body(joint.child).id]
        assert np.allclose(anchor, child_com + mj(joint.child_pos)), joint.name


def test_collision_spheres(rbs, bob_model):
    data = mujoco.MjData(bob_model)
    mujoco.mj_kinematics(bob_model, data)
    com, _ = rest_layout(rbs)
    for body in rbs.bodies:
        for index, (centre, radius) in enumerate(body.spheres):
            g = bob_model.geom(f"{body.name}_sphere{index}")
            assert g.size[0] == pytest.approx(radius)
            assert np.allclose(data.geom_xpos[g.id], mj(com[body.name] + centre))


def test_actuators_and_held_joints(bob_model):
    table = joint_table()
    assert len(table.driven) == 26 and len(table.held) == 18
    assert set(table.driven_names) == C.MAPPED_JOINTS
    for a in range(bob_model.nu):
        assert bob_model.actuator_gainprm[a, 0] == C.KP
        assert np.allclose(bob_model.actuator_forcerange[a], [-C.TORQUE_LIMIT, C.TORQUE_LIMIT])
    for i in table.held:
        jid = i + 1
        assert bob_model.jnt_stiffness[jid] == C.HOLD_STIFFNESS
        assert bob_model.dof_damping[bob_model.jnt_dofadr[jid]] == C.HOLD_DAMPING


def test_held_joints_stay_near_default_under_gravity(bob_model):
    data = mujoco.MjData(bob_model)
    table = joint_table()
    data.qpos[7:] = table.default
    data.ctrl[:] = table.default[table.driven]
    for _ in range(120):
        mujoco.mj_step(bob_model, data)
    drift = np.abs(data.qpos[7:][table.held] - table.default[table.held])
    assert np.all(np.isfinite(data.qpos))
    assert drift.max() < 0.2


def test_mass_scale_is_exactly_reversible():
    model = load_model()
    mass, inertia = model.body_mass.copy(), model.body_inertia.copy()
    set_mass_scale(model, 0.01)
    assert np.allclose(model.body_mass, 0.01 * mass)
    set_mass_scale(model, 0.37)
    set_mass_scale(model, 1.0)
    assert np.array_equal(model.body_mass, mass)
    assert np.array_equal(model.body_inertia, inertia)
    for bad in (0.0, 1.5, float("nan")):
        with pytest.raises(ValueError):
            set_mass_scale(model, bad)


def test_committed_model_matches_converter(rbs, bob_model):
    regenerated = mujoco.MjModel.from_xml_string(ET.tostring(build_mjcf(rbs), "unicode"))
    assert np.array_equal(regenerated.body_mass, bob_model.body_mass)
    assert np.array_equal(regenerated.body_pos, bob_model.body_pos)
    assert np.array_equal(regenerated.jnt_axis, bob_model.jnt_axis)


def test_malformed_rbs_names_the_line(tmp_path):
    bad = tmp_path / "bad.rbs"
    bad.write_text("RB\n name a\n mass heavy\n/End_RB\n")
    with pytest.raises(RbsError, match="bad.rbs:3"):
        parse_rbs(bad)


def test_torque_limits_paper_and_deepmimic():
    model = load_model()
    assert np.array_equal(torque_limits(model, "paper"), np.full(26, 50.0))
    names = [model.actuator(i).name for i in range(model.nu)]
    limits = dict(zip(names, torque_limits(model, "deepmimic"), strict=True))
    ratio = model.body_mass[1:].sum() / 45.0  # DeepMimic's humanoid weighs 45 kg
    assert limits["lHip_1"] == pytest.approx(200 * ratio) and limits[
        "rHip_torsion"
    ] == pytest.approx(200 * ratio)
    assert limits["rKnee"] == pytest.approx(150 * ratio) and limits["lAnkle_2"] == pytest.approx(
        90 * ratio
    )
    assert limits["rElbow_flexion_extension"] == pytest.approx(60 * ratio)
    assert limits["lowerneck_y"] == pytest.approx(50 * ratio)
    with pytest.raises(ValueError, match="torque_limits"):
        torque_limits(model, "gorilla")


def test_environment_applies_its_torque_limits():
    env = BobVecEnv(EnvConfig(torque_limits="deepmimic"), 1)
    assert np.allclose(env.model.actuator_forcerange[:, 1], torque_limits(env.model, "deepmimic"))
    assert np.allclose(BobVecEnv(EnvConfig(), 1).model.actuator_forcerange[:, 1], 50.0)
