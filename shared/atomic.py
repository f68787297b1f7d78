"""Files written whole or not at all, for what a kill at any moment must not leave half done.

The bytes go to a temporary file beside the target (``.<name>.<random>.tmp``), are flushed to
disk, and the file is renamed over the target; the directory is then synced so that the rename
itself survives a crash. Readers see the old file or the whole new one, never a part; a
temporary file left by a kill is the writer's to clean up (checkpoints do, `shared.rl.checkpoint`).
"""

from __future__ import annotations

import io
import os
import tempfile
from pathlib import Path

import numpy as np


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    directory = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(directory)
    finally:
        os.close(directory)


def write_npz_atomic(path: Path, arrays: dict[str, np.ndarray], compress: bool = False) -> None:
    """Write ``arrays`` as a numpy ``.npz`` archive to ``path`` (named as given) through a
    temporary file and a rename."""
    buffer = io.BytesIO()
    (np.savez_compressed if compress else np.savez)(buffer, **arrays)
    write_atomic(path, buffer.getvalue())
