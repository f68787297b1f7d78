"""Each reward term on its own: 1 at the reference, falling monotonically away from it."""

import mujoco
import numpy as np
import pytest

from shared.env import rewards as R
from shared.env.config import CommandConfig, EnvConfig, RewardConfig
from shared.env.state import ReferenceSample
from shared.env.vec_env import BobVecEnv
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


def test_return_reward_asks_for_the_way_back():
    """Moving with the reference scores 1 on it and less off it; off it, heading back at
    offset / RETURN_SECONDS scores 1, and keeping pace with the reference less."""
    ref_velocity, along = np.array([[1.2, 0.0]]), np.zeros((1, 2))
    assert R.return_reward(ref_velocity, ref_velocity, along, 2.0)[0] == pytest.approx(1.0)
    offset = np.array([[0.0, 0.3]])  # Bob 0.3 m right of the reference
    back = ref_velocity + offset / R.RETURN_SECONDS
    assert R.return_reward(back, ref_velocity, offset, 2.0)[0] == pytest.approx(1.0)
    values = [R.return_reward(ref_velocity, ref_velocity, s * offset, 2.0)[0] for s in SCALES]
    assert strictly_falling(values)
    away = ref_velocity - offset / R.RETURN_SECONDS
    assert R.return_reward(away, ref_velocity, offset, 2.0)[0] < values[-1]


def test_the_return_term_is_reported_when_weighted():
    config = EnvConfig(reward=RewardConfig(return_weight=0.2))
    table = R.RewardTable(config, R.reward_tables(load_model(), config))
    assert (table.active[-1].name, table.active[-1].weight) == ("reward_return", 0.2)
    env = BobVecEnv(config, 2, seed=0)
    env.reset()
    info = env.step(np.zeros((2, 26)))[-1]
    assert np.all((info["reward_return"] > 0.0) & (info["reward_return"] <= 1.0))
    assert "reward_return" not in BobVecEnv(EnvConfig(), 1).step(np.zeros((1, 26)))[-1]


def test_capture_reward_asks_for_the_step_under_a_push_not_for_the_path():
    """As the reference, anywhere in the world, scores 1; a push's velocity lowers it, more the
    harder the push; feet stepped out by the push's v / omega score 1 again, the wrong way less."""
    pelvis, feet = np.array([[0.0, 0.0]]), np.array([[0.1, 0.0]])
    omega = np.sqrt(9.81 / np.array([[0.9]]))  # a pelvis 0.9 m high
    ref_velocity = np.array([[1.2, 0.0]])

    def capture(velocity, bob_feet, shift=0.0):
        return R.capture_reward(
            pelvis + shift, velocity, bob_feet + shift, pelvis, ref_velocity, feet, omega, 20.0
        )[0]

    assert capture(ref_velocity, feet) == pytest.approx(1.0)
    assert capture(ref_velocity, feet, shift=np.array([[-0.4, 0.3]])) == pytest.approx(1.0)
    push = np.array([[0.0, 0.83]])  # 300 N for 0.2 s on 72 kg, to Bob's left
    values = [capture(ref_velocity + s * push, feet) for s in SCALES]
    assert strictly_falling(values)
    step = push / omega
    assert capture(ref_velocity + push, feet + step) == pytest.approx(1.0)
    assert capture(ref_velocity + push, feet - step) < values[-1]


def test_the_capture_term_is_reported_when_weighted():
    config = EnvConfig(reward=RewardConfig(capture_weight=0.2))
    assert R.reward_tables(load_model(), config).gravity == pytest.approx(9.81)  # the model's
    env = BobVecEnv(config, 2, seed=0)
    env.reset()
    info = env.step(np.zeros((2, 26)))[-1]
    assert np.all((info["reward_capture"] > 0.0) & (info["reward_capture"] <= 1.0))
    assert "reward_capture" not in BobVecEnv(EnvConfig(), 1).step(np.zeros((1, 26)))[-1]


def test_goal_reward_only_penalises_being_too_slow():
    heading, speed = np.array([np.pi / 2]), np.array([1.5])
    on_goal = R.goal_reward(np.array([[0.0, 1.5]]), heading, speed, 2.5)[0]
    faster = R.goal_reward(np.array([[0.0, 3.0]]), heading, speed, 2.5)[0]
    assert on_goal == pytest.approx(1.0) and faster == pytest.approx(1.0)
    values = [R.goal_reward(np.array([[0.0, 1.5 - s]]), heading, speed, 2.5)[0] for s in SCALES]
    assert strictly_falling(values)
    sideways = R.goal_reward(np.array([[1.5, 0.0]]), heading, speed, 2.5)[0]
    assert sideways == pytest.approx(np.exp(-2.5 * 1.5**2))


def test_the_reward_table_weighs_the_terms_a_config_turns_on():
    model = load_model()
    plain = R.RewardTable(EnvConfig(), R.reward_tables(model, EnvConfig()))
    assert [(t.name, t.weight, t.scale) for t in plain.active] == [
        ("reward_pose", 0.72, 2.0),
        ("reward_velocity", 0.17, 0.1),
        ("reward_com", 0.11, 10.0),
    ]
    values = {"reward_pose": np.array([1.0, 0.5]), "reward_velocity": np.array([1.0, 0.0])}
    values["reward_com"] = np.array([1.0, 0.25])
    assert np.allclose(plain.total(values), [1.0, 0.72 * 0.5 + 0.11 * 0.25])
    config = EnvConfig(
        commands=CommandConfig(enabled=True), reward=RewardConfig(end_effector_weight=0.1)
    )
    commanded = R.RewardTable(config, R.reward_tables(model, config))
    assert [(t.name, t.weight, t.scale) for t in commanded.active[2:]] == [
        ("reward_goal", 0.11, 2.5),  # the goal term takes the com term's weight
        ("reward_end_effector", 0.1, 40.0),
    ]


def test_a_new_term_is_a_function_and_a_table_entry():
    def pelvis_height_term(inputs: R.RewardInputs, scale: float) -> np.ndarray:
        dz = inputs.ref.qpos[:, 2] - inputs.sim.qpos[:, 2]
        return np.exp(-scale * dz * dz)

    terms = {
        **R.REWARD_TERMS,
        "reward_pelvis_height": R.RewardTerm(
            pelvis_height_term, "end_effector_weight", "end_effector_scale", when=R.weighted
        ),
    }
    env = BobVecEnv(EnvConfig(), 2, seed=0)
    env.reset()
    qpos, qvel, body = env.reference_state()
    ref = ReferenceSample(qpos, qvel, body, R.chain_quaternions(env.groups, qpos[:, 7:]))
    off = R.RewardTable(env.config, env.rewards.tables, terms)
    assert "reward_pelvis_height" not in off.terms(env.sim, ref, env.state)  # weight 0: off
    config = EnvConfig(reward=RewardConfig(end_effector_weight=0.2))
    on = R.RewardTable(config, env.rewards.tables, terms)
    values = on.terms(env.sim, ref, env.state)
    assert np.all(values["reward_pelvis_height"] > 0.99)  # Bob starts on the reference
    assert on.active[-1].weight == 0.2


def test_the_path_term_joins_the_goal_term_under_commands_only():
    """path_weight adds a centre-of-mass term toward the commanded reference beside the goal
    term; without commands (where r_c is on anyway) it stays out."""
    model = load_model()
    reward = RewardConfig(path_weight=0.1)
    commanded = EnvConfig(commands=CommandConfig(enabled=True), reward=reward)
    table = R.RewardTable(commanded, R.reward_tables(model, commanded))
    assert [(t.name, t.weight, t.scale) for t in table.active[2:]] == [
        ("reward_goal", 0.11, 2.5),
        ("reward_path", 0.1, 10.0),
    ]
    plain = EnvConfig(reward=reward)
    names = [t.name for t in R.RewardTable(plain, R.reward_tables(model, plain)).active]
    assert "reward_path" not in names and "reward_com" in names
    env = BobVecEnv(commanded, 4, seed=0)
    env.reset()
    info = env.step(env.reference_actions())[4]
    assert np.all(info["reward_path"] > 0.9)  # one step after a start on the reference
    lowest = np.ones(4)
    for _ in range(40):
        info = env.step(np.zeros((4, env.act_dim)))[4]
        lowest = np.minimum(lowest, info["reward_path"])
    assert np.all(lowest < 0.9)  # a limp Bob falls behind his path before his episode ends


# ---- DeepMimic's joint weights (RewardConfig.joint_weights) ---------------------------------

DIFF_WEIGHTS = {  # humanoid3d.txt's DiffWeight written out: the code's reading is checked
    "root": 1.0,
    "chest": 0.5,
    "neck": 0.3,
    "hip": 0.5,
    "knee": 0.3,
    "ankle": 0.2,
    "shoulder": 0.3,
    "elbow": 0.2,
}
POSE_SUM = 1.0 + 0.5 + 0.3 + 2 * (0.5 + 0.3 + 0.2 + 0.3 + 0.2)  # every joint of r_p: 4.8


def _diff_weight(hinge: str) -> float:
    """Return the DiffWeight of the DeepMimic joint a hinge of Bob's reproduces."""
    for part in ("Hip", "Knee", "Ankle", "Shoulder", "Elbow"):
        if part in hinge:
            return DIFF_WEIGHTS[part.lower()]
    return DIFF_WEIGHTS["chest" if hinge.startswith("upperback") else "neck"]


ONE_HINGE_EACH = ("lHip_2", "rKnee", "rAnkle_1", "lShoulder_torsion", "lElbow_flexion_extension")


@pytest.mark.parametrize("hinge", (*ONE_HINGE_EACH, "upperback_y", "lowerneck_x"))
def test_deepmimic_weights_give_each_joint_its_diff_weight_in_the_pose(groups, hinge):
    """A rotation of one hinge costs r_p its joint's DiffWeight / 4.8 of the squared angle."""
    pose_weights, _ = R.deepmimic_joint_weights(None, True, True)
    assert pose_weights.sum() == pytest.approx(1.0)
    names = joint_table().names
    ref, bent = np.zeros((1, 44)), np.zeros((1, 44))
    bent[0, names.index(hinge)] = 0.3
    root = np.array([[1.0, 0.0, 0.0, 0.0]])
    errors = R.joint_rotation_errors(groups, bent, ref, root, root)
    uniform, weighted = R.pose_reward(errors, 2.0), R.pose_reward(errors, 2.0, pose_weights)
    assert uniform[0] == pytest.approx(np.exp(-2.0 * 0.09))
    assert weighted[0] == pytest.approx(np.exp(-2.0 * 0.09 * _diff_weight(hinge) / POSE_SUM))


def test_deepmimic_weights_count_the_root_rotation_at_its_own_weight(groups):
    pose_weights, _ = R.deepmimic_joint_weights(None, True, True)
    hinges, upright = np.zeros((1, 44)), np.array([[1.0, 0.0, 0.0, 0.0]])
    tilted = np.array([[np.cos(0.2), np.sin(0.2), 0.0, 0.0]])  # 0.4 rad about x
    errors = R.joint_rotation_errors(groups, hinges, hinges, tilted, upright)
    assert R.pose_reward(errors, 2.0, pose_weights)[0] == pytest.approx(
        np.exp(-2.0 * 0.16 * DIFF_WEIGHTS["root"] / POSE_SUM)
    )
    without_root, _ = R.deepmimic_joint_weights(None, False, True)
    assert len(without_root) == len(pose_weights) - 1
    assert without_root.sum() == pytest.approx(1.0)


def test_deepmimic_weights_give_each_joint_velocity_its_joints_weight():
    """r_v's columns: the root's six velocities, then the driven hinges, each weighing its
    DeepMimic joint's DiffWeight over the joints' sum (a chain's hinges share their joint's)."""
    _, with_root = R.deepmimic_joint_weights(None, True, True)
    _, without_root = R.deepmimic_joint_weights(None, True, False)
    driven = joint_table().driven_names
    assert len(with_root) == 6 + len(driven) and len(without_root) == len(driven)
    assert np.allclose(with_root[:6], DIFF_WEIGHTS["root"] / POSE_SUM)
    expected = np.array([_diff_weight(h) for h in driven])
    assert np.allclose(with_root[6:], expected / POSE_SUM)
    assert np.allclose(without_root, expected / (POSE_SUM - DIFF_WEIGHTS["root"]))
    ref = np.zeros((1, 6 + len(driven)))
    moved = ref.copy()
    moved[0, 6 + driven.index("rKnee")] = 2.0
    assert R.velocity_reward(moved, ref, 0.1, with_root)[0] == pytest.approx(
        np.exp(-0.1 * 4.0 * DIFF_WEIGHTS["knee"] / POSE_SUM)
    )


def test_the_environment_weighs_its_pose_and_velocity_terms_as_configured():
    """Bob at the same states under both weightings (the reward does not enter the physics):
    each term's exponent is the same errors' squares, weighed by DiffWeights over 4.8 (0.2 /
    4.8 to 1 / 4.8 of the plain sum) instead of summed."""
    seen = {}
    for weighting in ("uniform", "deepmimic"):
        env = BobVecEnv(EnvConfig(reward=RewardConfig(joint_weights=weighting)), 4, seed=3)
        env.reset()
        for _ in range(5):
            info = env.step(np.zeros((4, env.act_dim)))[-1]
        seen[weighting] = env.sim.qpos.copy(), info["reward_pose"], info["reward_velocity"]
    (q_u, pose_u, velocity_u), (q_dm, pose_dm, velocity_dm) = seen["uniform"], seen["deepmimic"]
    assert np.array_equal(q_u, q_dm)
    lightest, heaviest = 0.2 / POSE_SUM, 1.0 / POSE_SUM
    for uniform, weighted in ((pose_u, pose_dm), (velocity_u, velocity_dm)):
        ratio = np.log(weighted) / np.log(uniform)
        assert np.all((ratio >= lightest - 1e-9) & (ratio <= heaviest + 1e-9)), ratio


def test_an_unknown_joint_weighting_is_refused():
    with pytest.raises(ValueError, match="joint_weights"):
        RewardConfig(joint_weights="equal")
