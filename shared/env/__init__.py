"""The imitation environment: Bob following a retargeted clip in MuJoCo (gymnasium API).

It owns, one module per part (mjlab's shape: `BobVecEnv.step()` calls the parts in turn):

- ``vec_env``: `BobVecEnv`, the batch of environments: physics, buffers, reset and step;
- ``reference``: the clips' reference trajectories in each episode's command frame, the phase,
  and the look-ahead blocks that sample them;
- ``rewards``: the term formulas, the reward table (`REWARD_TERMS`: each term by name with its
  `RewardConfig` weight and scale; how to add one is in its docstring), the tracking errors;
- ``termination``: falls, a clip's end, the time limit;
- ``events``: perturbations, pushes on the pelvis and observation noise;
- ``observation``: the observation's layout; ``state``: the batch containers the parts read;
- ``config``: `EnvConfig` and its sub-configs; ``gym_env``: the gymnasium face, ``BobMimic-v0``.

It imports `shared.robot` and `shared.motion`, never Zenoh, `shared.rl`, `shared.wire` or
`services`.
"""

import gymnasium as gym

from shared.env.config import EnvConfig
from shared.env.vec_env import BobVecEnv

if "BobMimic-v0" not in gym.registry:
    gym.register(id="BobMimic-v0", entry_point="shared.env.gym_env:BobMimicEnv")

__all__ = ["BobVecEnv", "EnvConfig"]
