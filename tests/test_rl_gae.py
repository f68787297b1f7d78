"""GAE: hand-computed cases, termination, truncation, and a plain-loop reference."""

import pytest
import torch

from shared.rl.gae import compute_gae

GAMMA, LAM = 0.9, 0.8  # gamma * lambda = 0.72
REWARDS = [1.0, 2.0, 3.0]
VALUES = [0.5, 1.0, 1.5]
NEXT_VALUES = [1.0, 1.5, 2.0]  # V(s_1), V(s_2) and the bootstrap V(s_3)


def column(values, dtype=torch.float32):
    """Return a [T, 1] tensor."""
    return torch.tensor(values, dtype=dtype).unsqueeze(1)


def gae(terminated=(0, 0, 0), truncated=(0, 0, 0), next_values=NEXT_VALUES):
    """Run compute_gae on the 3-step, one-env case; return (advantages, returns) as lists."""
    adv, ret = compute_gae(
        column(REWARDS),
        column(VALUES),
        column(next_values),
        column(terminated, torch.bool),
        column(truncated, torch.bool),
        GAMMA,
        LAM,
    )
    return adv.squeeze(1).tolist(), ret.squeeze(1).tolist()


def test_three_steps_without_episode_end():
    # delta_0 = 1 + 0.9 * 1.0 - 0.5 = 1.4
    # delta_1 = 2 + 0.9 * 1.5 - 1.0 = 2.35
    # delta_2 = 3 + 0.9 * 2.0 - 1.5 = 3.3     (bootstraps from next_values[-1] = 2.0)
    # A_2 = 3.3
    # A_1 = 2.35 + 0.72 * 3.3   = 4.726
    # A_0 = 1.4  + 0.72 * 4.726 = 4.80272
    adv, ret = gae()
    assert adv == pytest.approx([4.80272, 4.726, 3.3])
    # R_t = A_t + V_t
    assert ret == pytest.approx([5.30272, 5.726, 4.8])


def test_termination_cuts_bootstrap_and_recursion():
    # terminated at t = 1: delta_1 = 2 + 0 - 1.0 = 1.0, and A_1 ignores A_2
    # A_2 = 3.3 (a new episode), A_1 = 1.0, A_0 = 1.4 + 0.72 * 1.0 = 2.12
    adv, _ = gae(terminated=(0, 1, 0))
    assert adv == pytest.approx([2.12, 1.0, 3.3])


def test_truncation_bootstraps_from_final_observation_value():
    # truncated at t = 1 with V(final obs) = 4.0 in next_values[1]:
    # delta_1 = 2 + 0.9 * 4.0 - 1.0 = 4.6, the recursion is cut: A_1 = 4.6
    # A_0 = 1.4 + 0.72 * 4.6 = 4.712
    adv, _ = gae(truncated=(0, 1, 0), next_values=[1.0, 4.0, 2.0])
    assert adv == pytest.approx([4.712, 4.6, 3.3])


def test_truncated_last_step_bootstraps_from_next_values():
    # truncated at t = 2: delta_2 = 3 + 0.9 * 2.0 - 1.5 = 3.3, the same as a plain chunk end
    assert gae(truncated=(0, 0, 1))[0] == pytest.approx(gae()[0])


def test_termination_wins_over_truncation():
    assert gae(terminated=(0, 1, 0), truncated=(0, 1, 0)) == gae(terminated=(0, 1, 0))


def reference_gae(rewards, values, next_values, terminated, truncated, gamma, lam):
    """Compute GAE one environment and one step at a time with Python floats."""
    steps, envs = len(rewards), len(rewards[0])
    adv = [[0.0] * envs for _ in range(steps)]
    for b in range(envs):
        running = 0.0
        for t in reversed(range(steps)):
            bootstrap = 0.0 if terminated[t][b] else next_values[t][b]
            delta = rewards[t][b] + gamma * bootstrap - values[t][b]
            if terminated[t][b] or truncated[t][b]:
                running = 0.0
            running = delta + gamma * lam * running
            adv[t][b] = running
    ret = [[adv[t][b] + values[t][b] for b in range(envs)] for t in range(steps)]
    return adv, ret


def test_matches_plain_loop_on_random_data():
    g = torch.Generator().manual_seed(0)
    shape = (17, 5)
    rewards, values, next_values = (
        torch.randn(shape, generator=g, dtype=torch.float64) for _ in "abc"
    )
    terminated = torch.rand(shape, generator=g) < 0.15
    truncated = torch.rand(shape, generator=g) < 0.15
    adv, ret = compute_gae(rewards, values, next_values, terminated, truncated, 0.95, 0.9)
    args = (t.tolist() for t in (rewards, values, next_values, terminated, truncated))
    ref_adv, ref_ret = reference_gae(*args, 0.95, 0.9)
    assert torch.allclose(adv, torch.tensor(ref_adv, dtype=torch.float64), atol=1e-12)
    assert torch.allclose(ret, torch.tensor(ref_ret, dtype=torch.float64), atol=1e-12)


def test_inputs_are_not_modified():
    rewards, values, next_values = torch.ones(4, 2), torch.zeros(4, 2), torch.ones(4, 2)
    done = torch.zeros(4, 2, dtype=torch.bool)
    compute_gae(rewards, values, next_values, done, done, 0.9, 0.9)
    assert torch.equal(values, torch.zeros(4, 2)) and torch.equal(rewards, torch.ones(4, 2))
