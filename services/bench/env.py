"""The physics and env parts: raw ``mj_step`` against the batched environment's step, and the
environment's one batch call per control step against the loop over one MjData each it
replaced (session 27)."""

from __future__ import annotations

import copy
import functools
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


def _put_back(env: BobVecEnv, states: list[mujoco.MjData]) -> list[mujoco.MjData]:
    """Put the environment's simulations back to ``states`` (MjData snapshots with the first
    half of their next step done, as the environment keeps them) and return copies of them for
    the loop to step."""
    integration = mujoco.mjtState.mjSTATE_INTEGRATION  # the batch's state rows
    for i, state in enumerate(states):
        mujoco.mj_getState(env.model, state, env.batch.state[i], integration)
    env.batch.forward(stage=mujoco.mjtStage.mjSTAGE_VEL)
    return [copy.copy(state) for state in states]


def bench_batch(num_envs: int = 32, steps: int = 120, rounds: int = 8) -> dict:
    """Time the environment's physics step (`BobVecEnv._simulate`: one `mujoco.batch` call and
    the copies into its buffers) against the per-environment loop it replaced (`mj_step2`,
    `mj_step`, `mj_step1` and six row copies per MjData), on the same states and controls (a
    tracking policy's, recorded from the environment), alternating in one process; return
    microseconds per env step of each and their ratio (median of the rounds' ratios). Raise
    RuntimeError if the two do not step alike."""
    env = BobVecEnv(EnvConfig(), num_envs, seed=0, diagnostics=False)
    rng = np.random.default_rng(0)
    env.reset()
    for _ in range(30):
        env.step(tracking_actions(env, rng, 0.2))
    snapshots = [env.snapshot(i) for i in range(num_envs)]
    controls = []
    for _ in range(steps):
        env.step(tracking_actions(env, rng, 0.2))
        controls.append(env.batch.ctrl.copy())
    model, n = env.model, num_envs
    buffers = (np.zeros((n, model.nq)), np.zeros((n, model.nv)), np.zeros((n, model.nbody, 3)))
    buffers += (np.zeros((n, model.nbody, 4)), np.zeros((n, 9)), np.zeros((n, model.ngeom)))

    def loop(datas: list[mujoco.MjData]) -> None:
        views = [
            (d.ctrl, d.qpos, d.qvel, d.xpos, d.xquat, d.xmat[1], d.geom_xpos[:, 2]) for d in datas
        ]
        for ctrl in controls:
            for i, (data, view) in enumerate(zip(datas, views, strict=True)):
                view[0][:] = ctrl[i]
                mujoco.mj_step2(model, data)
                mujoco.mj_step(model, data, env.substeps - 1)
                mujoco.mj_step1(model, data)
                for buffer, field in zip(buffers, view[1:], strict=True):
                    buffer[i] = field

    def batched() -> None:
        for ctrl in controls:
            env._simulate(ctrl)  # the controls are the servo targets it writes

    times: dict[str, list[float]] = {"loop": [], "batch": []}
    for r in range(rounds):
        datas = _put_back(env, snapshots)
        runs = [("loop", functools.partial(loop, datas)), ("batch", batched)]
        for name, run in runs if r % 2 == 0 else runs[::-1]:
            start = time.perf_counter()
            run()
            times[name].append(1e6 * (time.perf_counter() - start) / (steps * n))
        if not np.array_equal(env.sim.qpos, np.stack([d.qpos for d in datas])):
            raise RuntimeError("the batch and the loop went apart: they must step alike")
    loop_us, batch_us = np.array(times["loop"]), np.array(times["batch"])
    return {
        f"env_loop_physics_us_n{n}": float(np.median(loop_us)),
        f"env_batch_physics_us_n{n}": float(np.median(batch_us)),
        f"env_batch_to_loop_ratio_n{n}": float(np.median(batch_us / loop_us)),
    }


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
