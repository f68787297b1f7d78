"""The gymnasium face of the environment: ``gymnasium.make("BobMimic-v0", motion="walk")``."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np

from shared.env.config import CommandConfig, EnvConfig
from shared.env.vec_env import BobVecEnv


class BobMimicEnv(gym.Env):
    """One Bob imitating one or more clips; a batch of one ``BobVecEnv`` underneath."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 60}

    def __init__(
        self,
        motion: str | tuple[str, ...] = "walk",
        commands: bool = False,
        config: EnvConfig | None = None,
        render_mode: str | None = None,
    ):
        base = config or EnvConfig()
        motions = (motion,) if isinstance(motion, str) else tuple(motion)
        if config is None:
            base = dataclasses.replace(
                base, motions=motions, commands=CommandConfig(enabled=commands)
            )
        self.config = base
        self.render_mode = render_mode
        self._vec: BobVecEnv | None = None
        self._build(seed=0)
        high = np.full(self._vec.obs_dim, np.inf, dtype=np.float32)
        self.observation_space = gym.spaces.Box(-high, high, dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (self._vec.act_dim,), dtype=np.float32)
        self._renderer = None

    def _build(self, seed: int) -> None:
        """(Re)create the batch of one with a seed."""
        scale = self._vec.mass_scale if self._vec is not None else self.config.mass_scale
        self._vec = BobVecEnv(self.config, 1, seed=seed)
        self._vec.set_mass_scale(scale)

    @property
    def mass_scale(self) -> float:
        """Return the current mass scale."""
        return self._vec.mass_scale

    def set_mass_scale(self, scale: float) -> None:
        """Change the mass scale of the running simulation at once."""
        self._vec.set_mass_scale(scale)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode by random state initialisation; a seed makes it reproducible."""
        super().reset(seed=seed)
        if seed is not None:
            self._build(seed)
        obs = self._vec.reset()
        return obs[0], {"phase": float(self._vec.phase()[0]), "mass_scale": self.mass_scale}

    def step(self, action):
        """Apply one normalised action; the episode ends on a fall, a clip's end or timeout."""
        obs, reward, terminated, truncated, info = self._vec.step(np.asarray(action)[None])
        single = {k: (v[0] if isinstance(v, np.ndarray) else v) for k, v in info.items()}
        if "final_obs" in single:  # keep gymnasium's contract: the obs of the ended episode
            obs = info["final_obs"]
        return obs[0], float(reward[0]), bool(terminated[0]), bool(truncated[0]), single

    def render(self):
        """Return an RGB frame of Bob (offscreen, EGL)."""
        import mujoco

        from shared.motion.render import Camera

        if self._renderer is None:
            self._renderer = mujoco.Renderer(self._vec.model, 320, 480)
        data = self._vec.snapshot(0)
        self._renderer.update_scene(data, camera=Camera().look_at(data.xpos[1]))
        return self._renderer.render().copy()

    def close(self):
        """Release the renderer."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
