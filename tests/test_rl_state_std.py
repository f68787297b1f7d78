"""A policy whose exploration noise depends on the state (`ppo.state_std`)."""

import gc
import json
import math
from dataclasses import replace

import numpy as np
import pytest
import safetensors.torch
import torch

from services.learner.service import LearnerConfig, LearnerService
from shared.env.vec_env import BobVecEnv
from shared.policy import load_policy
from shared.rl.config import PPOConfig
from shared.rl.inference import NumpyPolicy
from shared.rl.model import LOG_STD_BOUNDS, ActorCritic
from shared.rl.ppo import PPO
from shared.rl.serialize import (
    WeightsError,
    load_weights,
    model_from_bytes,
    read_safetensors,
    weights_to_bytes,
)
from shared.rl.warmstart import WarmStartError, warm_start
from shared.wire.bus import InProcBus

OBS, ACT = 5, 3
CONFIG = PPOConfig(hidden_sizes=(16, 16), minibatch_size=64, epochs=2, device="cpu", state_std=True)


def _model(seed: int = 0, state_std: bool = True) -> ActorCritic:
    torch.manual_seed(seed)
    return ActorCritic.from_config(OBS, ACT, replace(CONFIG, state_std=state_std))


def _spread(model: ActorCritic) -> ActorCritic:
    """Give the head weights that make the states' stds differ (a trained-looking head)."""
    with torch.no_grad():
        torch.nn.init.normal_(model.std_head.weight, std=0.5)
        model.std_head.bias.fill_(0.1)
    return model


def test_each_state_has_its_own_std_and_the_log_probs_are_those_of_its_normal():
    model = _spread(_model())
    obs = torch.randn(64, OBS)
    mean, log_std = model.policy(obs)
    assert log_std.shape == (64, ACT)
    assert log_std.std(0).min() > 0.01  # not one vector for all states
    low, high = LOG_STD_BOUNDS
    assert (log_std >= low).all() and (log_std <= high).all()
    action, logp, _value = model.act(obs)
    normal = torch.distributions.Normal(mean, log_std.exp())
    assert torch.allclose(logp, normal.log_prob(action).sum(-1), atol=1e-5)
    logp2, entropy, _ = model.evaluate(obs, action)
    assert torch.allclose(logp2, logp, atol=1e-6)
    assert torch.allclose(entropy, normal.entropy().sum(-1), atol=1e-5)
    assert torch.equal(mean, model.mean_action(obs))


def test_a_zero_head_acts_as_the_plain_policy():
    plain, headed = _model(seed=4, state_std=False), _model(seed=4)
    headed.load_state_dict({**plain.state_dict(), **headed.std_head.state_dict(prefix="std_head.")})
    obs, actions = torch.randn(32, OBS), torch.randn(32, ACT) * 0.4
    for ours, theirs in zip(
        headed.evaluate(obs, actions), plain.evaluate(obs, actions), strict=True
    ):
        assert torch.allclose(ours, theirs.expand_as(ours), atol=1e-6)


def test_the_std_learns_apart_from_the_mean_features():
    """The head reads the last hidden layer detached: a loss on the log std alone moves the
    head and leaves the layers the mean is made of untouched."""
    model = _spread(_model())
    model.policy(torch.randn(16, OBS))[1].sum().backward()
    assert model.std_head.weight.grad.abs().sum() > 0
    assert all(p.grad is None or not p.grad.any() for p in model.actor.parameters())


def _stds(model: ActorCritic, obs: torch.Tensor) -> torch.Tensor:
    with torch.no_grad():
        return model.policy(obs)[1].exp().mean(-1)


def test_ppo_widens_the_noise_where_wide_actions_pay_and_narrows_it_where_they_do_not():
    """States with x0 > 0 reward actions far from the mean, the others punish them: PPO with
    a state std widens the first's noise and narrows the second's."""

    def batch(model):
        obs = torch.randn(512, OBS)
        with torch.no_grad():
            actions, logp, values = model.act(obs)
            z2 = ((actions - model.mean_action(obs)) / model.policy(obs)[1].exp()).square()
        advantages = torch.sign(obs[:, 0]) * (z2.sum(-1) - ACT)
        return {
            "obs": obs,
            "actions": actions,
            "logp": logp,
            "values": values,
            "advantages": advantages,
            "returns": values,
        }

    probe = torch.randn(400, OBS)
    wide = probe[:, 0] > 0
    ppo = PPO(_model(seed=2), CONFIG, seed=3)
    for _ in range(60):
        stats = ppo.update(batch(ppo.model))
    stds = _stds(ppo.model, probe)
    start = math.exp(CONFIG.init_log_std)
    assert stds[wide].mean() > start > stds[~wide].mean()  # wider, and narrower
    assert stds[wide].mean() > 1.3 * stds[~wide].mean()
    assert stats["state_std_max"] > stats["state_std_min"]


def test_the_actors_numpy_sampler_has_the_same_stds_and_log_probs():
    model = _spread(_model())
    for layer in model.actor:
        if isinstance(layer, torch.nn.Linear):
            torch.nn.init.normal_(layer.weight, std=0.5)
    model.normalizer.update(torch.randn(200, OBS) * 2.0 + 1.0)
    obs = np.random.default_rng(0).normal(0.0, 3.0, (64, OBS)).astype(np.float32)
    policy = NumpyPolicy(model, seed=1)
    action, logp = policy.act(obs)
    with torch.no_grad():
        mean, log_std = model.policy(torch.from_numpy(obs))
        expected = model.log_prob(mean, torch.from_numpy(action), log_std)
    assert np.allclose(logp, expected.numpy(), atol=1e-3)  # float32 at stds down to 0.007
    z = (action - mean.numpy()) / np.exp(log_std.numpy())
    assert abs(z.std() - 1.0) < 0.1  # sampled at each state's own std
    assert np.allclose(policy.act(obs, deterministic=True)[0], mean.numpy(), atol=1e-5)


def test_the_head_travels_with_the_weights():
    model = _spread(_model())
    rebuilt, version = model_from_bytes(weights_to_bytes(model, 7))
    assert version == 7 and rebuilt.std_head is not None
    obs = torch.randn(8, OBS)
    assert torch.equal(rebuilt.policy(obs)[1], model.policy(obs)[1])
    plain, _ = model_from_bytes(weights_to_bytes(_model(state_std=False), 1))
    assert plain.std_head is None
    with pytest.raises(WeightsError, match="state_std"):  # into an actor's plain model
        load_weights(plain, weights_to_bytes(model, 2))


def _claiming(blob: bytes, state_std) -> bytes:
    """Return blob with its metadata's state_std replaced."""
    metadata, tensors = read_safetensors(blob)
    meta = {**json.loads(metadata["bobmimic"]), "state_std": state_std}
    return safetensors.torch.save(tensors, metadata={"bobmimic": json.dumps(meta)})


@pytest.mark.parametrize(
    ("headed", "claimed", "message"),
    [
        (True, "yes", "state_std must be true or false"),
        (True, False, "unknown"),  # a head's tensors in a blob that says it has none
        (False, True, "missing"),  # a head said, its tensors absent
    ],
)
def test_a_blob_whose_head_and_word_disagree_is_refused(headed, claimed, message):
    blob = weights_to_bytes(_spread(_model()) if headed else _model(state_std=False), 1)
    with pytest.raises(WeightsError, match=message):
        model_from_bytes(_claiming(blob, claimed))


def test_a_plain_policy_seeds_a_state_std_one_and_not_the_other_way():
    source, target = _model(seed=5, state_std=False), _model(seed=6)
    with torch.no_grad():
        source.log_std.fill_(-2.0)
    warm_start(target, source)
    obs, actions = torch.randn(16, OBS), torch.randn(16, ACT) * 0.2
    assert torch.allclose(target.evaluate(obs, actions)[0], source.evaluate(obs, actions)[0])
    with pytest.raises(WarmStartError, match="state std head"):
        warm_start(_model(state_std=False), _spread(_model()))


def test_a_learner_starts_a_state_std_policy_from_the_committed_walk_as_the_walk(tmp_path):
    walk, _version, walk_env = load_policy("policies/walk")
    ppo = PPOConfig(device="cpu", state_std=True)
    config = LearnerConfig(
        run="std", run_dir=str(tmp_path), env=walk_env, ppo=ppo, init_from="policies/walk"
    )
    learner = LearnerService(InProcBus(), config)
    learner.start()
    obs = torch.from_numpy(BobVecEnv(walk_env, 4, seed=1).reset())
    actions = walk.act(obs)[0]
    ours, theirs = learner.model.evaluate(obs, actions), walk.evaluate(obs, actions)
    assert learner.model.std_head is not None
    assert torch.allclose(ours[0], theirs[0], atol=1e-4)  # the same log-probs: the same policy
    learner.checkpoint()
    del learner  # its run-directory lock goes with it
    gc.collect()
    saved, _version, _env = load_policy(tmp_path)
    assert saved.std_head is not None
