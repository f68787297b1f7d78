"""Generalised advantage estimation as a pure function."""

from __future__ import annotations

import torch
from torch import Tensor


def compute_gae(
    rewards: Tensor,
    values: Tensor,
    next_values: Tensor,
    terminated: Tensor,
    truncated: Tensor,
    gamma: float,
    lam: float,
) -> tuple[Tensor, Tensor]:
    """Return (advantages, returns), each [T, B], from time-major [T, B] inputs.

    values[t] = V(s_t). next_values[t] = V(s_{t+1}) of the same episode: at a truncated step it is
    V(final observation), and next_values[T-1] is the explicit bootstrap value of the chunk's last
    state. terminated[t] cuts the bootstrap (the next value counts as 0); terminated or truncated
    both cut the recursion, so advantages never cross an episode boundary.
    """
    not_terminal = (~terminated.bool()).to(values.dtype)
    not_done = (~(terminated.bool() | truncated.bool())).to(values.dtype)
    # delta_t = r_t + gamma * (1 - term_t) * V(s_{t+1}) - V(s_t)
    deltas = rewards + gamma * not_terminal * next_values - values
    advantages = torch.zeros_like(values)
    running = torch.zeros_like(values[0])
    for t in reversed(range(values.shape[0])):
        # A_t = delta_t + gamma * lambda * (1 - done_t) * A_{t+1}, with A_T = 0
        running = deltas[t] + gamma * lam * not_done[t] * running
        advantages[t] = running
    return advantages, advantages + values
