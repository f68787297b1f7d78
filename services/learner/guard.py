"""What the learner refuses to train on or to publish: bounds on chunks, finite statistics.

A chunk can pass the wire schema (right dtypes and shapes, every number finite) and still be
poison: one observation of 1e30 moves the running normaliser for good, a log-probability of -1e4
or a reward of 1e30 makes PPO's statistics infinite. `chunk_problem` names what is out of bounds;
the learner drops such a chunk and counts it. `finite_stats` keeps a statistic from ever breaking
a publish, and `BoundedTally` keeps per-actor figures from growing with every id a payload names.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch


@dataclass(frozen=True)
class ChunkBounds:
    """The largest magnitudes the learner accepts in a trajectory chunk."""

    max_abs_obs: float = 1e3
    """Raw observations (Bob's are below about 30; joint velocities after a fall below 100)."""
    max_abs_reward: float = 1e3
    """Per-step rewards (the imitation reward is in [0, 1])."""
    max_abs_logp: float = 1e3
    """Behaviour log-probabilities (a 26-d Gaussian at std 0.01 gives about +80)."""


def chunk_problem(payload: Mapping[str, Any], bounds: ChunkBounds) -> str | None:
    """Return what in a schema-valid chunk payload is out of bounds, or None if nothing is."""
    limits = (
        ("obs", bounds.max_abs_obs),
        ("terminal_obs", bounds.max_abs_obs),
        ("rewards", bounds.max_abs_reward),
        ("logp", bounds.max_abs_logp),
    )
    for name, limit in limits:
        array = payload[name]
        if array.size and float(np.abs(array).max()) > limit:
            return f"{name} reaches {float(np.abs(array).max()):.3g}, beyond {limit:g}"
    return None


def finite_stats(stats: Mapping[str, Any]) -> dict[str, float]:
    """Return the finite float statistics of stats (NaN, inf and non-numbers left out)."""
    return {
        key: float(v)
        for key, v in stats.items()
        if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
    }


def weights_finite(module: torch.nn.Module) -> bool:
    """Return whether every parameter and buffer of module is finite."""
    tensors = module.state_dict().values()
    return all(bool(torch.isfinite(t).all()) for t in tensors if t.is_floating_point())


class BoundedTally:
    """Per-key sums for at most `limit` keys; the least recently updated key is forgotten first."""

    def __init__(self, limit: int) -> None:
        self.limit = limit
        self._sums: OrderedDict[str, int] = OrderedDict()
        self.forgotten = 0

    def add(self, key: str, amount: int) -> None:
        """Add amount to key's sum, forgetting the stalest key if the table is full."""
        self._sums[key] = self._sums.pop(key, 0) + amount
        while len(self._sums) > self.limit:
            self._sums.popitem(last=False)
            self.forgotten += 1

    def get(self, key: str, default: int = 0) -> int:
        """Return key's sum (default when unknown or forgotten)."""
        return self._sums.get(key, default)

    def as_dict(self) -> dict[str, int]:
        """Return the sums as a plain dict."""
        return dict(self._sums)

    def __len__(self) -> int:
        return len(self._sums)
