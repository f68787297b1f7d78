"""The actors' numpy sampler against the torch model it copies."""

import numpy as np
import pytest
import torch

from shared.env import BobVecEnv
from shared.rl.inference import NumpyPolicy
from shared.rl.model import ActorCritic


@pytest.mark.parametrize("activation", ["relu", "tanh", "elu"])
def test_numpy_policy_matches_the_torch_model(activation):
    torch.manual_seed(0)
    model = ActorCritic(12, 5, (32, 16), activation, init_log_std=-0.5)
    for layer in model.actor:  # a trained-looking network, not the near-zero output init
        if isinstance(layer, torch.nn.Linear):
            torch.nn.init.normal_(layer.weight, std=0.5)
    model.normalizer.update(torch.randn(200, 12) * 3.0 + 1.0)
    obs = np.random.default_rng(0).normal(0.0, 4.0, (64, 12)).astype(np.float32)
    policy = NumpyPolicy(model, seed=1)
    with torch.no_grad():
        expected = model.mean_action(torch.from_numpy(obs)).numpy()
    assert np.allclose(policy.mean_action(obs), expected, atol=1e-5)
    action, logp = policy.act(obs)
    assert action.dtype == np.float32 and logp.dtype == np.float32
    with torch.no_grad():
        torch_logp = model.log_prob(torch.from_numpy(expected), torch.from_numpy(action))
    assert np.allclose(logp, torch_logp.numpy(), atol=1e-4)
    assert not np.allclose(action, expected)  # sampled, not the mean
    deterministic, _ = policy.act(obs, deterministic=True)
    assert np.array_equal(deterministic, policy.mean_action(obs))


def test_load_follows_new_weights():
    model = ActorCritic(6, 2, (8,))
    policy = NumpyPolicy(model, seed=0)
    obs = np.ones((3, 6), dtype=np.float32)
    before = policy.mean_action(obs)
    with torch.no_grad():
        model.actor[-1].bias += 1.0
        model.log_std -= 1.0
    policy.load(model)
    assert np.allclose(policy.mean_action(obs), before + 1.0, atol=1e-6)
    assert np.allclose(policy.std_action, np.exp(model.log_std.detach().numpy()))


def _noise_series(policy: NumpyPolicy, steps: int, fresh=None) -> np.ndarray:
    """Return the sampled noise (a - mu) / sigma of ``steps`` steps [steps, rows, act_dim]."""
    obs = np.zeros((200, 6), dtype=np.float32)
    mean = policy.mean_action(obs)
    return np.stack(
        [(policy.act(obs, fresh=fresh)[0] - mean) / policy.std_action for _ in range(steps)]
    )


def test_correlated_noise_is_standard_normal_at_each_step_and_lasts():
    """AR(1) noise of rho 0.9: unit variance per step, lag-one correlation 0.9, restarted on
    fresh rows; the log-probability is the policy's own; rho 0 is the independent sampler,
    draw for draw."""
    torch.manual_seed(0)
    model = ActorCritic(6, 3, (8,), init_log_std=-1.0)
    noise = _noise_series(NumpyPolicy(model, seed=0, correlation=0.9), 60)
    assert abs(noise.var() - 1.0) < 0.05
    lag = np.mean(noise[1:] * noise[:-1]) / np.mean(noise * noise)
    assert abs(lag - 0.9) < 0.03
    restarted = _noise_series(
        NumpyPolicy(model, seed=0, correlation=0.9), 60, fresh=np.ones(200, dtype=bool)
    )
    assert abs(np.mean(restarted[1:] * restarted[:-1])) < 0.03  # every row fresh: independent
    independent = _noise_series(NumpyPolicy(model, seed=0), 5)
    draws = np.random.default_rng(0)
    expected = np.stack([draws.standard_normal((200, 3), np.float32) for _ in range(5)])
    assert np.allclose(independent, expected, atol=1e-5)
    policy = NumpyPolicy(model, seed=0, correlation=0.9)
    obs = np.zeros((4, 6), dtype=np.float32)
    for _ in range(3):
        action, logp = policy.act(obs)
    with torch.no_grad():
        mean = model.mean_action(torch.from_numpy(obs))
        assert np.allclose(logp, model.log_prob(mean, torch.from_numpy(action)).numpy(), atol=1e-4)
    with pytest.raises(ValueError, match="correlation"):
        NumpyPolicy(model, correlation=1.0)


def test_an_actor_restarts_its_correlated_noise_with_each_episode():
    """The actor hands the policy the rows whose episodes just began: their noise restarts
    (an independent draw), the other rows' carries on."""
    from services.actor.service import ActorConfig, ActorService
    from shared.rl.chunk import ChunkBuilder
    from shared.wire.bus import InProcBus, InProcHub
    from tests.test_evaluator_service import ENV, RUN, serve_learner

    hub = InProcHub()
    env = BobVecEnv(ENV, 1, 0)
    serve_learner(InProcBus(hub), (env.obs_dim, env.act_dim))
    config = ActorConfig(run=RUN, envs=8, seed=0, curriculum_wait_s=0.1, noise_correlation=0.9)
    actor = ActorService(InProcBus(hub), config, "a")
    actor.start()
    builder = ChunkBuilder(300, 8, env.obs_dim, env.act_dim)
    obs, pairs = actor.env.reset(), {True: [], False: []}
    for _ in range(300):
        before, fresh = actor.policy._noise, actor._fresh
        obs = actor._step(builder, obs)
        if before is not None and fresh is not None:
            for began in (True, False):
                rows = fresh == began
                pairs[began].append(np.stack([before[rows], actor.policy._noise[rows]]))
    began, went_on = (np.concatenate(pairs[k], axis=1).reshape(2, -1) for k in (True, False))
    assert began.shape[1] > 500  # the fresh policy's episodes end within a second
    assert abs(np.corrcoef(began)[0, 1]) < 0.15 and np.corrcoef(went_on)[0, 1] > 0.85


@pytest.mark.parametrize(
    ("served", "own", "used"),
    [
        ({}, None, 0.0),
        ({"noise_correlation": 0.5}, None, 0.5),
        ({"noise_correlation": 0.5}, 0.0, 0.0),
    ],
)
def test_an_actor_takes_the_runs_noise_correlation_unless_given_its_own(served, own, used):
    """The learner serves its ppo.noise_correlation in the run config; an actor started
    without one of its own (compose's, up's) explores with it, one given its own keeps that."""
    from services.actor.service import ActorConfig, ActorService
    from shared.wire.bus import InProcBus, InProcHub
    from tests.test_evaluator_service import ENV, RUN, serve_learner

    hub = InProcHub()
    env = BobVecEnv(ENV, 1, 0)
    serve_learner(InProcBus(hub), (env.obs_dim, env.act_dim), **served)
    config = ActorConfig(run=RUN, envs=2, seed=0, curriculum_wait_s=0.1, noise_correlation=own)
    actor = ActorService(InProcBus(hub), config, "a")
    actor.start()
    assert actor.policy.correlation == used


def test_the_learner_serves_its_noise_correlation_to_the_actors(tmp_path):
    """What the learner's run config carries is its PPO config's correlation."""
    from services.learner.service import LearnerConfig, LearnerService
    from shared.rl.config import PPOConfig
    from shared.wire import keys
    from shared.wire.bus import InProcBus, InProcHub
    from shared.wire.messages import validate
    from tests.test_evaluator_service import ENV, RUN

    hub = InProcHub()
    ppo = PPOConfig(noise_correlation=0.5)
    config = LearnerConfig(run=RUN, run_dir=str(tmp_path), env=ENV, ppo=ppo)
    LearnerService(InProcBus(hub), config).start()
    (answer,) = InProcBus(hub).get(keys.config(RUN))
    assert validate("run_config", answer).payload["noise_correlation"] == 0.5
    with pytest.raises(ValueError, match="noise_correlation"):
        PPOConfig(noise_correlation=1.0)


def _threads_after_a_matrix_product(prelude: str) -> int:
    """Return the threads of a fresh interpreter after ``prelude`` and one numpy product."""
    import os
    import subprocess
    import sys

    code = (
        f"{prelude}; import os, numpy; numpy.ones((400, 400)) @ numpy.ones((400, 400)); "
        "print(len(os.listdir('/proc/self/task')))"
    )
    env = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS")}
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    return int(done.stdout)


def test_bobmimic_processes_run_numpy_on_one_thread():
    """A process that imports the services (every `bobmimic` command does, before numpy) keeps
    numpy's BLAS on its own thread: spare BLAS threads busy-wait against MuJoCo on its core."""
    import os

    if (os.cpu_count() or 1) < 2:
        pytest.skip("one core: OpenBLAS starts no threads either way")
    assert _threads_after_a_matrix_product("import sys") > 1  # the default, for contrast
    assert _threads_after_a_matrix_product("import services.cli") == 1
