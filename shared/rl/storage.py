"""Bounded rollout storage of trajectory chunks, and minibatch iteration."""

from __future__ import annotations

from collections.abc import Callable, Iterator

import torch
from torch import Tensor

from shared.chunk import TrajectoryChunk
from shared.rl.gae import compute_gae

Batch = dict[str, Tensor]
"""Flat training batch, N transitions: obs [N, D] (raw), actions [N, A], logp [N] (behaviour),
values [N], advantages [N], returns [N]."""


class StorageFullError(RuntimeError):
    """A chunk does not fit in the storage's remaining capacity."""


def iterate_minibatches(
    batch: Batch, batch_size: int, generator: torch.Generator | None = None
) -> Iterator[Batch]:
    """Yield every transition of batch exactly once, in random order, batch_size at a time."""
    n = next(iter(batch.values())).shape[0]
    order = torch.randperm(n, generator=generator)
    for indices in order.split(batch_size):
        yield {key: value[indices.to(value.device)] for key, value in batch.items()}


class RolloutStorage:
    """Hold up to `capacity` transitions as the chunks they arrived in, until a batch is built.

    Values are not stored with the chunks: `compute_batch` evaluates the current critic on them,
    so the advantages of stale chunks use the learner's newest value function.
    """

    def __init__(self, capacity: int, obs_dim: int, act_dim: int) -> None:
        self.capacity = capacity
        self.obs_dim = obs_dim
        self.act_dim = act_dim
        self._chunks: list[dict[str, Tensor]] = []
        self._size = 0
        self.batch: Batch | None = None

    def __len__(self) -> int:
        """Return the number of stored transitions."""
        return self._size

    @property
    def free(self) -> int:
        """Return how many more transitions fit."""
        return self.capacity - self._size

    def add_chunk(self, chunk: TrajectoryChunk) -> None:
        """Store a chunk (checked on receipt, `check_chunk`); raise StorageFullError if full."""
        if chunk.num_transitions > self.free:
            raise StorageFullError(
                f"chunk of {chunk.num_transitions} transitions does not fit: "
                f"{self._size}/{self.capacity} used; train and clear() first"
            )
        self._chunks.append({k: torch.tensor(v) for k, v in chunk.as_dict().items()})  # copies
        self._size += chunk.num_transitions
        self.batch = None

    def clear(self) -> None:
        """Drop every chunk and the computed batch."""
        self._chunks = []
        self._size = 0
        self.batch = None

    def observations(self) -> Tensor:
        """Return the raw observations the policy acted on, [N, obs_dim] (for the normaliser)."""
        return torch.cat([c["obs"][:-1].reshape(-1, self.obs_dim) for c in self._chunks])

    @torch.no_grad()
    def compute_batch(
        self,
        value_fn: Callable[[Tensor], Tensor],
        gamma: float,
        lam: float,
        device: torch.device | str = "cpu",
    ) -> Batch:
        """Evaluate value_fn on every chunk, run GAE per chunk and store the flat batch."""
        if not self._chunks:
            raise RuntimeError("storage is empty: add chunks before compute_batch()")
        parts = [_chunk_batch(c, value_fn, gamma, lam, torch.device(device)) for c in self._chunks]
        self.batch = {key: torch.cat([p[key] for p in parts]) for key in parts[0]}
        return self.batch

    def minibatches(
        self, batch_size: int, generator: torch.Generator | None = None
    ) -> Iterator[Batch]:
        """Yield the computed batch's transitions, each exactly once, in random minibatches."""
        if self.batch is None:
            raise RuntimeError("no batch yet: call compute_batch() after adding chunks")
        return iterate_minibatches(self.batch, batch_size, generator)


def _chunk_batch(
    chunk: dict[str, Tensor],
    value_fn: Callable[[Tensor], Tensor],
    gamma: float,
    lam: float,
    device: torch.device,
) -> Batch:
    c = {k: v.to(device) for k, v in chunk.items()}
    all_values = value_fn(c["obs"])  # [T+1, B]: V(s_0) .. V(s_T)
    next_values = all_values[1:].clone()
    if c["terminal_obs"].shape[0]:
        next_values[c["truncated"]] = value_fn(c["terminal_obs"])  # row-major (t, b) order
    values = all_values[:-1]
    adv, ret = compute_gae(
        c["rewards"], values, next_values, c["terminated"], c["truncated"], gamma, lam
    )
    t, b = values.shape
    return {
        "obs": c["obs"][:-1].reshape(t * b, -1),
        "actions": c["actions"].reshape(t * b, -1),
        "logp": c["logp"].reshape(-1),
        "values": values.reshape(-1),
        "advantages": adv.reshape(-1),
        "returns": ret.reshape(-1),
    }
