"""Trajectory chunks: what an actor records, the wire carries and the learner stores.

`TrajectoryChunk`'s fields are the one declaration of a chunk: each carries its dtype and its
shape in named dimensions, and `check_chunk` derives every rule from them (the wire schema's
``traj_chunk`` check calls it on receipt). Dimensions: T steps, B environments, D = obs_dim,
A = act_dim, K = truncated.sum(); every one of them but K is at least 1. numpy only (no torch),
so that the wire layer can import it: `shared.rl.chunk.ChunkBuilder` records chunks,
`shared.rl.storage` stores them.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np


class ChunkError(ValueError):
    """A trajectory chunk is malformed; cause is the wire's rejection cause for it."""

    def __init__(self, cause: str, detail: str) -> None:
        super().__init__(detail)
        self.cause = cause


@dataclass(frozen=True)
class ArraySpec:
    """The declared dtype and named dimensions of one chunk field (e.g. "T+1" is T + 1 rows)."""

    dtype: np.dtype
    dims: tuple[str, ...]


def _array(dtype: type, *dims: str) -> Any:
    """Declare a chunk field: a numpy array of dtype with the named dimensions."""
    return field(metadata={"spec": ArraySpec(np.dtype(dtype), dims)})


@dataclass(frozen=True)
class TrajectoryChunk:
    """T consecutive steps of B auto-resetting environments under one behaviour policy."""

    obs: np.ndarray = _array(np.float32, "T+1", "B", "D")
    """obs[t] is what the policy saw at step t; obs[T] is the observation after the last step
    (the bootstrap state). When an episode ends at step t the environment resets at once, so
    obs[t+1] is the first observation of the next episode."""
    actions: np.ndarray = _array(np.float32, "T", "B", "A")
    """The unclipped Gaussian samples."""
    logp: np.ndarray = _array(np.float32, "T", "B")
    """Behaviour-policy log-probabilities of `actions`."""
    rewards: np.ndarray = _array(np.float32, "T", "B")
    """Reward of each step."""
    terminated: np.ndarray = _array(np.bool_, "T", "B")
    """The episode ended in a terminal state (no bootstrap)."""
    truncated: np.ndarray = _array(np.bool_, "T", "B")
    """The episode was cut (time limit): bootstrap from terminal_obs."""
    terminal_obs: np.ndarray = _array(np.float32, "K", "D")
    """The final observation of each truncated step, in row-major (t, b) order, i.e. the order
    of np.nonzero(truncated)."""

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

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, Any]) -> TrajectoryChunk:
        """Return the chunk of the fields in arrays (other keys ignored), without copies: the
        decoded arrays are read-only views of the message, and storage copies them once."""
        return cls(**{f.name: np.asarray(arrays[f.name]) for f in fields(cls)})


CHUNK_FIELDS: tuple[str, ...] = tuple(f.name for f in fields(TrajectoryChunk))
"""The chunk's field names, in declaration order."""


def check_chunk(
    arrays: Mapping[str, Any], obs_dim: int | None = None, act_dim: int | None = None
) -> None:
    """Raise ChunkError unless arrays hold every chunk field as declared, all values finite.

    obs_dim and act_dim, where given, are the sizes D and A the receiver expects.
    """
    sizes = {name: n for name, n in (("D", obs_dim), ("A", act_dim)) if n is not None}
    for f in fields(TrajectoryChunk):
        spec: ArraySpec = f.metadata["spec"]
        if f.name not in arrays:
            raise ChunkError("field", f"{f.name}: missing")
        value = arrays[f.name]
        if not isinstance(value, np.ndarray):
            got = type(value).__name__
            raise ChunkError("field", f"{f.name}: expected a numpy array, got {got}")
        if value.dtype != spec.dtype:
            raise ChunkError("dtype", f"{f.name}: dtype {value.dtype}, expected {spec.dtype}")
        if "K" in spec.dims:  # K is no free size: truncated (declared before) counts it
            sizes["K"] = int(np.count_nonzero(arrays["truncated"]))
        if value.ndim != len(spec.dims) or not _fits(value.shape, spec.dims, sizes):
            expected = tuple(_size(dim, sizes) for dim in spec.dims)
            raise ChunkError("shape", f"{f.name}: shape {value.shape}, expected {expected}")
        if value.dtype.kind == "f" and not np.isfinite(value).all():
            raise ChunkError("nonfinite", f"{f.name}: contains NaN or infinite values")


def _fits(shape: tuple[int, ...], dims: tuple[str, ...], sizes: dict[str, int]) -> bool:
    """Return whether shape matches dims, binding the dimensions not yet in sizes."""
    for n, dim in zip(shape, dims, strict=True):
        name, _, plus = dim.partition("+")
        size = n - int(plus or 0)
        if name not in sizes:
            if size < 1:
                return False
            sizes[name] = size
        elif sizes[name] != size:
            return False
    return True


def _size(dim: str, sizes: dict[str, int]) -> int | str:
    """Return a dimension's expected size where it is known, else its name."""
    name, _, plus = dim.partition("+")
    return sizes[name] + int(plus or 0) if name in sizes else dim
