"""The value scale (PopArt): standardised critic targets, V preserved as the statistics move,
through serialisation and warm starts, and PPO learning a real task with it."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from shared.rl.config import PPOConfig
from shared.rl.model import ActorCritic, ValueScale
from shared.rl.ppo import PPO
from shared.rl.serialize import model_from_bytes, read_model_metadata, weights_to_bytes
from shared.rl.warmstart import warm_start

OBS, ACT = 5, 3
SCALED = PPOConfig(
    hidden_sizes=(16, 16), minibatch_size=32, epochs=2, device="cpu", value_norm_rate=0.1
)


def make_model(config=SCALED, seed=0):
    torch.manual_seed(seed)
    model = ActorCritic.from_config(OBS, ACT, config)
    model.normalizer.update(1.0 + 2.0 * torch.randn(256, OBS))
    return model


def far_batch(n=96, seed=0, mean=1000.0, std=100.0):
    """A batch whose returns lie far from the critic's initial outputs."""
    g = torch.Generator().manual_seed(seed)
    returns = mean + std * torch.randn(n, generator=g)
    return {
        "obs": torch.randn(n, OBS, generator=g),
        "actions": torch.randn(n, ACT, generator=g) * 0.4,
        "logp": torch.randn(n, generator=g) * 0.1 - 2.0,
        "values": returns + 10.0 * torch.randn(n, generator=g),
        "advantages": torch.randn(n, generator=g),
        "returns": returns,
    }


def test_the_first_batch_sets_the_statistics_and_later_ones_move_them_by_the_rate():
    scale = ValueScale()
    x = torch.tensor([0.5, -1.0, 3.0])
    assert torch.equal(scale.restore(x), x)  # the identity before any batch
    first = torch.tensor([10.0, 20.0, 30.0])
    scale.update(first, rate=0.1)
    assert scale.mean.item() == pytest.approx(20.0)
    assert scale.std.item() == pytest.approx(first.std(unbiased=False).item())
    scale.update(torch.tensor([40.0, 40.0]), rate=0.1)  # weight max(0.1, 1/2)
    assert scale.mean.item() == pytest.approx(30.0)
    for batches in range(3, 20):  # weights 1/3 ... 1/10, then the rate
        before = scale.mean.item()
        scale.update(torch.tensor([100.0]), rate=0.1)
        weight = max(0.1, 1.0 / batches)
        assert scale.mean.item() == pytest.approx(before + weight * (100.0 - before), rel=1e-12)
    assert torch.allclose(scale.standardise(scale.restore(x.double())), x.double())


def test_moving_the_scale_keeps_every_value():
    model = make_model()
    obs = 1.0 + 2.0 * torch.randn(64, OBS)
    with torch.no_grad():
        before = model.value(obs)
        model.update_value_scale(torch.tensor([500.0, 450.0, 560.0, 520.0]), rate=0.1)
        after = model.value(obs)
        raw = model.critic(model.normalizer(obs)).squeeze(-1)
    assert model.value_scale.mean.item() == pytest.approx(507.5)
    # float32 outputs restored around a mean of 500: equal to a few of its ulps (6e-5)
    assert torch.allclose(after, before, atol=1e-3, rtol=0.0)
    assert torch.allclose(raw, (after - 507.5) / model.value_scale.std.float(), atol=1e-4)


def test_the_critic_is_fitted_to_standardised_targets():
    batch = far_batch()
    scaled = PPO(make_model(), replace(SCALED, epochs=1)).update(dict(batch))
    plain_config = replace(SCALED, epochs=1, value_norm_rate=0.0)
    plain = PPO(make_model(plain_config), plain_config).update(dict(batch))
    # V is preserved, so the two losses differ by the scale's variance, 100^2 (the later
    # minibatches of the epoch a little more, as each critic has learnt in its own units)
    assert plain["value_loss"] > 1e5
    assert 0.5e4 < plain["value_loss"] / scaled["value_loss"] < 2e4


def test_ppo_refuses_a_rate_without_a_scale():
    with pytest.raises(ValueError, match="value scale"):
        PPO(make_model(replace(SCALED, value_norm_rate=0.0)), SCALED)
    with pytest.raises(ValueError, match="value_norm_rate"):
        PPOConfig(value_norm_rate=1.5)


def test_weights_carry_the_scale_and_older_ones_have_none():
    model = make_model()
    PPO(model, SCALED).update(far_batch())
    copy, _ = model_from_bytes(weights_to_bytes(model, 7))
    obs = torch.randn(16, OBS)
    assert copy.value_scale is not None
    assert torch.equal(copy.value_scale.mean, model.value_scale.mean)
    assert torch.allclose(copy.value(obs), model.value(obs))
    older = {
        "format": "bobmimic.actor_critic",
        "format_version": 1,
        "obs_dim": OBS,
        "act_dim": ACT,
        "hidden_sizes": [16, 16],
        "activation": "relu",
        "obs_clip": 10.0,
    }
    assert read_model_metadata(older)["value_scale"] is False


@pytest.mark.parametrize("direction", ["into_scaled", "out_of_scaled"])
def test_a_warm_start_keeps_the_value_whichever_side_has_the_scale(direction):
    scaled = make_model(seed=1)
    PPO(scaled, SCALED).update(far_batch())
    plain = make_model(replace(SCALED, value_norm_rate=0.0), seed=2)
    source, target = (plain, scaled) if direction == "into_scaled" else (scaled, plain)
    target = ActorCritic.from_config(
        OBS, ACT, replace(SCALED, value_norm_rate=0.1 if target is scaled else 0.0)
    )
    warm_start(target, source)
    obs = 1.0 + 2.0 * torch.randn(64, OBS)
    with torch.no_grad():
        assert torch.allclose(target.value(obs), source.value(obs), rtol=1e-5, atol=1e-4)
        assert torch.equal(target.mean_action(obs), source.mean_action(obs))


@pytest.mark.slow
def test_learns_pendulum_with_the_value_scale():
    from tests.test_rl_ppo import PENDULUM, THRESHOLD, train_pendulum

    returns = train_pendulum(0, replace(PENDULUM, value_norm_rate=0.1), lag=0)
    assert np.mean(returns) > THRESHOLD, f"mean return {np.mean(returns):.0f}"
