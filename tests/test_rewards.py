"""Each reward term on its own: 1 at the reference, falling monotonically away from it."""

import mujoco
import numpy as np
import pytest

from shared.env import rewards as R
from shared.motion import quat
from shared.robot.model import joint_table, load_model

SCALES = np.linspace(0.0, 1.0, 6)


@pytest.fixture(scope="module")
def groups():
    return R.joint_groups(load_model())


def strictly_falling(values):
    return values[0] == pytest.approx(1.0, abs=1e-6) and np.all(np.diff(values) < 0)


def test_pose_reward(groups):
    rng = np.random.default_rng(0)
    table = joint_table()
    ref = rng.uniform(table.lower, table.upper, (1, 44)) * 0.5
    root = np.array([[1.0, 0.0, 0.0, 0.0]])
    direction = rng.normal(size=(1, 44))
    values = []
    for s in SCALES:
        errors = R.joint_rotation_errors(groups, ref + s * direction, ref, root, root)
        values.append(R.pose_reward(errors, 2.0)[0])
    assert strictly_falling(values)


def test_pose_reward_counts_the_root_rotation(groups):
    hinges = np.zeros((1, 44))
    tilted = np.array([[np.cos(0.2), np.sin(0.2), 0.0, 0.0]])
    upright = np.array([[1.0, 0.0, 0.0, 0.0]])
    errors = R.joint_rotation_errors(groups, hinges, hinges, tilted, upright)
    assert errors.max() == pytest.approx(0.4)
    assert R.joint_rotation_errors(groups, hinges, hinges, tilted, upright, False).max() == 0


def test_chain_rotations_from_mujoco_bodies_equal_the_composed_hinges(groups):
    model = load_model()
    data = mujoco.MjData(model)
    table = joint_table()
    rng = np.random.default_rng(5)
    for _ in range(5):
        data.qpos[7:] = rng.uniform(table.lower, table.upper)
        data.qpos[3:7] = quat.normalize(rng.normal(size=4))
        mujoco.mj_kinematics(model, data)
        from_bodies = R.body_chain_quaternions(groups, data.xquat[None])
        composed = R.chain_quaternions(groups, data.qpos[None, 7:])
        # equal as rotations: |q1 . q2| = 1
        assert np.allclose(np.abs(np.sum(from_bodies * composed, axis=-1)), 1.0, atol=1e-12)


def test_velocity_reward():
    ref = np.ones((1, 32))
    values = [R.velocity_reward(ref + s, ref, 0.1)[0] for s in SCALES]
    assert strictly_falling(values)


def test_com_reward():
    ref = np.array([[0.3, 0.1, 0.9]])
    values = [R.com_reward(ref + s * np.array([0.1, -0.2, 0.05]), ref, 10.0)[0] for s in SCALES]
    assert strictly_falling(values)


def test_end_effector_reward():
    ref = np.zeros((1, 4, 3))
    values = [R.end_effector_reward(ref + s * 0.1, ref, 40.0)[0] for s in SCALES]
    assert strictly_falling(values)


def test_goal_reward_only_penalises_being_too_slow():
    heading, speed = np.array([np.pi / 2]), np.array([1.5])
    on_goal = R.goal_reward(np.array([[0.0, 1.5]]), heading, speed, 2.5)[0]
    faster = R.goal_reward(np.array([[0.0, 3.0]]), heading, speed, 2.5)[0]
    assert on_goal == pytest.approx(1.0) and faster == pytest.approx(1.0)
    values = [R.goal_reward(np.array([[0.0, 1.5 - s]]), heading, speed, 2.5)[0] for s in SCALES]
    assert strictly_falling(values)
    sideways = R.goal_reward(np.array([[1.5, 0.0]]), heading, speed, 2.5)[0]
    assert sideways == pytest.approx(np.exp(-2.5 * 1.5**2))
