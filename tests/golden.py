"""Recorded trajectories that refactors must reproduce: the same seed gives the same numbers.

`python -m tests.golden` records them (only when a change of behaviour is meant, and said so in
its commit); `tests/test_golden.py` replays them. Each case is an environment configuration, a
seed and a fixed action sequence; what is kept is every step's observation, reward, termination
and reward terms, so a refactor that moves a single float shows.

The environment cases are recorded and replayed in a process whose numpy leaves its AVX-512
code paths off and which retargets its clips itself (NUMPY_BASELINE): those paths round some
float64 results apart from the AVX2 ones in the last bit, which a start near a contact turns
into another trajectory, so without it the record would hold on one CPU and not on the next
(the run case did, session 33).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
import torch

from shared.env.config import EnvConfig
from shared.env.vec_env import BobVecEnv
from shared.recipes import RECIPES, replace_fields
from shared.rl.chunk import ChunkBuilder
from shared.rl.config import PPOConfig
from shared.rl.inference import NumpyPolicy
from shared.rl.model import ActorCritic
from shared.rl.ppo import PPO
from shared.rl.storage import RolloutStorage

FILE = Path(__file__).parent / "data" / "golden_trajectories.npz"
NUMPY_BASELINE = {
    "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR",
    "BOBMIMIC_CACHE": "off",
}
"""The environment of a process that records or replays the cases: numpy's dispatch above AVX2
off (numpy reads it as it loads; features a CPU lacks are ignored), so that the cases' floats
are the same on every x86-64 CPU with AVX2, and no cached retargeted clip (one cached by another
process, with the AVX-512 paths on, differs in its last bits too)."""
STEPS = 90  # 1.5 s: long enough for falls, resets, pushes and a look-ahead refill
NUM_ENVS = 4

CASES: dict[str, dict] = {
    "paper-walk": {},
    "strong-walk": {"recipe": "strong"},
    "dynamic-run": {"recipe": "dynamic", "env": {"motions": ("run",)}},
    "skills": {"recipe": "dynamic", "env": {"motions": ("walk", "run", "jump")}},
    "commands": {"recipe": "dynamic", "env": {"commands": {"enabled": True}}},
    "curriculum": {"mass_scale_at": {30: 0.5, 60: 0.8}},  # the curriculum's updates mid-run
    "perturbed": {
        "recipe": "strong",
        "env": {
            "perturbations": {
                "push_force": 300.0,
                "push_interval_seconds": 0.3,
                "observation_noise": 0.01,
            },
            "reward": {"end_effector_weight": 0.1, "true_com": True},
        },
    },
}


def case_config(name: str) -> EnvConfig:
    """Return the environment configuration of one case."""
    case = CASES[name]
    env = EnvConfig()
    if "recipe" in case:
        env, _ = RECIPES[case["recipe"]].apply(env, PPOConfig())
    return replace_fields(env, case.get("env", {}))  # "mass_scale_at" is applied by run_case


def run_case(name: str) -> dict[str, np.ndarray]:
    """Step one case with its fixed actions and return what every step gave."""
    env = BobVecEnv(case_config(name), num_envs=NUM_ENVS, seed=11)
    actions = np.random.default_rng(5).uniform(-0.3, 0.3, (STEPS, NUM_ENVS, env.act_dim))
    obs = [env.reset()]
    out: dict[str, list] = {"reward": [], "terminated": [], "truncated": []}
    terms: dict[str, list] = {}
    scales = CASES[name].get("mass_scale_at", {})
    for step, a in enumerate(actions):
        if step in scales:
            env.set_mass_scale(scales[step])
        o, r, term, trunc, info = env.step(a)
        obs.append(o)
        out["reward"].append(r)
        out["terminated"].append(term)
        out["truncated"].append(trunc)
        for key, value in info.items():
            if isinstance(value, np.ndarray) and value.shape[:1] == (NUM_ENVS,):
                terms.setdefault(key, []).append(value)
    arrays = {key: np.asarray(v) for key, v in out.items()}
    arrays["obs"] = np.asarray(obs)
    arrays.update({f"info.{key}": np.asarray(v) for key, v in terms.items()})
    return arrays


def run_learning(name: str = "strong-walk", chunks: int = 3, steps: int = 32) -> dict:
    """Act with a seeded policy, store its chunks, run two PPO updates; return what they gave."""
    torch.set_num_threads(1)  # as every service runs; sums over two threads round differently
    torch.manual_seed(3)
    config = case_config(name)
    _, ppo_config = RECIPES["strong"].apply(config, PPOConfig(minibatch_size=64, epochs=2))
    env = BobVecEnv(config, num_envs=NUM_ENVS, seed=11)
    model = ActorCritic.from_config(env.obs_dim, env.act_dim, ppo_config)
    ppo = PPO(model, ppo_config, seed=4)
    storage = RolloutStorage(chunks * steps * NUM_ENVS, env.obs_dim, env.act_dim)
    builder = ChunkBuilder(steps, NUM_ENVS, env.obs_dim, env.act_dim)
    obs, stats = env.reset(), []
    for _ in range(2):
        policy = NumpyPolicy(model, seed=6)
        for _ in range(chunks):
            for _ in range(steps):
                action, logp = policy.act(obs)
                next_obs, reward, terminated, truncated, info = env.step(action)
                builder.add(obs, action, logp, reward, terminated, truncated, info.get("final_obs"))
                obs = next_obs
            storage.add_chunk(builder.build(obs))
        stats.append(ppo.learn(storage))
    names = sorted(k for k in stats[0] if isinstance(stats[0][k], float))
    return {
        **{f"stats.{name}": np.array([s[name] for s in stats]) for name in names},
        "parameters": np.concatenate([p.detach().double().ravel() for p in model.parameters()]),
        "normalizer": model.normalizer.mean.double().numpy().copy(),
    }


def case_arrays() -> dict[str, np.ndarray]:
    """Return every environment case's arrays, keyed CASE/KEY (as FILE holds them)."""
    return {f"{name}/{key}": value for name in CASES for key, value in run_case(name).items()}


def record() -> None:
    """Write every case's trajectory, and the learning case, to FILE."""
    flat = case_arrays()
    flat.update({f"learning/{key}": value for key, value in run_learning().items()})
    FILE.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(FILE, **flat)
    print(f"recorded {len(CASES)} cases, {len(flat)} arrays, to {FILE}")


if __name__ == "__main__":
    if any(os.environ.get(k) != v for k, v in NUMPY_BASELINE.items()):
        env = {**os.environ, **NUMPY_BASELINE}  # numpy reads it as it loads: start again
        os.execve(sys.executable, [sys.executable, "-m", "tests.golden"], env)
    record()
