"""Record trajectory chunks (`shared.chunk.TrajectoryChunk`) step by step, as an actor does."""

from __future__ import annotations

import numpy as np

from shared.chunk import TrajectoryChunk


class ChunkBuilder:
    """Record B environments step by step into a TrajectoryChunk of a fixed number of steps."""

    def __init__(self, steps: int, num_envs: int, obs_dim: int, act_dim: int) -> None:
        self.steps = steps
        self._obs = np.zeros((steps + 1, num_envs, obs_dim), np.float32)
        self._actions = np.zeros((steps, num_envs, act_dim), np.float32)
        self._logp = np.zeros((steps, num_envs), np.float32)
        self._rewards = np.zeros((steps, num_envs), np.float32)
        self._terminated = np.zeros((steps, num_envs), np.bool_)
        self._truncated = np.zeros((steps, num_envs), np.bool_)
        self._terminal_obs: list[np.ndarray] = []
        self._t = 0

    @property
    def full(self) -> bool:
        """Return whether all `steps` steps are recorded."""
        return self._t == self.steps

    def add(
        self,
        obs: np.ndarray,
        actions: np.ndarray,
        logp: np.ndarray,
        rewards: np.ndarray,
        terminated: np.ndarray,
        truncated: np.ndarray,
        final_obs: np.ndarray | None = None,
    ) -> None:
        """Record one step: obs [B, D] seen, actions taken, and their outcome.

        final_obs [B, D] is the last observation of the episodes that ended at this step (only its
        rows where truncated are read); it is required when any env is truncated.
        """
        if self.full:
            raise BufferError(f"ChunkBuilder is full ({self.steps} steps): call build() first")
        t = self._t
        self._obs[t] = obs
        self._actions[t] = actions
        self._logp[t] = logp
        self._rewards[t] = rewards
        self._terminated[t] = terminated
        self._truncated[t] = truncated
        if self._truncated[t].any():
            if final_obs is None:
                raise ValueError("final_obs is required at a step where an episode is truncated")
            self._terminal_obs.append(np.asarray(final_obs, np.float32)[self._truncated[t]])
        self._t += 1

    def build(self, next_obs: np.ndarray) -> TrajectoryChunk:
        """Return the chunk, with next_obs [B, D] (seen after the last step) as obs[T]; reset."""
        if not self.full:
            raise BufferError(f"ChunkBuilder has {self._t} of {self.steps} steps")
        self._obs[self.steps] = next_obs
        terminal = self._terminal_obs or [np.zeros((0, self._obs.shape[2]), np.float32)]
        chunk = TrajectoryChunk(
            obs=self._obs.copy(),
            actions=self._actions.copy(),
            logp=self._logp.copy(),
            rewards=self._rewards.copy(),
            terminated=self._terminated.copy(),
            truncated=self._truncated.copy(),
            terminal_obs=np.concatenate(terminal),
        )
        self._terminal_obs = []
        self._t = 0
        return chunk
