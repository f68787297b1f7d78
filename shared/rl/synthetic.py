"""Random valid trajectory chunks: the learner benchmark's load and the tests' fixture.

Any sizes: the caller names the steps, environments, observation and action sizes.
"""

from __future__ import annotations

import numpy as np

from shared.chunk import TrajectoryChunk


def synthetic_chunk(
    rng: np.random.Generator,
    steps: int,
    num_envs: int,
    obs_dim: int,
    act_dim: int,
    end_prob: float = 1 / 200,
) -> TrajectoryChunk:
    """Return a random valid chunk; each step terminates, and is truncated, with end_prob.

    Actions are drawn from N(0, sigma^2), sigma = exp(-1), and logp is their exact log-density.
    """
    z = rng.standard_normal((steps, num_envs, act_dim), np.float32)
    truncated = rng.random((steps, num_envs)) < end_prob
    return TrajectoryChunk(
        obs=rng.standard_normal((steps + 1, num_envs, obs_dim), np.float32),
        actions=np.exp(-1.0, dtype=np.float32) * z,
        # log N(a; 0, sigma) = sum_i -z_i^2 / 2 - log sigma - log sqrt(2 pi)
        logp=(-0.5 * z**2 + 1.0 - 0.5 * np.log(2 * np.pi)).sum(-1, dtype=np.float32),
        rewards=rng.random((steps, num_envs), np.float32),
        terminated=rng.random((steps, num_envs)) < end_prob,
        truncated=truncated,
        terminal_obs=rng.standard_normal((int(truncated.sum()), obs_dim), np.float32),
    )
