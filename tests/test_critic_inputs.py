"""A critic that sees the push: inputs at the observation's end that the policy never reads."""

import gc
import json

import numpy as np
import pytest
import safetensors.torch
import torch

from services.learner.service import LearnerConfig, LearnerService
from shared.env.config import EnvConfig, PerturbationConfig
from shared.env.events import PushSampler, PushSchedule, start_random_pushes
from shared.env.observation import CRITIC_PUSH_DIM
from shared.env.state import EpisodeState
from shared.env.vec_env import BobVecEnv
from shared.export import OnnxPolicy, write_onnx
from shared.policy import load_policy
from shared.rl.distill import DistillError, check_teachers
from shared.rl.inference import NumpyPolicy
from shared.rl.model import ActorCritic
from shared.rl.serialize import (
    WeightsError,
    model_from_bytes,
    read_safetensors,
    weights_to_bytes,
)
from shared.rl.warmstart import WarmStartError, warm_start
from shared.wire.bus import InProcBus

PUSHED = EnvConfig(critic_sees_push=True)


def _model(obs_dim: int = 9, critic_inputs: int = 3) -> ActorCritic:
    torch.manual_seed(0)
    model = ActorCritic(obs_dim, 4, (16, 16), init_log_std=-2.0, critic_inputs=critic_inputs)
    model.normalizer.update(3.0 + 2.0 * torch.randn(256, obs_dim))
    return model


def test_the_policy_never_reads_the_critics_inputs_and_the_critic_does():
    model = _model()
    obs = 3.0 + 2.0 * torch.randn(32, 9)
    other = obs.clone()
    other[:, 6:] = torch.randn(32, 3) * 100.0  # another push under way
    assert model.actor[0].in_features == model.policy_dim == 6
    assert torch.equal(model.mean_action(obs), model.mean_action(other))
    assert torch.equal(model.mean_action(obs), model.mean_action(obs[:, :6]))  # either width
    assert not torch.allclose(model.value(obs), model.value(other))
    numpy = NumpyPolicy(model)
    expected = model.mean_action(obs).detach().numpy()
    assert np.allclose(numpy.mean_action(obs.numpy()), expected, atol=1e-5)
    assert np.allclose(numpy.mean_action(obs[:, :6].numpy()), expected, atol=1e-5)
    with pytest.raises(ValueError, match="critic_inputs"):
        ActorCritic(9, 4, critic_inputs=9)


def test_the_critics_inputs_travel_with_the_weights_and_older_blobs_have_none():
    model = _model()
    again, version = model_from_bytes(weights_to_bytes(model, 7))
    assert (again.critic_inputs, again.policy_dim, version) == (3, 6, 7)
    obs = 3.0 + 2.0 * torch.randn(8, 9)
    assert torch.equal(again.value(obs), model.value(obs))
    plain, _ = model_from_bytes(weights_to_bytes(_model(critic_inputs=0), 1))
    assert plain.critic_inputs == 0 and plain.policy_dim == 9
    walk, _version, _env = load_policy("policies/walk")  # saved before critic_inputs existed
    assert walk.critic_inputs == 0 and walk.policy_dim == walk.obs_dim


def test_a_blob_with_absurd_critic_inputs_is_refused():
    model = _model()
    header, tensors = read_safetensors(weights_to_bytes(model, 1))
    for bad in (9, -1, 2.5, "3", None):
        meta = {**json.loads(header["bobmimic"]), "critic_inputs": bad}
        forged = safetensors.torch.save(tensors, metadata={"bobmimic": json.dumps(meta)})
        with pytest.raises(WeightsError, match="critic_inputs"):
            model_from_bytes(forged)


def test_the_environment_shows_the_critic_the_push_in_bobs_heading_frame():
    plain = BobVecEnv(EnvConfig(), 2, seed=3)
    pushed = BobVecEnv(PUSHED, 2, seed=3)
    assert pushed.obs_dim == plain.obs_dim + CRITIC_PUSH_DIM
    assert np.array_equal(pushed.reset()[:, : plain.obs_dim], plain.reset())
    for env in (plain, pushed):
        env.push(np.array([1]), np.array([[300.0, -100.0]]), steps=3)
    actions = np.zeros((2, 26))
    for step in range(5):
        ours, theirs = pushed.step(actions)[0], plain.step(actions)[0]
        assert np.array_equal(ours[:, : plain.obs_dim], theirs)  # the policy's inputs: as before
        tail = ours[:, plain.obs_dim :]
        assert not tail[0].any()  # no push on environment 0
        left = max(0, 3 - (step + 1))  # steps still to apply after this one
        assert tail[1, 2] == pytest.approx(left * PUSHED.control_dt)
        if left:
            yaw = pushed.headings()[1]
            ahead = 300.0 * np.cos(yaw) - 100.0 * np.sin(yaw)
            side = -300.0 * np.sin(yaw) - 100.0 * np.cos(yaw)
            assert tail[1, :2] == pytest.approx([ahead, side], abs=1e-3)
            assert np.hypot(*tail[1, :2]) == pytest.approx(np.hypot(300.0, 100.0), rel=1e-5)
        else:
            assert not tail[1].any()  # let go: nothing left to see


def test_observation_noise_leaves_the_critics_inputs_exact():
    config = EnvConfig(
        critic_sees_push=True, perturbations=PerturbationConfig(observation_noise=0.5)
    )
    env = BobVecEnv(config, 3, seed=1)
    noisy = env.reset()
    exact = BobVecEnv(PUSHED, 3, seed=1).reset()  # the same reset, drawn before the noise
    assert np.abs(noisy[:, :-CRITIC_PUSH_DIM] - exact[:, :-CRITIC_PUSH_DIM]).mean() > 0.2
    assert np.array_equal(noisy[:, -CRITIC_PUSH_DIM:], exact[:, -CRITIC_PUSH_DIM:])
    env.push(np.array([0, 1, 2]), np.array([[200.0, 0.0]] * 3), steps=4)
    obs = env.step(np.zeros((3, 26)))[0]
    assert np.allclose(obs[:, -1], 3 * config.control_dt)  # seconds left: no noise on them


@pytest.mark.parametrize(
    "sees",
    [{"critic_sees_push": True}, {"critic_sees_push": True, "critic_sees_next_push": True}],
)
def test_a_learner_that_sees_the_push_starts_from_the_committed_walk(tmp_path, sees):
    walk, _version, walk_env = load_policy("policies/walk")
    env = walk_env.__class__.from_dict({**walk_env.to_dict(), **sees})
    config = LearnerConfig(run="critic", run_dir=str(tmp_path), env=env, init_from="policies/walk")
    learner = LearnerService(InProcBus(), config)
    learner.start()
    model = learner.model
    inputs = CRITIC_PUSH_DIM * len(sees)
    assert (model.obs_dim, model.critic_inputs) == (walk.obs_dim + inputs, inputs)
    obs = torch.from_numpy(BobVecEnv(env, 4, seed=1).reset())
    seen = obs[:, : walk.obs_dim]
    assert torch.allclose(model.mean_action(obs), walk.mean_action(seen), atol=1e-5)
    assert torch.allclose(model.value(obs), walk.value(seen), atol=1e-4)  # new columns at zero
    learner.checkpoint()
    del learner
    gc.collect()
    saved, _version, saved_env = load_policy(tmp_path)
    assert saved.critic_inputs == inputs and saved_env.critic_sees_push


def test_a_source_whose_critic_sees_more_seeds_only_its_own_layout():
    source = _model()
    with pytest.raises(WarmStartError, match="critic's alone"):
        warm_start(ActorCritic(12, 4, (16, 16)), source)  # its critic inputs would be policy's
    with pytest.raises(WarmStartError, match="policy reads"):
        warm_start(ActorCritic(9, 4, (16, 16), critic_inputs=4), _model(6, 0))
    target = ActorCritic(9, 4, (16, 16), critic_inputs=3)
    warm_start(target, source)
    obs = 3.0 + 2.0 * torch.randn(8, 9)
    assert torch.equal(target.value(obs), source.value(obs))


def test_a_teacher_whose_critic_sees_the_push_cannot_teach():
    with pytest.raises(DistillError, match="critic reads"):
        check_teachers(ActorCritic(12, 4, (16, 16)), [_model()])


def test_the_exported_policy_takes_the_policys_inputs_alone(tmp_path):
    model = ActorCritic(PUSHED.obs_dim, 26, (16, 16), critic_inputs=CRITIC_PUSH_DIM)
    path = write_onnx(model, PUSHED, 3, tmp_path / "policy.onnx")
    onnx = OnnxPolicy(path)
    assert onnx.obs_dim == int(onnx.metadata["obs_dim"]) == model.policy_dim
    obs = BobVecEnv(PUSHED, 2, seed=0).reset()
    with torch.no_grad():
        expected = model.mean_action(torch.from_numpy(obs)).numpy()
    assert np.allclose(onnx(obs), expected, atol=1e-5)  # the whole observation, tail cut off


NEXT = EnvConfig(
    critic_sees_next_push=True,
    perturbations=PerturbationConfig(
        push_force=300.0, push_force_min=200.0, push_interval_seconds=0.25
    ),
)


def test_the_critic_is_shown_each_push_before_it_comes():
    env = BobVecEnv(NEXT, 4, seed=2)
    assert env.obs_dim == BobVecEnv(EnvConfig(), 1, seed=0).obs_dim + CRITIC_PUSH_DIM
    obs, started = env.reset(), 0
    for _ in range(45):
        shown, yaw, idle = obs[:, -3:].copy(), env.headings(), env.state.push_left == 0
        obs, _reward, terminated, truncated, _info = env.step(np.zeros((4, 26)))
        went_on = ~(terminated | truncated)
        now = env.state.push_left > 0
        for i in np.flatnonzero(went_on & idle & now):  # a push started in this step
            started += 1
            assert shown[i, 2] == pytest.approx(NEXT.control_dt)  # it was one step away
            fx, fy = env.state.push_force[i]  # the world force, in the heading frame before it
            c, s = np.cos(yaw[i]), np.sin(yaw[i])
            assert shown[i, :2] == pytest.approx([c * fx + s * fy, c * fy - s * fx], abs=1e-3)
            assert 200.0 <= np.hypot(fx, fy) <= 300.0
        waiting = went_on & idle & ~now
        assert np.allclose(obs[waiting, -1], shown[waiting, 2] - NEXT.control_dt, atol=1e-6)
    assert started >= 4  # about one a quarter second on each of 4 environments


def test_pushes_drawn_ahead_come_as_often_as_pushes_drawn_step_by_step():
    config, dt, envs, steps = NEXT.perturbations, NEXT.control_dt, 64, 3000
    rates = []
    for ahead in (False, True):
        rng, state = np.random.default_rng(5), EpisodeState.zeros(envs)
        schedule, sampler = PushSchedule(envs), PushSampler(1, envs, 0.0, dt)
        schedule.draw(rng, np.arange(envs), config, dt)
        starts = idle_steps = 0
        for _ in range(steps):
            idle = state.push_left == 0
            if ahead:
                schedule.start_due(rng, state, config, dt)
            else:
                start_random_pushes(rng, state, config, dt, sampler)
            starts += int((idle & (state.push_left > 0)).sum())
            idle_steps += int(idle.sum())
            state.push_left = np.maximum(state.push_left - 1, 0)  # apply_pushes' count-down
        rates.append(starts / idle_steps)
    expected = dt / config.push_interval_seconds
    assert rates[0] == pytest.approx(expected, rel=0.05)
    assert rates[1] == pytest.approx(expected, rel=0.05)


def test_next_pushes_and_weighted_directions_do_not_mix():
    with pytest.raises(ValueError, match="push_weighting"):
        EnvConfig(critic_sees_next_push=True, perturbations=PerturbationConfig(push_weighting=0.5))
