"""The learner part: samples/s of PPO on synthetic chunks, and of the policy's forward pass.

The networks have the sizes of the learner's default run (`policy_dims`).
"""

from __future__ import annotations

import os
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import replace

import numpy as np
import torch

from services.common import ENVS_PER_ACTOR, free_port
from shared.env.config import EnvConfig
from shared.rl.config import MATMUL_BACKENDS, PPOConfig
from shared.rl.linear import Linear, backend_of, set_backend
from shared.rl.model import ActorCritic
from shared.rl.ppo import PPO
from shared.rl.storage import RolloutStorage
from shared.rl.synthetic import synthetic_chunk
from shared.robot.constants import NUM_DRIVEN


def policy_dims(env: EnvConfig | None = None) -> tuple[int, int]:
    """Return (observation size, action size) of the policy an env config trains."""
    env = env or EnvConfig()
    return env.obs_dim, NUM_DRIVEN


def bench_learner(
    threads: int | None = None,
    seconds: float = 8.0,
    batch_size: int = 16384,
    config: PPOConfig | None = None,
) -> dict[str, float | str]:
    """Measure samples/s that PPO.learn consumes (normaliser, critic, GAE, all epochs), and
    name whose kernels multiplied its matrices (``matmul``: shared/rl/linear.py).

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
        "matmul": backend_of(ppo.model),
    }


UPDATE_SIZES = (8192, 32768, 131072)
"""Update sizes of the device part: the default batch, and 4 and 16 times it."""


def bench_update_sizes(
    device: str = "cuda",
    sizes: tuple[int, ...] = UPDATE_SIZES,
    seconds: float = 4.0,
    minibatches: int = 8,
) -> dict[str, float]:
    """Measure PPO samples/s on ``device`` per update size (5 epochs of ``minibatches``
    minibatches each, as the default 8,192 / 1,024): how a GPU learner scales with the batch.

    Refuses a cuda device that this machine lacks, with the reason.
    """
    from shared.rl.device import resolve_device

    try:
        resolve_device(device)
    except ValueError as error:
        raise SystemExit(f"bobmimic bench device: {error}") from None
    results = {}
    for size in sizes:
        config = PPOConfig(device=device, minibatch_size=max(1, size // minibatches))
        figures = bench_learner(1, seconds, batch_size=size, config=config)
        results[f"{device}_samples_per_s_{size}"] = figures["samples_per_s"]
    return results


def bench_products(rows: int = 1024, width: int = 256, seconds: float = 1.0) -> dict[str, float]:
    """Measure GFLOP/s of one hidden layer's product on one core, a minibatch's ``rows`` by
    ``width`` x ``width`` (the learner's shape), on each backend of `shared.rl.linear`."""
    torch.manual_seed(0)
    layer, x = Linear(width, width), torch.randn(rows, width)
    flops = 2.0 * rows * width * width
    results = {}
    with _torch_threads(1), torch.no_grad():
        for name in MATMUL_BACKENDS:
            set_backend(layer, name)
            calls, elapsed = _repeat(lambda: layer(x), seconds)
            results[f"product_gflops_{name}"] = calls * flops / elapsed / 1e9
    return results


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


def bench_ingest(
    seconds: float = 3.0, steps: int = 64, envs: int = ENVS_PER_ACTOR
) -> dict[str, float]:
    """Measure the learner's ingest on one thread: transitions/s through `LearnerService.consume`
    (decode, schema, bounds, epoch and lag checks, storage) of encoded chunks of the actor's
    default size, the storage emptied whenever it fills (as an update would).

    The learner runs on a real Zenoh session and router (its subscriptions need one); the
    chunks are handed to ``consume`` directly, so the figure leaves out only the transport.
    """
    # the services register their Prometheus metrics on import: only when this part runs
    from services.learner.service import LearnerConfig, LearnerService
    from shared.wire.bus import ZenohBus, start_router
    from shared.wire.messages import encode

    obs_dim, act_dim = policy_dims()
    rng = np.random.default_rng(0)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with (
        start_router([endpoint]),
        ZenohBus(connect=[endpoint]) as bus,
        tempfile.TemporaryDirectory() as tmp,
    ):
        learner = LearnerService(bus, LearnerConfig(run="bench", run_dir=tmp, resume=False))
        identity = {"actor_id": "bench", "policy_version": 0, "policy_epoch": learner.epoch}
        chunks = [synthetic_chunk(rng, steps, envs, obs_dim, act_dim) for _ in range(8)]
        encoded = [encode("traj_chunk", {**chunk.as_dict(), **identity}) for chunk in chunks]

        def consume_all() -> None:
            for data in encoded:
                if not learner.consume(data):
                    raise RuntimeError("the ingest benchmark's chunk was dropped")
                if learner.storage.free < steps * envs:
                    learner.storage.clear()

        with _torch_threads(1):
            calls, elapsed = _repeat(consume_all, seconds)
    transitions = calls * len(encoded) * steps * envs
    return {
        "steps_per_s": transitions / elapsed,
        "chunk_bytes": float(len(encoded[0])),
        "chunk_steps": float(steps * envs),
    }


def bench_all(seconds: float = 8.0) -> dict[str, float | str]:
    """Bench the learner at 1 thread and at all cores (5 epochs), at 1 thread on ATen's matrix
    products instead of oneDNN's (`shared.rl.linear`), one layer's product on each, with 1 epoch
    and with minibatches of 4,096, its ingest, then the policy (about 4.5 x seconds)."""
    one, every = bench_learner(1, seconds), bench_learner(None, seconds)
    # the products every update ran on until session 38
    aten = bench_learner(1, seconds / 2, config=PPOConfig(device="cpu", matmul="aten"))
    # an update the KL guard stops after its first epoch (at 0.02 and std 0.1 it stopped nearly
    # all of them; the strong and dynamic recipes' 0.05 leaves about two)
    first_epoch = bench_learner(1, seconds / 2, config=PPOConfig(device="cpu", epochs=1))
    # a cheaper update at 5 epochs: 4 times the minibatch, a quarter of the optimiser steps
    large = bench_learner(1, seconds / 2, config=PPOConfig(device="cpu", minibatch_size=4096))
    return {
        **{f"learner_1_thread_{k}": v for k, v in one.items()},
        **{f"learner_all_threads_{k}": v for k, v in every.items()},
        "learner_thread_speedup": every["samples_per_s"] / one["samples_per_s"],
        "learner_1_thread_aten_samples_per_s": aten["samples_per_s"],
        "learner_to_aten_ratio": one["samples_per_s"] / aten["samples_per_s"],
        **{f"learner_{k}": v for k, v in bench_products(seconds=seconds / 8).items()},
        "learner_1_thread_1_epoch_samples_per_s": first_epoch["samples_per_s"],
        "learner_1_thread_minibatch_4096_samples_per_s": large["samples_per_s"],
        **{f"ingest_{k}": v for k, v in bench_ingest(seconds=seconds / 2).items()},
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
