"""Fitting a policy to rescued episodes: the windows move, the anchors and the rest hold."""

import numpy as np
import pytest
import torch

from shared.rl.imitate import ImitateConfig, imitate
from shared.rl.model import ActorCritic


def _model_and_data():
    torch.manual_seed(0)
    model = ActorCritic(8, 3, hidden_sizes=(32, 32))
    rng = np.random.default_rng(0)
    obs = rng.standard_normal((400, 8)).astype(np.float32)
    obs[:100, 0] += 4.0  # the windows' states lie apart (a push under way), as in a rescue
    model.normalizer.update(torch.as_tensor(obs))
    with torch.no_grad():
        own = model.mean_action(torch.as_tensor(obs)).numpy()
    window = np.zeros(400, dtype=bool)
    window[:100] = True
    actions = own + np.where(window[:, None], 0.5, 0.0).astype(np.float32)
    return model, obs, actions, window


def test_the_windows_learn_their_corrections_and_only_the_actor_moves():
    model, obs, actions, window = _model_and_data()
    critic = [p.detach().clone() for p in model.critic.parameters()]
    log_std = model.log_std.detach().clone()
    normaliser = model.normalizer.mean.clone()
    history = imitate(model, obs, actions, window, ImitateConfig(epochs=60, learning_rate=1e-3))
    assert history[0]["window_error"] == pytest.approx(0.75, rel=1e-4)  # 3 x 0.5^2
    assert history[0]["anchor_error"] < 1e-10
    assert history[-1]["window_error"] < 0.25 * history[0]["window_error"]
    assert history[-1]["anchor_error"] < 0.05
    assert all(torch.equal(a, b) for a, b in zip(critic, model.critic.parameters(), strict=True))
    assert torch.equal(log_std, model.log_std) and torch.equal(normaliser, model.normalizer.mean)


def test_anchors_hold_the_policy_where_it_was():
    """With the anchors weighed ten times as much, the steps outside the windows keep nearer
    their old actions than with them weighed nothing."""
    errors = {}
    for weight in (0.0, 10.0):
        model, obs, actions, window = _model_and_data()
        config = ImitateConfig(epochs=60, learning_rate=1e-3, anchor_weight=weight)
        errors[weight] = imitate(model, obs, actions, window, config)[-1]["anchor_error"]
    assert errors[10.0] < 0.5 * errors[0.0]


def test_bad_rescues_are_refused():
    model, obs, actions, window = _model_and_data()
    with pytest.raises(ValueError, match="window"):
        imitate(model, obs, actions, np.zeros_like(window), ImitateConfig())
    obs[3, 2] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        imitate(model, obs, actions, window, ImitateConfig())
    with pytest.raises(ValueError):
        ImitateConfig(learning_rate=0.0)
