"""The physics and env parts: raw ``mj_step`` against the batched environment's step."""

from __future__ import annotations

import time

import mujoco
import numpy as np

from shared.env.config import EnvConfig
from shared.env.vec_env import BobVecEnv


def tracking_actions(env: BobVecEnv, rng: np.random.Generator, noise: float) -> np.ndarray:
    """Return actions aiming at the reference pose plus noise: a mid-training policy's load."""
    base = env.reference_actions()
    return base + rng.normal(0.0, noise, base.shape)


def _time_env(env: BobVecEnv, steps: int, rng: np.random.Generator) -> tuple[float, float]:
    """Return (wall seconds, seconds inside mj_step) of ``steps`` batched control steps."""
    actions = [tracking_actions(env, rng, 0.2) for _ in range(steps)]  # drawn outside the timer
    env.physics_seconds = 0.0
    start = time.perf_counter()
    for a in actions:
        env.step(a)
    return time.perf_counter() - start, env.physics_seconds


def _time_physics(env: BobVecEnv, steps: int) -> float:
    """Return seconds for as many free-running ``mj_step`` calls from the same states."""
    model, substeps = env.model, env.substeps
    datas = [env.snapshot(i) for i in range(env.num_envs)]
    start = time.perf_counter()
    for _ in range(steps):
        for data in datas:
            mujoco.mj_step(model, data, substeps)
    return time.perf_counter() - start


def bench_env(batch_sizes=(1, 8, 32), seconds: float = 3.0, rounds: int = 3) -> dict:
    """Measure control steps/s of the environment at each batch size against physics.

    Two physics figures, both from the same run: the time the environment's own steps spent
    inside ``mj_step`` (the same contacts, solver iterations and cache state: the figure the
    environment's overhead is judged against), and free-running ``mj_step`` from copies of the
    states it left (no policy driving Bob, fewer contacts: faster, the raw rate of the model).
    Rounds alternate on the same machine load; the median round is reported. The environment
    runs as the actors run it, without the evaluation-only diagnostics.
    """
    rng = np.random.default_rng(0)
    results = {}
    for n in batch_sizes:
        env = BobVecEnv(EnvConfig(), n, seed=0, diagnostics=False)  # as the actors run it
        env.reset()
        steps = max(10, int(seconds * 3000 / n / rounds))
        env_rates, physics_rates, free_rates = [], [], []
        for _ in range(rounds):
            wall, physics = _time_env(env, steps, rng)
            env_rates.append(n * steps / wall)
            physics_rates.append(n * steps / physics)
            free_rates.append(n * steps / _time_physics(env, steps))
            env.reset()
        env_rate = float(np.median(env_rates))
        physics_rate, free_rate = float(np.median(physics_rates)), float(np.median(free_rates))
        results[f"env_steps_per_s_n{n}"] = env_rate
        results[f"physics_control_steps_per_s_n{n}"] = physics_rate
        results[f"env_to_physics_ratio_n{n}"] = env_rate / physics_rate
        results[f"free_physics_control_steps_per_s_n{n}"] = free_rate
        results[f"env_to_free_physics_ratio_n{n}"] = env_rate / free_rate
    first = results[f"free_physics_control_steps_per_s_n{batch_sizes[0]}"]
    results["mj_step_per_s"] = first * env.substeps
    results["substeps"] = env.substeps
    return results
