"""Trajectory chunks: what an actor records and the learner stores."""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

_FLOAT_FIELDS = ("obs", "actions", "logp", "rewards", "terminal_obs")


class ChunkError(ValueError):
    """A trajectory chunk is malformed; the message names the field and the problem."""


@dataclass(frozen=True)
class TrajectoryChunk:
    """T consecutive steps of B auto-resetting environments under one behaviour policy.

    Fields, all numpy arrays (D = obs_dim, A = act_dim, K = truncated.sum()):

    - obs          float32 [T+1, B, D]: obs[t] is what the policy saw at step t; obs[T] is the
      observation after the last step (the bootstrap state). When an episode ends at step t the
      environment resets at once, so obs[t+1] is the first observation of the next episode.
    - actions      float32 [T, B, A]: the unclipped Gaussian samples.
    - logp         float32 [T, B]: behaviour-policy log-probabilities of `actions`.
    - rewards      float32 [T, B].
    - terminated   bool    [T, B]: the episode ended in a terminal state (no bootstrap).
    - truncated    bool    [T, B]: the episode was cut (time limit): bootstrap from terminal_obs.
    - terminal_obs float32 [K, D]: the final observation of each truncated step, in row-major
      (t, b) order, i.e. the order of np.nonzero(truncated).
    """

    obs: np.ndarray
    actions: np.ndarray
    logp: np.ndarray
    rewards: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    terminal_obs: np.ndarray

    @property
    def steps(self) -> int:
        """Return T, the number of time steps."""
        return self.actions.shape[0]

    @property
    def num_envs(self) -> int:
        """Return B, the number of environments."""
        return self.actions.shape[1]

    @property
    def num_transitions(self) -> int:
        """Return T * B."""
        return self.steps * self.num_envs

    def as_dict(self) -> dict[str, np.ndarray]:
        """Return the fields by name (no copies), e.g. to put them on the wire."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def validate(self, obs_dim: int, act_dim: int) -> None:
        """Raise ChunkError unless every field has the documented type, dtype, shape and values."""
        for name, value in self.as_dict().items():
            if not isinstance(value, np.ndarray):
                raise ChunkError(f"{name}: expected a numpy array, got {type(value).__name__}")
            expected = np.float32 if name in _FLOAT_FIELDS else np.bool_
            if value.dtype != expected:
                raise ChunkError(f"{name}: dtype {value.dtype}, expected {np.dtype(expected)}")
        if self.obs.ndim != 3 or self.obs.shape[0] < 2 or self.obs.shape[1] < 1:
            raise ChunkError(f"obs: shape {self.obs.shape}, expected [T+1, B, {obs_dim}], T >= 1")
        t, b = self.obs.shape[0] - 1, self.obs.shape[1]
        k = int(self.truncated.sum()) if self.truncated.shape == (t, b) else -1
        expected_shapes = {
            "obs": (t + 1, b, obs_dim),
            "actions": (t, b, act_dim),
            "logp": (t, b),
            "rewards": (t, b),
            "terminated": (t, b),
            "truncated": (t, b),
            "terminal_obs": (k, obs_dim),
        }
        for name, shape in expected_shapes.items():
            if getattr(self, name).shape != shape:
                raise ChunkError(f"{name}: shape {getattr(self, name).shape}, expected {shape}")
        for name in _FLOAT_FIELDS:
            if not np.isfinite(getattr(self, name)).all():
                raise ChunkError(f"{name}: contains NaN or infinite values")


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
