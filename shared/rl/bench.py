"""Learner and policy throughput on synthetic data, for `bobmimic bench`."""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import replace

import numpy as np
import torch

from shared.rl.chunk import TrajectoryChunk
from shared.rl.config import PPOConfig
from shared.rl.model import ActorCritic
from shared.rl.ppo import PPO
from shared.rl.storage import RolloutStorage

OBS_DIM = 106
"""Bob's observation size: 100 state features plus phase features."""
ACT_DIM = 26
"""Bob's driven joints."""


def bench_learner(
    threads: int | None = None,
    seconds: float = 8.0,
    batch_size: int = 16384,
    config: PPOConfig | None = None,
) -> dict[str, float]:
    """Measure samples/s that PPO.learn consumes (normaliser, critic, GAE, all epochs).

    threads=None uses every core. The KL guard is off so that every update runs all epochs.
    """
    config = replace(config or PPOConfig(device="cpu"), target_kl=None)
    with _torch_threads(threads or os.cpu_count() or 1):
        ppo = PPO(ActorCritic.from_config(OBS_DIM, ACT_DIM, config), config)
        rng = np.random.default_rng(0)
        chunks = [synthetic_chunk(rng, 64, 16) for _ in range(max(1, batch_size // (64 * 16)))]
        samples = sum(chunk.num_transitions for chunk in chunks)
        storage = RolloutStorage(samples, OBS_DIM, ACT_DIM)

        def one_update() -> None:
            for chunk in chunks:
                storage.add_chunk(chunk)
            ppo.learn(storage)

        updates, elapsed = _repeat(one_update, seconds)
        used_threads = torch.get_num_threads()
    return {
        "threads": float(used_threads),
        "samples_per_s": updates * samples / elapsed,
        "seconds_per_update": elapsed / updates,
        "updates": float(updates),
        "batch_size": float(samples),
        "epochs": float(config.epochs),
        "minibatch_size": float(config.minibatch_size),
    }


def bench_policy_forward(
    batch_sizes: tuple[int, ...] = (1, 8, 64), seconds: float = 1.0, threads: int = 1
) -> dict[str, float]:
    """Measure ActorCritic.act samples/s (sampled action, log-prob, value) per batch size."""
    with _torch_threads(threads):
        model = ActorCritic.from_config(OBS_DIM, ACT_DIM, PPOConfig())
        results = {"threads": float(threads)}
        for b in batch_sizes:
            obs = torch.randn(b, OBS_DIM)
            calls, elapsed = _repeat(lambda obs=obs: model.act(obs), seconds)
            results[f"batch_{b}_samples_per_s"] = calls * b / elapsed
    return results


def bench_all(seconds: float = 8.0) -> dict[str, float]:
    """Bench the learner at 1 thread and at all cores, then the policy (about 2.4 x seconds)."""
    one, every = bench_learner(1, seconds), bench_learner(None, seconds)
    return {
        **{f"learner_1_thread_{k}": v for k, v in one.items()},
        **{f"learner_all_threads_{k}": v for k, v in every.items()},
        "learner_thread_speedup": every["samples_per_s"] / one["samples_per_s"],
        **{f"policy_{k}": v for k, v in bench_policy_forward(seconds=seconds / 8).items()},
    }


def synthetic_chunk(
    rng: np.random.Generator,
    steps: int = 64,
    num_envs: int = 16,
    obs_dim: int = OBS_DIM,
    act_dim: int = ACT_DIM,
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


def _repeat(fn: Callable[[], object], seconds: float) -> tuple[int, float]:
    """Call fn at least once and until `seconds` have passed; return (calls, elapsed seconds)."""
    calls, start = 0, time.perf_counter()
    while calls == 0 or time.perf_counter() - start < seconds:
        fn()
        calls += 1
    return calls, time.perf_counter() - start


@contextmanager
def _torch_threads(threads: int) -> Iterator[None]:
    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(previous)
