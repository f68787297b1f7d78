"""TensorBoard logging of update statistics, degrading to a no-op without tensorboard."""

from __future__ import annotations

import math
import warnings
from pathlib import Path


class UpdateLogger:
    """Write dicts of floats as TensorBoard scalars under `prefix/`."""

    def __init__(self, log_dir: str | Path, prefix: str = "ppo") -> None:
        self.prefix = prefix
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError as err:  # tensorboard is an optional runtime dependency of torch
            warnings.warn(f"TensorBoard logging disabled: {err}", stacklevel=2)
            self._writer = None
        else:
            self._writer = SummaryWriter(log_dir=str(log_dir))

    @property
    def enabled(self) -> bool:
        """Return whether scalars are actually written."""
        return self._writer is not None

    def log(self, step: int, values: dict[str, float]) -> None:
        """Record every finite value of `values` at global step `step`."""
        if self._writer is None:
            return
        for name, value in values.items():
            if math.isfinite(value):
                self._writer.add_scalar(f"{self.prefix}/{name}", value, step)

    def flush(self) -> None:
        """Push pending events to disk."""
        if self._writer is not None:
            self._writer.flush()

    def close(self) -> None:
        """Flush and close the event file."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None
