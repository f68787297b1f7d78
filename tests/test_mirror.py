"""Bob's left-right mirror (shared/env/mirror.py), checked against MuJoCo and the environment.

Each map is held to what it stands for: the joint map to the mirror image of every body in real
forward kinematics, the observation map to the observation of the physically mirrored state,
the action map to the environment's own servo targets.
"""

from dataclasses import replace

import mujoco
import numpy as np
import pytest
import torch

from services.learner.service import LearnerConfig, LearnerService
from shared.env.config import CommandConfig, EnvConfig
from shared.env.mirror import (
    FLIP_AXIAL,
    FLIP_HEADING,
    MirrorUnsupported,
    PolicyMirror,
    clip_mismatch,
    joint_mirror,
    mate,
    mirror_shift,
)
from shared.env.observation import (
    build_observation,
    foot_heights,
    foot_spheres,
    pelvis_velocities,
)
from shared.env.reference import reference_for
from shared.env.vec_env import BobVecEnv
from shared.motion import quat
from shared.robot.model import joint_table, load_model
from shared.wire.bus import InProcBus

WALK = EnvConfig(action_mode="residual", torque_limits="deepmimic")


def _mirrored_pose(qpos: np.ndarray) -> np.ndarray:
    """Return Bob's qpos [N, 51] reflected through the world's xz plane, as MuJoCo sees it."""
    index, sign = joint_mirror()
    out = qpos.copy()
    out[:, 1] = -qpos[:, 1]
    out[:, 3:7] = qpos[:, 3:7] * [1.0, -1.0, 1.0, -1.0]  # F R F, F = diag(1, -1, 1)
    out[:, 7 + index] = qpos[:, 7:] * sign
    return out


def _mirrored_velocity(qvel: np.ndarray) -> np.ndarray:
    index, sign = joint_mirror()
    out = qvel.copy()
    out[:, 0:3] = qvel[:, 0:3] * FLIP_HEADING
    out[:, 3:6] = qvel[:, 3:6] * FLIP_AXIAL  # body-frame angular velocity, an axial vector
    out[:, 6 + index] = qvel[:, 6:] * sign
    return out


def _foot_heights(qpos: np.ndarray) -> np.ndarray:
    """Return the foot block (`foot_heights`) of each pose [N, 51], by forward kinematics."""
    model = load_model()
    data = mujoco.MjData(model)
    spheres = foot_spheres(model)
    heights = []
    for pose in qpos:
        data.qpos[:] = pose
        mujoco.mj_kinematics(model, data)
        heights.append(foot_heights(data.geom_xpos[None, :, 2], spheres)[0])
    return np.array(heights)


def _simulated_states(config=WALK, steps=12, n=6):
    """Return qpos, qvel of Bob after a few random actions, turned to random headings."""
    env = BobVecEnv(config, n, seed=3)
    env.reset()
    rng = np.random.default_rng(4)
    for _ in range(steps):
        env.step(rng.uniform(-0.3, 0.3, (n, 26)))
    qpos, qvel = env.sim.qpos.copy(), env.sim.qvel.copy()
    turn = quat.from_yaw(rng.uniform(-np.pi, np.pi, n))
    qpos[:, :3] = quat.rotate(turn, qpos[:, :3])
    qpos[:, 3:7] = quat.mul(turn, qpos[:, 3:7])
    qvel[:, :3] = quat.rotate(turn, qvel[:, :3])
    return qpos, qvel


def test_the_joint_map_puts_every_body_at_its_mates_mirror_image():
    model = load_model()
    data = mujoco.MjData(model)
    names = [model.body(b).name for b in range(model.nbody)]
    mates = [names.index(mate(name)) for name in names]
    assert mates != list(range(model.nbody))  # the limbs do change places
    qpos, _ = _simulated_states()
    for pose, mirrored in zip(qpos, _mirrored_pose(qpos), strict=True):
        data.qpos[:] = pose
        mujoco.mj_kinematics(model, data)
        bodies = data.xpos.copy()
        data.qpos[:] = mirrored
        mujoco.mj_kinematics(model, data)
        np.testing.assert_allclose(data.xpos[mates], bodies * FLIP_HEADING, atol=1e-9)


def test_the_observation_map_is_the_observation_of_the_mirrored_state():
    """With a reference that is its own mirror (a still pose at zero), mirroring the inputs
    equals observing the mirrored Bob half a cycle on: every block, commands, history and
    foot heights too (those from forward kinematics of each pose)."""
    config = replace(
        WALK, commands=CommandConfig(enabled=True), velocity_history=(1, 3), foot_heights=True
    )
    mirror = PolicyMirror(config)
    mirror.angles.zero_()
    mirror.velocities.zero_()
    qpos, qvel = _simulated_states(config)
    reference = qpos[::-1].copy()  # another of the states as each one's reference
    reference[:, 7:] = 0.0
    phase = np.linspace(0.05, 0.9, len(qpos))
    command = np.stack([np.linspace(0.5, 2.0, len(qpos)), np.linspace(-3, 3, len(qpos))], 1)
    rotation = quat.to_matrix(qpos[:, 3:7])
    history = np.stack([pelvis_velocities(qvel * s, rotation) for s in (0.5, 2.0)])
    feet = _foot_heights(qpos)
    obs = build_observation(qpos, qvel, reference, phase, command, None, history=history, feet=feet)
    mirrored_history = history * np.stack([FLIP_HEADING, FLIP_AXIAL])
    expected = build_observation(
        _mirrored_pose(qpos),
        _mirrored_velocity(qvel),
        _mirrored_pose(reference),
        phase + 0.5,
        command * [1.0, -1.0],
        None,
        history=mirrored_history,
        feet=_foot_heights(_mirrored_pose(qpos)),
    )
    assert not np.allclose(feet, feet[:, [2, 3, 0, 1]])  # the swap is seen
    got = mirror.observations(torch.as_tensor(obs)).numpy()
    np.testing.assert_allclose(got, expected, atol=1e-5)


@pytest.mark.parametrize(
    "motion, shift, distance",
    [
        ("walk", 0.5, 0.058),  # one step on
        ("run", 0.5, 0.097),
        ("jump", 0.0, 0.112),  # two-footed
        ("backflip", 0.0, 0.086),
        ("spinkick", 0.5, 0.487),  # no mirror (MAX_ASYMMETRY)
    ],
)
def test_each_clip_is_mirrored_at_the_shift_that_maps_it_onto_itself(motion, shift, distance):
    reference = reference_for(motion, WALK.control_dt, None)
    assert mirror_shift(reference) == (shift, pytest.approx(distance, abs=0.005))


def test_the_walks_shoulder_torsions_are_the_least_symmetric_of_its_joints():
    """Where the reference-relative map matters: Bob's right shoulder torsion is clamped at its
    range and the left one is not, so the plain mirror of the walk half a cycle on misses."""
    miss = clip_mismatch(reference_for("walk", WALK.control_dt, None), 0.5).max(0)
    names = joint_table().names
    worst = sorted(np.argsort(miss)[-2:])
    assert [names[i] for i in worst] == ["lShoulder_torsion", "rShoulder_torsion"]
    assert miss[worst] == pytest.approx([0.60, 0.60], abs=0.01)


@pytest.mark.parametrize("motions", [("walk",), ("walk", "jump")])
def test_the_map_is_its_own_inverse_and_takes_the_reference_to_its_shifted_phase(motions):
    config = replace(WALK, motions=motions)
    mirror = PolicyMirror(config)
    env = BobVecEnv(config, 8, seed=2)
    obs = torch.as_tensor(env.reset())  # random start phases: Bob on his reference
    mirrored = mirror.observations(obs)
    torch.testing.assert_close(mirror.observations(mirrored), obs, atol=1e-4, rtol=0)
    motion = env.state.motion
    assert len(motions) == 1 or len(set(motion)) == 2  # each shift is used
    for m, reference in enumerate(env.references):
        rows = motion == m
        shift = mirror_shift(reference)[0]
        later = reference.at((env.phase()[rows] + shift) * reference.duration)[0]
        # the clips are only nearly symmetric, so this holds through the reference-relative
        # map (a plain joint mirror misses the walk's shoulder torsions by up to 0.6 rad)
        torch.testing.assert_close(
            mirrored[rows, 6:50],
            torch.as_tensor(later[:, 7:], dtype=torch.float32),
            atol=1e-3,
            rtol=0,
        )


def test_on_its_reference_a_state_is_bob_exactly_on_the_clip():
    mirror = PolicyMirror(WALK)
    obs = torch.as_tensor(BobVecEnv(WALK, 8, seed=6).reset())  # starts on the reference
    moved = obs.clone()
    moved[:, :100] += torch.randn(8, 100)  # Bob anywhere else, at the same phase
    # the table's bins are 2.5 ms apart, the clip's rows 17 ms: where a row falls inside a bin
    # the joint velocities' two interpolations differ by up to about 0.02 rad/s
    torch.testing.assert_close(mirror.on_reference(moved), obs, atol=0.03, rtol=0)


def test_a_mirrored_action_sets_the_mirrored_servo_targets():
    mirror = PolicyMirror(WALK)
    env = BobVecEnv(WALK, 1, seed=0)
    table, (index, sign) = joint_table(), joint_mirror()
    rest = np.zeros((4, env.model.nq))
    rest[:, 7:] = table.default  # Bob's rest pose is its own mirror image
    actions = np.random.default_rng(1).uniform(-0.2, 0.2, (4, 26))
    mirrored = mirror.actions(torch.as_tensor(actions)).numpy()
    targets = np.zeros((4, 44))
    targets[:, table.driven] = env._targets(actions, rest, np.zeros((4, env.model.nv)))
    expected = np.zeros((4, 44))
    expected[:, index] = targets * sign
    got = env._targets(mirrored, rest, np.zeros((4, env.model.nv)))
    np.testing.assert_allclose(got, expected[:, table.driven], atol=1e-12)


def _learner(tmp_path, env):
    config = LearnerConfig(
        run="mirror",
        run_dir=str(tmp_path / "run"),
        env=env,
        ppo=replace(LearnerConfig().ppo, mirror_coef=1.0),
    )
    return LearnerService(InProcBus(), config)


def test_a_learner_under_a_mirror_weight_holds_its_walks_mirror(tmp_path):
    learner = _learner(tmp_path, WALK)
    learner.start()
    assert isinstance(learner.ppo.mirror, PolicyMirror)
    assert learner.ppo.mirror.shifts.tolist() == [0.5]
    assert learner.ppo.mirror.asymmetry == {"walk": pytest.approx(0.058, abs=0.005)}
    assert str(learner.ppo.mirror) == "walk at phase shift 0.5, 0.058 rad off"
    learner.close()


@pytest.mark.parametrize(
    "change, match",
    [
        ({"action_mode": "range"}, "residual"),
        ({"future_frames": (5,)}, "future_frames"),
        ({"motions": ("walk", "spinkick")}, r"themselves .*: spinkick \(0\.\d\d\)$"),
    ],
)
def test_a_setup_without_a_mirror_stops_the_learner_with_the_reason(tmp_path, change, match):
    learner = _learner(tmp_path, replace(WALK, **change))
    with pytest.raises(MirrorUnsupported, match=match):
        learner.start()
    learner.close()
