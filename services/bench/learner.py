"""The learner part: samples/s of PPO on synthetic chunks, and of the policy's forward pass.

The networks have the sizes of the learner's default run (`policy_dims`).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import replace

import numpy as np
import torch

from shared.env.config import EnvConfig
from shared.env.observation import observation_dim
from shared.rl.config import PPOConfig
from shared.rl.model import ActorCritic
from shared.rl.ppo import PPO
from shared.rl.storage import RolloutStorage
from shared.rl.synthetic import synthetic_chunk
from shared.robot.constants import NUM_DRIVEN


def policy_dims(env: EnvConfig | None = None) -> tuple[int, int]:
    """Return (observation size, action size) of the policy an env config trains."""
    env = env or EnvConfig()
    return observation_dim(env.commands.enabled, len(env.motions)), NUM_DRIVEN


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
    obs_dim, act_dim = policy_dims()
    with _torch_threads(threads or os.cpu_count() or 1):
        ppo = PPO(ActorCritic.from_config(obs_dim, act_dim, config), config)
        rng = np.random.default_rng(0)
        chunks = [
            synthetic_chunk(rng, 64, 16, obs_dim, act_dim)
            for _ in range(max(1, batch_size // (64 * 16)))
        ]
        samples = sum(chunk.num_transitions for chunk in chunks)
        storage = RolloutStorage(samples, obs_dim, act_dim)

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
    obs_dim, act_dim = policy_dims()
    with _torch_threads(threads):
        model = ActorCritic.from_config(obs_dim, act_dim, PPOConfig())
        results = {"threads": float(threads)}
        for b in batch_sizes:
            obs = torch.randn(b, obs_dim)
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
