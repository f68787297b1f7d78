"""The imitation environment: Bob following a retargeted clip in MuJoCo (gymnasium API)."""

import gymnasium as gym

from shared.env.config import EnvConfig
from shared.env.vec_env import BobVecEnv

if "BobMimic-v0" not in gym.registry:
    gym.register(id="BobMimic-v0", entry_point="shared.env.gym_env:BobMimicEnv")

__all__ = ["BobVecEnv", "EnvConfig"]
