"""Environment contract tests (dm_control style) and the paper's episode mechanics."""

import dataclasses

import gymnasium as gym
import mujoco
import numpy as np
import pytest
import torch

import shared.env  # noqa: F401  (registers BobMimic-v0)
from shared.env import events, reference
from shared.env import rewards as R
from shared.env.config import CommandConfig, EnvConfig, PerturbationConfig, TerminationConfig
from shared.env.observation import STATE_DIM
from shared.env.state import ReferenceSample
from shared.env.vec_env import BobVecEnv
from shared.motion import quat
from shared.robot import constants as C
from shared.robot.model import ankle_sphere_geoms

DEFAULT_MOTIONS = ("walk", "run", "jump")


def snapshots(env: BobVecEnv) -> list[mujoco.MjData]:
    """Return each of the batch's simulations as an MjData of its own."""
    return [env.snapshot(i) for i in range(env.num_envs)]


def reference_now(env: BobVecEnv) -> ReferenceSample:
    """Return the reference at each environment's time, sampled afresh (no look-ahead)."""
    qpos, qvel, body = env.reference_state()
    return ReferenceSample(qpos, qvel, body, R.chain_quaternions(env.groups, qpos[:, 7:]))


@pytest.mark.parametrize("motion", DEFAULT_MOTIONS)
def test_observations_match_the_declared_space(motion):
    env = gym.make("BobMimic-v0", motion=motion)
    obs, _ = env.reset(seed=3)
    assert env.observation_space.contains(obs)
    assert env.action_space.shape == (26,)
    for _ in range(20):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs) and np.isfinite(reward)
        if terminated or truncated:
            env.reset()


def test_same_seed_same_trajectory():
    def rollout(seed):
        env = BobVecEnv(EnvConfig(), 4, seed=seed)
        rng = np.random.default_rng(0)
        observations = [env.reset()]
        for _ in range(30):
            observations.append(env.step(rng.uniform(-1, 1, (4, 26)))[0])
        return np.stack(observations)

    assert np.array_equal(rollout(7), rollout(7))
    assert not np.array_equal(rollout(7), rollout(8))


def test_initial_states_differ_between_resets():
    env = BobVecEnv(EnvConfig(), 1, seed=0)
    starts = {round(float(env.reset()[0, 101]), 6) for _ in range(10)}  # the phase's cosine
    assert len(starts) == 10


def test_reset_places_bob_on_the_reference():
    env = BobVecEnv(EnvConfig(), 3, seed=1)
    env.reset()
    ref_qpos, ref_qvel, ref_body = env.reference_state()
    spheres = env._spheres
    for i, data in enumerate(snapshots(env)):
        lift = data.qpos[2] - ref_qpos[i, 2]  # only where the clip's feet dip into the floor
        assert np.allclose(np.delete(data.qpos, 2), np.delete(ref_qpos[i], 2))
        assert 0.0 <= lift < 0.01
        if lift > 0.0:  # then just enough to stand on it
            bottom = data.geom_xpos[spheres, 2] - env.model.geom_size[spheres, 0]
            assert abs(bottom.min()) < 1e-9
        assert np.allclose(data.qvel, ref_qvel[i])
        # Body positions are interpolated between table rows: FK of the lerped pose is close.
        lifted = ref_body[i] + np.array([0.0, 0.0, lift])
        assert np.abs(data.xpos[1:] - lifted).max() < 1e-3


def test_batch_buffers_hold_each_simulation_and_resets_are_fresh():
    env = BobVecEnv(EnvConfig(), 3, seed=2)
    env.reset()
    for _ in range(40):  # long enough for some episodes to end and reset
        env.step(np.random.default_rng(1).uniform(-1, 1, (3, 26)))
    for i, data in enumerate(snapshots(env)):
        assert np.array_equal(env.sim.qpos[i], data.qpos)
        assert np.array_equal(env.sim.qvel[i], data.qvel)
        assert np.array_equal(env.sim.body_pos[i], data.xpos[1:])
        assert np.allclose(env.sim.pelvis_rotation[i], quat.to_matrix(data.qpos[3:7]))
    env._reset_rows(np.array([1]))
    fresh = env.snapshot(1)
    assert fresh.time == 0.0 and not fresh.qacc_warmstart.any() and not fresh.xfrc_applied.any()
    assert np.array_equal(fresh.ctrl, fresh.qpos[7:][env.table.driven])


def test_rewards_are_one_on_the_reference():
    env = BobVecEnv(EnvConfig(), 2, seed=0)
    env.reset()
    ref = reference_now(env)
    terms = env.rewards.terms(env.sim, ref, env.state)
    assert set(terms) == {"reward_pose", "reward_velocity", "reward_com"}
    for name, value in terms.items():
        assert np.allclose(value, 1.0, atol=1e-6), name
    errors = R.tracking_errors(env.sim, ref, 7 + env.table.driven, diagnostics=False)
    assert np.all(errors["body_error_m"] < 1e-3)


def test_phase_advances_and_loops():
    env = BobVecEnv(EnvConfig(), 1, seed=0)
    env.reset()
    duration = env.references[0].duration
    env.state.start_time[:] = duration - 2.5 * env.config.control_dt
    before = env.phase()[0]
    env.state.steps[:] = 3
    after = env.phase()[0]
    assert before > 0.9 and after < 0.1  # wrapped past 1 and kept the fraction


def test_non_loop_clip_ends_at_phase_one():
    config = EnvConfig(motions=("punch",))
    env = BobVecEnv(config, 1, seed=0)
    env.reset()
    assert env.phase()[0] <= 0.5  # none clips start in [0, 0.5]
    env.state.start_time[:] = env.references[0].duration - 0.5 * config.control_dt
    ref_qpos, ref_qvel, _ = env.reference_state()
    env.place(np.array([0]), env.state.start_time[:1], ref_qpos[:1], ref_qvel[:1])
    _, _, terminated, _, info = env.step(env.reference_actions())
    assert terminated[0] and not info["fell"][0]


def test_fall_terminates():
    config = EnvConfig(termination=TerminationConfig(max_body_error_m=10.0, max_tilt_rad=3.2))
    env = BobVecEnv(config, 1, seed=0)
    env.reset()
    env.batch.qpos[0, 2] = 0.25  # drop the pelvis to the floor: low and in contact
    env.batch.qvel[0] = 0
    env.batch.forward(np.array([0]), stage=mujoco.mjtStage.mjSTAGE_VEL)  # as a step ends
    _, _, terminated, _, info = env.step(np.zeros((1, 26)))
    assert terminated[0] and info["fell"][0]
    assert "final_obs" in info and info["episode_length"][0] == 1


def test_time_limit_truncates():
    config = EnvConfig(termination=TerminationConfig(episode_seconds=0.05, max_body_error_m=5.0))
    env = BobVecEnv(config, 2, seed=0)
    env.reset()
    truncated = np.zeros(2, dtype=bool)
    for _ in range(3):
        _, _, terminated, truncated, _ = env.step(env.reference_actions())
    assert truncated.all() and not terminated.any()


def _steps_to_time_limit(env: BobVecEnv) -> int:
    """Step ``env`` on its reference from a reset until its episodes are truncated."""
    env.reset()
    for step in range(1, 1000):
        _, _, terminated, truncated, _ = env.step(env.reference_actions())
        assert not terminated.any()
        if truncated.any():
            assert truncated.all()
            return step
    raise AssertionError("no time limit within 1000 steps")


def test_the_episode_length_curriculum_grows_the_time_limit_with_the_runs_env_steps():
    """DeepMimic's annealed time limit: 0.05 s before training, growing linearly to the full
    0.2 s over 1,000 env steps and staying there; a batch never told the run's steps (the
    evaluator's) keeps the full limit, and with the curriculum off the steps change nothing."""
    termination = TerminationConfig(
        episode_seconds=0.2, limit_start_seconds=0.05, limit_anneal_steps=1000, max_body_error_m=5.0
    )
    env = BobVecEnv(EnvConfig(termination=termination), 2, seed=0)
    assert _steps_to_time_limit(env) == 12  # never told: the full 0.2 s
    for env_steps, steps in ((0, 3), (600, 8), (1000, 12), (10**12, 12)):
        env.set_training_steps(env_steps)
        assert _steps_to_time_limit(env) == steps, env_steps
    off = BobVecEnv(EnvConfig(termination=dataclasses.replace(termination, limit_anneal_steps=0)))
    off.set_training_steps(0)
    assert _steps_to_time_limit(off) == 12


@pytest.mark.parametrize(
    "fields",
    [
        {"limit_anneal_steps": -1.0},
        {"limit_anneal_steps": float("nan")},
        {"limit_anneal_steps": 1e6, "limit_start_seconds": 0.0},
        {"limit_anneal_steps": 1e6, "limit_start_seconds": 20.0},
        {"limit_anneal_steps": 1e6, "limit_start_seconds": float("nan")},
    ],
)
def test_an_episode_length_curriculum_that_runs_backwards_or_from_nothing_is_refused(fields):
    with pytest.raises(ValueError, match="limit_"):
        TerminationConfig(**fields)


def test_commands_turn_the_initial_heading_and_speed():
    config = EnvConfig(commands=CommandConfig(enabled=True))
    env = BobVecEnv(config, 8, seed=2)
    obs = env.reset()
    assert obs.shape[1] == STATE_DIM + 2 + 3
    yaw = quat.yaw(np.stack([d.qpos[3:7] for d in snapshots(env)]))
    plain_yaw = quat.yaw(env.references[0].at(env.state.start_time)[0][:, 3:7])
    # The reference walk heads along +x; the command turns Bob by the commanded heading.
    turned = np.angle(np.exp(1j * (yaw - plain_yaw - env.state.heading)))
    assert np.abs(turned).max() < 1e-6
    velocity = np.stack([d.qvel[:2] for d in snapshots(env)])
    heading_of_velocity = np.arctan2(velocity[:, 1], velocity[:, 0])
    assert np.abs(np.angle(np.exp(1j * (heading_of_velocity - env.state.heading)))).max() < 0.5
    _, _, _, _, info = env.step(env.reference_actions())
    assert "reward_goal" in info and "reward_com" not in info


def test_skill_selector_one_hot_matches_the_motion():
    config = EnvConfig(motions=DEFAULT_MOTIONS)
    env = BobVecEnv(config, 12, seed=0)
    obs = env.reset()
    one_hot = obs[:, -3:]
    assert np.array_equal(one_hot.argmax(axis=1), env.state.motion)
    assert np.allclose(one_hot.sum(axis=1), 1.0)
    assert len(set(env.state.motion.tolist())) > 1


def test_mass_scale_round_trip_changes_the_simulation_at_once():
    env = gym.make("BobMimic-v0", motion="walk").unwrapped
    env.reset(seed=0)
    masses = env._vec.model.body_mass.copy()
    env.set_mass_scale(0.01)
    assert env.mass_scale == 0.01
    assert np.allclose(env._vec.model.body_mass, 0.01 * masses)
    _, _, _, _, info = env.step(np.zeros(26))
    assert info["mass_scale"] == 0.01
    env.set_mass_scale(1.0)
    assert np.array_equal(env._vec.model.body_mass, masses)


def test_holding_the_reference_beats_doing_nothing():
    """The reward tells good from bad: reference PD targets earn more than a limp Bob."""

    def mean_reward(policy):
        env = BobVecEnv(EnvConfig(), 8, seed=5)
        env.reset()
        total = 0.0
        for _ in range(20):
            total += env.step(policy(env))[1].mean()
        return total / 20

    assert mean_reward(BobVecEnv.reference_actions) > mean_reward(lambda e: np.zeros((8, 26))) + 0.1


def test_pushes_and_noise_are_off_by_default_and_work_when_on():
    config = EnvConfig()
    assert config.perturbations.push_force == 0 and config.perturbations.observation_noise == 0
    noisy = dataclasses.replace(
        config,
        perturbations=dataclasses.replace(
            config.perturbations,
            push_force=200.0,
            push_interval_seconds=0.01,
            observation_noise=0.1,
        ),
    )
    env = BobVecEnv(noisy, 2, seed=0)
    env.reset()
    env.step(np.zeros((2, 26)))
    assert np.abs(env.snapshot(0).xfrc_applied[1, :2]).sum() > 0


def test_pushes_keep_to_their_force_range():
    """push_force_min raises the floor of each push's force; an empty range is refused."""
    config = EnvConfig()
    ranged = dataclasses.replace(
        config,
        perturbations=PerturbationConfig(
            push_force=400.0, push_force_min=300.0, push_interval_seconds=0.01
        ),
    )
    env = BobVecEnv(ranged, 8, seed=0)
    env.reset()
    forces = []
    for _ in range(40):
        env.step(np.zeros((8, 26)))
        forces += [np.linalg.norm(d.xfrc_applied[1, :2]) for d in snapshots(env)]
    pushed = np.array([f for f in forces if f > 0])
    assert len(pushed) > 100 and pushed.min() >= 300.0 - 1e-9 and pushed.max() <= 400.0
    with pytest.raises(ValueError, match="push_force_min"):
        PerturbationConfig(push_force=300.0, push_force_min=500.0)


def test_push_sampler_learns_which_pushes_fail_and_draws_toward_them():
    """A fall within the outcome window fails its push's cell, a window run out passes it, an
    episode ended by time drops it; weighted draws then land in the failing direction."""
    dt = EnvConfig().control_dt
    sampler = events.PushSampler(motions=1, num_envs=3, weighting=1.0, control_dt=dt)
    rng = np.random.default_rng(0)
    heading = np.array([0.0, 0.0, 1.0])
    sampler.observe(np.zeros(3, dtype=int), np.array([0.05, 0.05, 0.55]), heading)
    relative = [sampler.direction(rng, i) - heading[i] for i in range(3)]  # nothing learnt yet
    cells = [events.DIRECTION_BINS * r / (2 * np.pi) for r in relative]
    no, fell = np.zeros(3, dtype=bool), np.array([True, False, False])
    sampler.settle(fell, no)  # env 0 falls at once; envs 1 and 2 stand
    sampler.settle(no, np.array([False, True, False]))  # env 1's episode ends by time
    for _ in range(sampler.window):
        sampler.settle(no, no)  # env 2's window runs out
    rates = sampler.fall_rate[0]
    assert rates[0, int(cells[0])] == pytest.approx(events.RATE)  # the one fall
    assert rates.sum() == pytest.approx(events.RATE) and (sampler.pending == -1).all()
    draws = []
    for _ in range(50):
        draws.append(sampler.direction(rng, 0) % (2 * np.pi))
        sampler.pending[0] = -1
    assert all(int(events.DIRECTION_BINS * d / (2 * np.pi)) == int(cells[0]) for d in draws)
    sampler.observe(np.zeros(3, dtype=int), np.full(3, 0.55), heading)  # a phase with no falls
    spread = {
        int(events.DIRECTION_BINS * sampler.direction(rng, 0) / (2 * np.pi)) % 8 for _ in range(100)
    }
    assert len(spread) == events.DIRECTION_BINS  # uniform where nothing has failed


def test_weighted_pushes_go_where_bob_falls_and_off_they_change_nothing():
    """An environment learns its push cells' fall rates from its own episodes; with weighting
    off it learns nothing and pushes exactly as before (the golden trajectories check the
    draws)."""

    def pushes(weighting: float) -> BobVecEnv:
        config = EnvConfig(
            perturbations=PerturbationConfig(
                push_force=3000.0, push_interval_seconds=0.05, push_weighting=weighting
            )
        )
        env = BobVecEnv(config, 8, seed=0)
        env.reset()
        for _ in range(120):
            env.step(np.zeros((8, 26)))
        return env

    assert not pushes(0.0).pushes.fall_rate.any()
    assert pushes(1.0).pushes.fall_rate.max() > 0.0  # 3000 N pushes fell Bob
    with pytest.raises(ValueError, match="push_weighting"):
        PerturbationConfig(push_weighting=1.5)


def test_mass_randomisation_draws_each_episodes_masses_within_the_spread():
    """Each environment steps masses of its own, drawn at every start within 1 +/- spread of
    the curriculum's; the physics feels them; a spread of 1 or more is refused."""
    spread = PerturbationConfig(body_mass_spread=0.2)
    config = dataclasses.replace(EnvConfig(), perturbations=spread)
    env, plain = BobVecEnv(config, 3, seed=0), BobVecEnv(EnvConfig(), 3, seed=0)
    env.reset()
    nominal = plain.model.body_mass
    assert np.array_equal(env.model.body_mass, nominal)  # the shared model keeps Bob's own
    ratios = np.array([m.body_mass[1:] / nominal[1:] for m in env.models])
    assert ratios.min() >= 0.8 and ratios.max() <= 1.2 and ratios.std() > 0.05
    assert not np.array_equal(ratios[0], ratios[1])
    env.set_mass_scale(0.5)
    assert np.allclose(env.models[2].body_mass, 0.5 * nominal * env.mass_factors[2])
    assert np.allclose(
        env.models[2].body_inertia, 0.5 * plain.model.body_inertia * env.mass_factors[2][:, None]
    )
    env.set_mass_scale(1.0)
    before = [m.body_mass.copy() for m in env.models]
    times = np.array([0.2, 0.2, 0.2])
    qpos, qvel, _ = plain.reference_state()
    for e in (env, plain):
        e.place(np.array([1]), times[:1], qpos[:1], qvel[:1])  # a new episode for env 1 alone
    assert np.array_equal(env.models[0].body_mass, before[0])
    assert not np.array_equal(env.models[1].body_mass, before[1])
    for _ in range(10):
        for e in (env, plain):
            e.step(np.zeros((3, 26)))
    assert not np.allclose(env.sim.qpos[1], plain.sim.qpos[1], atol=1e-4)
    with pytest.raises(ValueError, match="body_mass_spread"):
        PerturbationConfig(body_mass_spread=1.0)


def test_the_batch_steps_as_a_loop_over_one_mjdata_each_does():
    """One batched step is, bit for bit, mj_step2, mj_step and mj_step1 on each simulation's
    own MjData and model, here under per-environment masses and pushes."""
    perturbed = PerturbationConfig(
        body_mass_spread=0.2, push_force=300.0, push_interval_seconds=0.1
    )
    env = BobVecEnv(dataclasses.replace(EnvConfig(), perturbations=perturbed), 4, seed=5)
    env.reset()
    rng = np.random.default_rng(2)
    compared = 0
    for _ in range(20):
        before = snapshots(env)
        _, _, terminated, truncated, _ = env.step(rng.uniform(-0.5, 0.5, (4, 26)))
        after = snapshots(env)
        for i in np.flatnonzero(~(terminated | truncated)):  # a reset row starts anew
            data, model = before[i], env.models[i]
            data.ctrl[:], data.xfrc_applied[:] = after[i].ctrl, after[i].xfrc_applied
            mujoco.mj_step2(model, data)
            mujoco.mj_step(model, data, env.substeps - 1)
            mujoco.mj_step1(model, data)
            assert np.array_equal(data.qpos, env.sim.qpos[i])
            assert np.array_equal(data.qvel, env.sim.qvel[i])
            assert np.array_equal(data.xpos[1:], env.sim.body_pos[i])
            assert np.array_equal(data.geom_xpos[:, 2], env.sim.geom_height[i])
            compared += 1
    assert compared > 40 and len({m.body_mass[3] for m in env.models}) == 4


def test_config_round_trips_through_a_dict():
    config = EnvConfig(motions=("walk", "run"), commands=CommandConfig(enabled=True))
    assert EnvConfig.from_dict(config.to_dict()) == config
    with pytest.raises(TypeError):
        EnvConfig.from_dict({**config.to_dict(), "bogus": 1})


def test_residual_actions_aim_at_the_reference_and_range_actions_span_the_range():
    residual = BobVecEnv(EnvConfig(action_mode="residual"), 2, seed=0)
    residual.reset()
    upcoming, velocity, _ = residual._reference(residual._times() + residual.config.control_dt)
    targets = residual._targets(np.zeros((2, 26)), upcoming, velocity)
    reference = upcoming[:, 7 + residual.table.driven]
    assert np.allclose(targets, np.clip(reference, residual._lower, residual._upper))
    ranged = BobVecEnv(EnvConfig(), 1, seed=0)
    now, velocity, _ = ranged._reference(ranged._times())
    low = ranged._targets(-np.ones((1, 26)), now, velocity)
    high = ranged._targets(np.ones((1, 26)), now, velocity)
    assert np.allclose(low, ranged._lower) and np.allclose(high, ranged._upper)
    upcoming, velocity, _ = ranged._reference(ranged._times() + ranged.config.control_dt)
    aimed = ranged._targets(ranged.reference_actions(), upcoming, velocity)
    reference = upcoming[:, 7 + ranged.table.driven]
    assert np.allclose(aimed, np.clip(reference, ranged._lower, ranged._upper))


def test_velocity_feedforward_servos_damp_toward_the_reference_velocity():
    config = EnvConfig(motions=("run",), action_mode="residual", velocity_feedforward=True)
    env = BobVecEnv(config, 3, seed=2)
    env.reset()
    qpos, qvel, _ = env._reference(env._times() + config.control_dt)
    controls = env._targets(np.zeros((3, 26)), qpos, qvel)
    driven = env.table.driven
    target = np.clip(qpos[:, 7 + driven], env._lower, env._upper)
    for i, data in enumerate(snapshots(env)):
        data.ctrl[:] = controls[i]
        mujoco.mj_forward(env.model, data)  # actuator forces of the current state
        q, qd = data.qpos[7 + driven], data.qvel[6 + driven]
        # tau = kp (q_target - q) + kd (qdot_ref - qdot), then the torque limit
        expected = C.KP * (target[i] - q) + C.KD * (qvel[i, 6 + driven] - qd)
        limit = env.model.actuator_forcerange[:, 1]
        assert np.allclose(data.actuator_force, np.clip(expected, -limit, limit), atol=1e-6)
    plain = BobVecEnv(EnvConfig(motions=("run",), action_mode="residual"), 3, seed=2)
    plain.reset()
    assert (plain.model.actuator_ctrllimited == 1).all()  # only feedforward lifts the range


def test_velocity_feedforward_doubles_the_reward_of_replaying_a_run_open_loop():
    def mean_reward(feedforward: bool) -> float:
        config = EnvConfig(
            motions=("run",),
            action_mode="residual",
            torque_limits="deepmimic",
            velocity_feedforward=feedforward,
        )
        env = BobVecEnv(config, 8, seed=0)
        env.reset()
        return float(np.mean([env.step(np.zeros((8, 26)))[1] for _ in range(120)]))

    assert mean_reward(True) > 1.5 * mean_reward(False)


def test_diagnostics_off_leaves_rewards_and_episodes_unchanged():
    def run(diagnostics):
        env = BobVecEnv(EnvConfig(), 2, seed=4, diagnostics=diagnostics)
        env.reset()
        rng = np.random.default_rng(2)
        steps = [env.step(rng.uniform(-1, 1, (2, 26))) for _ in range(30)]
        return steps

    full, lean = run(True), run(False)
    for a, b in zip(full, lean, strict=True):
        assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
        assert np.array_equal(a[2], b[2]) and np.array_equal(a[3], b[3])
        assert {"body_error_relative_m", "joint_error_rad", "speed"} <= set(a[4])
        assert not {"body_error_relative_m", "joint_error_rad", "speed"} & set(b[4])


def test_rewards_from_the_look_ahead_blocks_equal_sampling_the_reference_now():
    config = EnvConfig(motions=("walk", "punch"), commands=CommandConfig(enabled=True))
    env = BobVecEnv(config, 3, seed=6)
    env.reset()
    rng = np.random.default_rng(3)
    for step in range(40):  # across block boundaries, resets and a clock moved by hand
        if step == 25:
            env.state.start_time[1] += 0.1
        _, _, _, _, info = env.step(rng.uniform(-1, 1, (3, 26)))
        terms = env.rewards.terms(env.sim, reference_now(env), env.state)
        rows = env.state.steps > 0  # the rows reset at this step hold their new state
        for name, value in terms.items():
            assert np.allclose(value[rows], info[name][rows]), (step, name)


def test_an_episode_start_samples_its_start_and_look_ahead_in_one_call():
    calls = []

    def sample(times, rows):  # the reference of a clock: qpos[0] holds the time itself
        calls.append(len(times))
        qpos = np.zeros((len(times), 3))
        qpos[:, 0] = times
        return ReferenceSample(qpos, rows[:, None] * 1.0, qpos[:, None], qpos[:, None, None])

    dt = 1 / 60
    blocks = reference.ReferenceBlocks(sample, num_envs=3, dt=dt, length=4)
    start, steps, motion = np.array([0.5, 1.0, 2.0]), np.zeros(3, int), np.zeros(3, int)
    blocks.next(start, steps, motion)  # every row sampled for slots 0-3
    steps += 1
    start[1], steps[1] = 7.0, 0  # row 1 begins a new episode before slot 1
    first = blocks.start(np.array([1]), start, motion)
    assert calls == [12, 4] and first.qpos[0, 0] == 7.0  # its start and slots 1-3: 4 samples
    for _ in range(3):  # slots 1-3: no row is sampled again, row 1 reads its new clock
        ref = blocks.next(start, steps, motion)
        assert ref.qpos[1, 0] == start[1] + (steps[1] + 1) * dt
        steps += 1
    assert calls == [12, 4]


def test_balanced_motions_give_each_motion_an_equal_share_of_the_samples():
    config = EnvConfig(motions=DEFAULT_MOTIONS, balance_motions=True)
    env = BobVecEnv(config, 1, seed=0)
    env.motion_lengths = np.array([600.0, 30.0, 30.0])  # walk episodes last 20 times longer
    draws = np.bincount([env._draw_motion() for _ in range(3000)], minlength=3) / 3000
    assert np.allclose(draws, np.array([1, 20, 20]) / 41, atol=0.02)
    plain = BobVecEnv(EnvConfig(motions=DEFAULT_MOTIONS), 1, seed=0)
    plain.motion_lengths = env.motion_lengths
    draws = np.bincount([plain._draw_motion() for _ in range(3000)], minlength=3) / 3000
    assert np.allclose(draws, 1 / 3, atol=0.03)  # off: uniform, whatever the lengths


def test_episode_ends_update_the_mean_length_of_their_motion():
    env = BobVecEnv(EnvConfig(motions=DEFAULT_MOTIONS, balance_motions=True), 4, seed=1)
    env.reset()
    for _ in range(60):
        _, _, terminated, truncated, info = env.step(np.zeros((4, 26)))
    assert not np.allclose(env.motion_lengths, 1.0)  # episodes ended and were counted
    assert np.all(env.motion_lengths > 1.0)


def test_no_start_sinks_into_the_floor_and_an_ankle_on_it_is_not_a_fall():
    config = EnvConfig(motions=("run",))
    env = BobVecEnv(config, 64, seed=3)
    env.reset()
    spheres = env._spheres
    bottoms = env.sim.geom_height[:, spheres] - env.model.geom_size[spheres, 0]
    assert bottoms.min() >= -1e-9  # the run clip dips 27 mm below the floor at some phases
    lifted = env.sim.qpos[:, 2] - env.reference_state()[0][:, 2]
    assert lifted.min() >= 0.0 and 0.0 < lifted.max() < 0.1
    # an ankle sphere on the floor is a fall only when asked (it is stepping, as the clips do)
    strict = dataclasses.replace(config, termination=TerminationConfig(ankle_contact_falls=True))
    upright = np.tile([1.0, 0.0, 0.0, 0.0], (64, 1))
    for case, falls in ((env, False), (BobVecEnv(strict, 64, seed=3), True)):
        case.reset()
        assert not case.terminations.fell(case.sim, upright, np.zeros(64)).any()
        case.sim.geom_height[:5, ankle_sphere_geoms(case.model)[0]] = 0.0
        fell = case.terminations.fell(case.sim, upright, np.zeros(64))
        assert (fell[:5] == falls).all() and not fell[5:].any()


def test_the_ankle_spheres_are_the_lower_legs_one_sphere_each(bob_model):
    names = sorted(bob_model.geom(int(g)).name for g in ankle_sphere_geoms(bob_model))
    assert names == ["lLowerLeg_sphere0", "rLowerLeg_sphere0"]


def test_a_push_acts_for_its_steps_and_then_lets_go():
    env = BobVecEnv(EnvConfig(), 3, seed=0)
    env.reset()
    env.push(np.array([1]), np.array([[300.0, -100.0]]), steps=2)
    forces = []
    for _ in range(4):
        env.step(np.zeros((3, 26)))
        forces.append(np.stack([d.xfrc_applied[1, :2].copy() for d in snapshots(env)]))
    assert np.array_equal(forces[0][1], [300.0, -100.0]) and np.array_equal(
        forces[1][1], forces[0][1]
    )
    assert not np.any(forces[2]) and not np.any(forces[3])  # let go after two steps
    assert not np.any(forces[0][[0, 2]])  # only the pushed environment


@pytest.mark.parametrize("mass_scale", [0.01, 1.0])
def test_stiffer_held_springs_keep_the_unmapped_hinges_still(mass_scale):
    """Random actions bend the held hinges (the lower back most) 0.2 rad and more on the
    default springs at full mass; ten times stiffer springs hold them within 0.1 rad, and stay
    stable at the curriculum's smallest mass."""

    def largest_bend(stiffness: float) -> float:
        config = EnvConfig(held_stiffness=stiffness, mass_scale=mass_scale)
        env = BobVecEnv(config, 8, seed=1)
        env.reset()
        rng = np.random.default_rng(0)
        held, default = env.table.held, env.table.default[env.table.held]
        bend = 0.0
        for _ in range(200):
            obs = env.step(rng.uniform(-1, 1, (8, env.act_dim)))[0]
            assert np.isfinite(obs).all()
            angles = np.array([d.qpos[7:][held] for d in snapshots(env)])
            bend = max(bend, float(np.abs(angles - default).max()))
        return bend

    stiff = BobVecEnv(EnvConfig(held_stiffness=3000.0), 1).model
    assert stiff.jnt_stiffness[stiff.joint("lowerback_x").id] == 3000.0
    assert stiff.dof_damping[stiff.joint("lowerback_x").dofadr[0]] == 300.0
    if mass_scale == 1.0:
        assert largest_bend(C.HOLD_STIFFNESS) > 0.2
    assert largest_bend(3000.0) < 0.1
    with pytest.raises(ValueError, match="held_stiffness"):
        BobVecEnv(EnvConfig(held_stiffness=0.0), 1)


@pytest.mark.parametrize("velocity_feedforward", [False, True])
def test_servo_gain_scale_multiplies_each_servos_torque_for_the_same_error(velocity_feedforward):
    """At servo_gain_scale 2 every servo pushes twice as hard against the same target error and
    joint velocity (kp and kd both doubled, the feed-forward's kd / kp kept), up to the same
    torque limits; absurd scales are refused by name."""

    def servo_torques(scale: float) -> tuple[np.ndarray, np.ndarray, BobVecEnv]:
        config = EnvConfig(
            servo_gain_scale=scale,
            torque_limits="deepmimic",
            velocity_feedforward=velocity_feedforward,
        )
        env = BobVecEnv(config, 1, seed=3)
        env.reset()
        model, data = env.model, env.snapshot(0)
        rng = np.random.default_rng(7)
        data.qvel[6:] = rng.normal(0.0, 0.5, model.nv - 6)
        data.ctrl[:] = data.qpos[7 + env.table.driven] + rng.normal(0.0, 0.05, model.nu)
        mujoco.mj_forward(model, data)
        return data.actuator_force.copy(), model.actuator_forcerange.copy(), env

    base, base_limits, env = servo_torques(1.0)
    doubled, limits, stiff = servo_torques(2.0)
    assert np.abs(base).max() > 1.0  # the error and velocity above do load the servos
    unclipped = np.abs(2.0 * base) < limits[:, 1]
    assert unclipped.sum() > env.model.nu // 2
    np.testing.assert_allclose(doubled[unclipped], 2.0 * base[unclipped], rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(limits, base_limits)
    if velocity_feedforward:
        np.testing.assert_allclose(stiff._feedforward, env._feedforward)
    for bad in (0.0, -1.0, 11.0, float("nan")):
        with pytest.raises(ValueError, match="servo_gain_scale"):
            EnvConfig(servo_gain_scale=bad)


def _assert_seeds_its_wider_self(dim: int, obs: np.ndarray) -> None:
    """A policy of the first ``dim`` inputs, warm-started into all of ``obs``'s, acts as before."""
    from shared.rl.model import ActorCritic
    from shared.rl.warmstart import warm_start

    source = ActorCritic(dim, 26, (64, 64))
    target = ActorCritic(obs.shape[1], 26, (64, 64))
    warm_start(target, source)
    batch = torch.as_tensor(obs)
    with torch.no_grad():
        np.testing.assert_allclose(
            target.mean_action(batch), source.mean_action(batch[:, :dim]), atol=1e-6
        )


def test_velocity_history_appends_the_pelvis_velocities_of_past_steps_in_the_heading_frame_now():
    """With velocity_history (1, 3) the observation is the usual one plus the pelvis' linear
    and angular velocity one and three steps back, turned into Bob's heading frame of this
    step; at an episode's start (the first, and each one after a fall) every slot holds the
    start's velocities. The usual part stays a prefix, so a trained policy seeds one with it."""
    from shared.env.observation import HISTORY_DIM

    plain_config = EnvConfig()
    past_config = dataclasses.replace(plain_config, velocity_history=(1, 3))
    n = 4
    plain, past = BobVecEnv(plain_config, n, seed=6), BobVecEnv(past_config, n, seed=6)
    assert past.obs_dim == plain.obs_dim + 2 * HISTORY_DIM
    rng = np.random.default_rng(2)
    seen: list[list[np.ndarray]] = [[] for _ in range(n)]  # world velocities since each start

    def velocities(env: BobVecEnv) -> np.ndarray:
        rotation, qvel = env.sim.pelvis_rotation, env.sim.qvel
        return np.stack([qvel[:, :3], (rotation @ qvel[:, 3:6, None])[..., 0]], axis=1)

    obs_plain, obs_past = plain.reset(), past.reset()
    restarts = 0
    for _ in range(90):  # random actions: some episodes fall and start again
        np.testing.assert_array_equal(obs_past[:, : plain.obs_dim], obs_plain)
        now = velocities(past)
        yaw = quat.yaw(past.sim.qpos[:, 3:7])
        c, s = np.cos(yaw), np.sin(yaw)
        for i in range(n):
            if past.state.steps[i] == 0:
                seen[i] = []
            seen[i].append(now[i])
            for slot, k in enumerate(past.config.velocity_history):
                world = seen[i][max(len(seen[i]) - 1 - k, 0)]
                x, y, z = world.T  # rows: linear, angular
                heading = np.stack([c[i] * x + s[i] * y, c[i] * y - s[i] * x, z], axis=1)
                block = obs_past[i, plain.obs_dim + slot * HISTORY_DIM :][:HISTORY_DIM]
                np.testing.assert_allclose(block, heading.ravel(), atol=1e-5)
        actions = rng.uniform(-1.0, 1.0, (n, 26))
        obs_plain = plain.step(actions)[0]
        obs_past, _, done, trunc, _ = past.step(actions)
        restarts += int((done | trunc).sum())
    assert restarts >= 2  # the restarts' history was checked too

    _assert_seeds_its_wider_self(plain.obs_dim, obs_past)
    for bad in ((0,), (1.5,), (61,)):
        with pytest.raises(ValueError, match="velocity_history"):
            EnvConfig(velocity_history=bad)
    assert EnvConfig.from_dict(past_config.to_dict()) == past_config


def test_foot_heights_append_each_foot_bodys_lowest_sphere_above_the_floor():
    """With foot_heights the observation is the usual one plus, per foot and toes, the bottom
    of its lowest collision sphere above the floor, read here from each simulation's own
    MjData; on the walk's reference both feet take turns in the air and on the floor, and a
    policy without the block seeds one with it."""
    import mujoco

    from shared.env.observation import FOOT_DIM, FOOT_PARTS

    plain_config = EnvConfig(action_mode="residual")
    feet_config = dataclasses.replace(plain_config, foot_heights=True)
    n = 3
    plain, feet = BobVecEnv(plain_config, n, seed=8), BobVecEnv(feet_config, n, seed=8)
    assert feet.obs_dim == plain.obs_dim + FOOT_DIM
    model = feet.model
    spheres = np.flatnonzero(model.geom_group == 3)
    obs_plain, obs_feet = plain.reset(), feet.reset()
    heights = []
    for _ in range(80):  # on the reference (residual actions 0): steps, then a fall or two
        np.testing.assert_array_equal(obs_feet[:, : plain.obs_dim], obs_plain)
        for i in range(n):
            data = feet.snapshot(i)
            mujoco.mj_kinematics(model, data)
            expected = [
                min(
                    data.geom_xpos[g, 2] - model.geom_size[g, 0]
                    for g in spheres
                    if model.geom_bodyid[g] == model.body(name).id
                )
                for name in FOOT_PARTS
            ]
            np.testing.assert_allclose(obs_feet[i, plain.obs_dim :], expected, atol=1e-6)
        heights.append(obs_feet[:, plain.obs_dim :])
        actions = np.zeros((n, 26))
        obs_plain = plain.step(actions)[0]
        obs_feet = feet.step(actions)[0]
    heights = np.array(heights)  # [step, env, part]
    left, right = heights[..., 0], heights[..., 2]
    assert ((left > 0.03) & (right < 0.01)).any() and ((right > 0.03) & (left < 0.01)).any()

    _assert_seeds_its_wider_self(plain.obs_dim, obs_feet)
    assert EnvConfig.from_dict(feet_config.to_dict()) == feet_config


def test_future_frames_append_the_reference_ahead_and_leave_the_rest_as_it_was():
    """With future frames the observation is the usual one plus, per frame, the reference k
    steps ahead against Bob; with none, the same trajectory as before (a prefix, so a trained
    policy seeds a future-frame one)."""
    from shared.env.observation import FUTURE_DIM, observation_dim

    plain_config = EnvConfig(motions=("run",))
    ahead_config = dataclasses.replace(plain_config, future_frames=(1, 5))
    plain, ahead = BobVecEnv(plain_config, 3, seed=4), BobVecEnv(ahead_config, 3, seed=4)
    assert ahead.obs_dim == plain.obs_dim + 2 * FUTURE_DIM == observation_dim(False, 1, 2)
    actions = np.random.default_rng(0).uniform(-0.2, 0.2, (10, 3, 26))
    obs_plain, obs_ahead = plain.reset(), ahead.reset()
    for step in range(10):
        np.testing.assert_array_equal(obs_ahead[:, : plain.obs_dim], obs_plain)
        dt = ahead.config.control_dt
        times = ahead.state.start_time + ahead.state.steps * dt
        for slot, k in enumerate(ahead.config.future_frames):
            ref = ahead.references[0].at(times + k * dt)[0]
            block = obs_ahead[:, plain.obs_dim + slot * FUTURE_DIM :][:, :FUTURE_DIM]
            np.testing.assert_allclose(block[:, 6:], ref[:, 7 + ahead.table.driven], atol=1e-6)
            np.testing.assert_allclose(block[:, 2], ref[:, 2], atol=1e-6)
            bob = ahead.sim.qpos
            yaw = quat.yaw(bob[:, 3:7])  # the offset in Bob's heading frame: world turned by -yaw
            dx, dy = (ref[:, 0] - bob[:, 0]), (ref[:, 1] - bob[:, 1])
            c, s = np.cos(yaw), np.sin(yaw)
            np.testing.assert_allclose(block[:, 0], c * dx + s * dy, atol=1e-5)
            np.testing.assert_allclose(block[:, 1], -s * dx + c * dy, atol=1e-5)
            relative = quat.to_rotvec(quat.conj_mul(ref[:, 3:7], bob[:, 3:7]))
            np.testing.assert_allclose(block[:, 3:6], relative, atol=1e-5)
        obs_plain, *_ = plain.step(actions[step])
        obs_ahead, *_ = ahead.step(actions[step])
    with pytest.raises(ValueError, match="future_frames"):
        EnvConfig(future_frames=(0,))
    assert EnvConfig.from_dict(ahead_config.to_dict()) == ahead_config
