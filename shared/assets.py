"""Locate and verify the run-time assets: DeepMimic clips and Bob's `.rbs` description.

The assets are never copied into the repository. They are found, in order, from an explicit
directory (``--assets DIR``), the environment variable ``BOBMIMIC_ASSETS``, or
``../shared/assets`` next to the repository checkout.
"""

from __future__ import annotations

import hashlib
import os
from functools import cache
from pathlib import Path

ENV_VAR = "BOBMIMIC_ASSETS"
REPO_ROOT = Path(__file__).resolve().parent.parent
HOW_TO_SET = f"pass --assets DIR or set {ENV_VAR}=DIR"


class AssetError(RuntimeError):
    """A missing, corrupt or malformed asset file; the message names the path."""


def assets_dir(explicit: str | os.PathLike | None = None) -> Path:
    """Return the assets directory, checking that it exists."""
    if explicit is not None:
        path, source = Path(explicit), "--assets"
    elif os.environ.get(ENV_VAR):
        path, source = Path(os.environ[ENV_VAR]), ENV_VAR
    else:
        path, source = REPO_ROOT.parent / "shared" / "assets", "the default"
    if not path.is_dir():
        raise AssetError(f"assets directory {path} (from {source}) does not exist: {HOW_TO_SET}")
    return path.resolve()


def asset_path(relative: str, root: str | os.PathLike | None = None) -> Path:
    """Return the path of one asset file, verified against SHA256SUMS when that file lists it."""
    base = assets_dir(root)
    path = base / relative
    if not path.is_file():
        raise AssetError(f"asset file {path} is missing: {HOW_TO_SET} to a complete assets folder")
    expected = _checksums(base).get(relative)
    if expected is not None:
        actual = hashlib.sha256(path.read_bytes()).hexdigest()
        if actual != expected:
            raise AssetError(
                f"asset file {path} does not match SHA256SUMS (corrupt or modified): "
                f"expected {expected[:12]}..., got {actual[:12]}..."
            )
    return path


@cache
def _checksums(base: Path) -> dict[str, str]:
    """Read ``SHA256SUMS`` of an assets directory into {relative path: hex digest}."""
    sums = base / "SHA256SUMS"
    if not sums.is_file():
        return {}
    table = {}
    for line in sums.read_text().splitlines():
        parts = line.split()
        if len(parts) == 2:
            table[parts[1].lstrip("*")] = parts[0]
    return table


def motion_file(name: str, root: str | os.PathLike | None = None) -> Path:
    """Return the verified path of the DeepMimic clip ``humanoid3d_<name>.txt``."""
    relative = f"deepmimic/motions/humanoid3d_{name}.txt"
    if not (assets_dir(root) / relative).is_file():
        known = ", ".join(motion_names(root)) or "none"
        raise AssetError(
            f"no clip {assets_dir(root) / relative} for motion {name!r}; known: {known}"
        )
    return asset_path(relative, root)


def motion_names(root: str | os.PathLike | None = None) -> list[str]:
    """List the motion names available in the assets directory."""
    folder = assets_dir(root) / "deepmimic" / "motions"
    return sorted(p.stem.removeprefix("humanoid3d_") for p in folder.glob("humanoid3d_*.txt"))
