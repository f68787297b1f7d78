"""A trained policy seeds one whose observation appends inputs (commands, skill one-hot)."""

import dataclasses
import gc

import pytest
import torch

from services.learner.service import LearnerConfig, LearnerService
from shared.env.config import CommandConfig
from shared.env.observation import COMMAND_DIM
from shared.env.vec_env import BobVecEnv
from shared.policy import load_policy
from shared.rl.config import PPOConfig
from shared.rl.model import ActorCritic
from shared.rl.warmstart import WarmStartError, warm_start
from shared.wire.bus import InProcBus


def _trained(obs_dim: int) -> ActorCritic:
    torch.manual_seed(0)
    model = ActorCritic(obs_dim, 4, (16, 16), init_log_std=-2.0)
    model.normalizer.update(3.0 + 2.0 * torch.randn(256, obs_dim))
    return model


def test_the_seeded_policy_acts_as_its_source_whatever_the_new_inputs():
    source = _trained(6)
    target = ActorCritic(9, 4, (16, 16))
    warm_start(target, source)
    obs = 3.0 + 2.0 * torch.randn(32, 6)
    extra = torch.randn(32, 3)  # commands, one-hot: anything
    wide = torch.cat([obs, extra], dim=1)
    assert torch.allclose(target.mean_action(wide), source.mean_action(obs), atol=1e-6)
    assert torch.allclose(target.value(wide), source.value(obs), atol=1e-6)
    assert torch.equal(target.log_std, source.log_std)
    assert torch.equal(target.normalizer.mean[6:], torch.zeros(3, dtype=torch.float64))
    assert torch.equal(target.normalizer.var[6:], torch.ones(3, dtype=torch.float64))
    # the new inputs' columns start at zero but are trainable, and gradients reach them
    target.mean_action(wide).sum().backward()
    assert target.actor[0].weight.grad[:, 6:].abs().sum() > 0


def test_the_new_inputs_take_their_statistics_from_the_first_batch_and_the_old_keep_theirs():
    """Each input counts its own samples: after one batch the appended inputs' mean and variance
    are that batch's (a foot height of a few centimetres is standardised at once), while the
    source's inputs move by the batch's weight against its 256 samples. Under one shared count
    the new inputs would still sit near mean 0, variance 1."""
    source = _trained(6)
    target = ActorCritic(9, 4, (16, 16))
    warm_start(target, source)
    assert target.normalizer.count.tolist() == [256.0] * 6 + [0.0] * 3
    torch.manual_seed(1)
    batch = torch.cat([3.0 + 2.0 * torch.randn(64, 6), 0.05 + 0.01 * torch.randn(64, 3)], 1)
    target.normalizer.update(batch)
    new = batch[:, 6:].double()
    assert torch.allclose(target.normalizer.mean[6:], new.mean(0), atol=1e-12)
    assert torch.allclose(target.normalizer.var[6:], new.var(0, unbiased=False), atol=1e-12)
    merged = _trained(6).normalizer  # the source's own, merged with the batch's old inputs
    merged.update(batch[:, :6])
    assert torch.allclose(target.normalizer.mean[:6], merged.mean, atol=1e-12)
    assert torch.allclose(target.normalizer.var[:6], merged.var, atol=1e-12)
    assert target.normalizer.count.tolist() == [320.0] * 6 + [64.0] * 3


def test_a_blob_with_one_count_for_all_inputs_loads_as_that_count_on_each():
    """Checkpoints before per-input counts hold a single count; they load, and a negative one is
    still refused."""
    from shared.rl.serialize import WeightsError, check_state

    model = _trained(6)
    state = model.state_dict()
    state["normalizer.count"] = torch.tensor(256.0, dtype=torch.float64)
    again = ActorCritic(6, 4, (16, 16), init_log_std=-2.0)
    check_state(again, state)
    again.load_state_dict(state)
    assert again.normalizer.count.tolist() == [256.0] * 6
    assert torch.equal(again.normalizer.mean, model.normalizer.mean)
    state["normalizer.count"] = torch.tensor(-1.0, dtype=torch.float64)
    with pytest.raises(WeightsError, match="negative"):
        check_state(again, state)


def test_wider_hidden_layers_start_as_the_source_and_their_new_units_learn():
    source = _trained(6)
    target = ActorCritic(9, 4, (24, 16), critic_hidden_sizes=(64, 48))
    warm_start(target, source)
    obs = 3.0 + 2.0 * torch.randn(32, 6)
    wide = torch.cat([obs, torch.randn(32, 3)], dim=1)
    assert torch.allclose(target.mean_action(wide), source.mean_action(obs), atol=1e-6)
    assert torch.allclose(target.value(wide), source.value(obs), atol=1e-6)
    # the new units are live (fresh weights into them), and the weights out of them learn
    assert target.critic[0].weight[16:].abs().sum() > 0
    target.value(wide).sum().backward()
    assert target.critic[2].weight.grad[:, 16:].abs().sum() > 0
    assert target.critic[4].weight.grad[:, 16:].abs().sum() > 0


def test_a_source_of_another_shape_is_refused():
    with pytest.raises(WarmStartError, match="hidden sizes"):
        warm_start(ActorCritic(9, 4, (8, 16)), _trained(6))  # narrower
    with pytest.raises(WarmStartError, match="critic hidden sizes"):
        warm_start(ActorCritic(9, 4, (16, 16), critic_hidden_sizes=(16, 16, 16)), _trained(6))
    with pytest.raises(WarmStartError, match="more than"):
        warm_start(ActorCritic(5, 4, (16, 16)), _trained(6))
    with pytest.raises(WarmStartError, match="actions"):
        warm_start(ActorCritic(9, 3, (16, 16)), _trained(6))


def test_a_fresh_learner_under_commands_starts_from_the_committed_walk(tmp_path):
    walk, _version, walk_env = load_policy("policies/walk")
    env = dataclasses.replace(walk_env, commands=CommandConfig(enabled=True))
    config = LearnerConfig(run="warm", run_dir=str(tmp_path), env=env, init_from="policies/walk")
    learner = LearnerService(InProcBus(), config)
    learner.start()
    assert learner.model.obs_dim == walk.obs_dim + COMMAND_DIM
    obs = BobVecEnv(env, 4, seed=1).reset()
    ours = learner.model.mean_action(torch.from_numpy(obs))
    theirs = walk.mean_action(torch.from_numpy(obs[:, : walk.obs_dim]))
    assert torch.allclose(ours, theirs, atol=1e-5)
    with torch.no_grad():
        learner.model.log_std.fill_(-1.5)  # stands for training since the seed
    learner.checkpoint()  # a restart resumes its own checkpoint, not the seed again
    del learner  # its run-directory lock goes with it
    gc.collect()
    again = LearnerService(InProcBus(), config)
    again.start()
    assert torch.all(again.model.log_std == -1.5)


def test_a_warm_start_can_widen_the_sources_noise(tmp_path):
    walk, _version, walk_env = load_policy("policies/walk")
    config = LearnerConfig(
        run="wide",
        run_dir=str(tmp_path),
        env=walk_env,
        init_from="policies/walk",
        init_from_log_std=-1.6,
    )
    learner = LearnerService(InProcBus(), config)
    learner.start()
    assert torch.all(learner.model.log_std == -1.6)
    assert not torch.allclose(walk.log_std, learner.model.log_std)  # it did change the copy
    obs = torch.from_numpy(BobVecEnv(walk_env, 4, seed=1).reset())
    assert torch.allclose(learner.model.mean_action(obs), walk.mean_action(obs), atol=1e-5)


def test_a_learner_with_a_wider_value_network_starts_from_the_walk_and_keeps_its_shape(tmp_path):
    walk, _version, walk_env = load_policy("policies/walk")  # saved before critic_hidden_sizes
    assert walk.critic_hidden_sizes == walk.hidden_sizes == (256, 256)
    ppo = PPOConfig(surrogate="decoupled", device="cpu", critic_hidden_sizes=(320, 256))
    config = LearnerConfig(
        run="critic", run_dir=str(tmp_path), env=walk_env, ppo=ppo, init_from="policies/walk"
    )
    learner = LearnerService(InProcBus(), config)
    learner.start()
    obs = torch.from_numpy(BobVecEnv(walk_env, 4, seed=1).reset())
    assert torch.allclose(learner.model.value(obs), walk.value(obs), atol=1e-4)
    assert torch.allclose(learner.model.mean_action(obs), walk.mean_action(obs), atol=1e-5)
    learner.checkpoint()
    del learner
    gc.collect()
    saved, _version, _env = load_policy(tmp_path)
    assert saved.critic_hidden_sizes == (320, 256) and saved.hidden_sizes == (256, 256)
    assert torch.allclose(saved.value(obs), walk.value(obs), atol=1e-4)
