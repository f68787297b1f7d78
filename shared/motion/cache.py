"""Retargeted references kept on disk, so that a process loads its clip's trajectory instead of
building it.

Building a reference (`build_reference`) imports pytorch-kinematics and retargets the clip:
about 1 s of CPU in every process that steps an environment (each actor and the evaluator of
`bobmimic up`). The file it would build is a function of its inputs alone, so it is stored
under a key made of all of them: the clip's and the DeepMimic humanoid's files, Bob's MJCF, the
control step, the limit-IK and seam switches, the source of the modules that retarget
(`shared/motion`, `shared/robot`, `shared/assets.py`) and the versions of the libraries that
compute it. A change to any of them is a new key, so a stale file is never read; a file that
cannot be read or does not hold what its key promises is built again and replaced, with a
warning.

The directory is ``$BOBMIMIC_CACHE`` (``off`` or empty: no cache), else
``$XDG_CACHE_HOME/bobmimic/references``, else ``~/.cache/bobmimic/references``. Files are
written whole or not at all (`shared.atomic`), so processes that start together and a kill at
any moment leave either no file or a whole one.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from collections.abc import Callable
from importlib import metadata
from pathlib import Path

import numpy as np

from shared.assets import REPO_ROOT, asset_path, motion_file
from shared.atomic import write_npz_atomic
from shared.motion.humanoid import CHARACTER_ASSET
from shared.motion.retarget import Reference
from shared.robot.mjcf import MODEL_PATH

ENV_VAR = "BOBMIMIC_CACHE"
FORMAT = 1
"""Bumped whenever the file's layout changes."""
CODE = ("shared/motion", "shared/robot", "shared/assets.py")
"""The sources whose change makes a new key (paths from the repository's root)."""
LIBRARIES = ("mujoco", "numpy", "torch", "pytorch-kinematics")
ARRAYS = ("qpos", "qvel", "body_pos", "cycle_offset")

_log = logging.getLogger(__name__)


class CacheError(ValueError):
    """A cached reference that cannot be read or does not hold what its key promises."""


def cache_dir() -> Path | None:
    """Return the cache directory, or None when ``$BOBMIMIC_CACHE`` turns the cache off."""
    chosen = os.environ.get(ENV_VAR)
    if chosen is not None:
        return None if chosen.strip().lower() in ("", "off") else Path(chosen)
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "bobmimic" / "references"


def reference_key(
    motion: str, dt: float, assets: str | None, limit_ik: bool, mend: bool = False
) -> str:
    """Return the hex key of a reference: a hash of everything `build_reference` reads."""
    digest = hashlib.sha256()

    def add(label: str, data: bytes) -> None:
        digest.update(f"{label}:{len(data)}:".encode())
        digest.update(data)

    add("format", str(FORMAT).encode())
    add("motion", motion.encode())
    add("dt", float(dt).hex().encode())
    add("limit_ik", str(bool(limit_ik)).encode())
    add("mend_seam", str(bool(mend)).encode())
    add("clip", motion_file(motion, assets).read_bytes())
    add("humanoid", asset_path(CHARACTER_ASSET).read_bytes())  # build_reference reads the default
    add("bob", MODEL_PATH.read_bytes())
    for path in _code_files():
        add(str(path.relative_to(REPO_ROOT)), path.read_bytes())
    for library in LIBRARIES:
        add(library, _version(library).encode())
    return digest.hexdigest()


def cached_reference(
    motion: str,
    dt: float,
    assets: str | None,
    limit_ik: bool,
    build: Callable[[], Reference],
    mend: bool = False,
) -> Reference:
    """Return the reference from the cache, or ``build()`` it and store it there."""
    folder = cache_dir()
    if folder is None:
        return build()
    key = reference_key(motion, dt, assets, limit_ik, mend)
    path = folder / f"{motion}-{key[:32]}.npz"
    if path.exists():
        try:
            return read_reference(path, motion, dt)
        except CacheError as error:
            _log.warning("rebuilding the %s reference: %s", motion, error)
    reference = build()
    try:
        write_reference(path, reference)
    except OSError as error:  # a read-only or full disk costs the next start, not this one
        _log.warning("could not cache the %s reference at %s: %s", motion, path, error)
    return reference


def write_reference(path: Path, reference: Reference) -> None:
    """Write a reference to ``path`` whole or not at all (`shared.atomic`)."""
    meta = {
        "motion": reference.motion,
        "loop": reference.loop,
        "dt": reference.dt,
        "duration": reference.duration,
        "joint_names": list(reference.joint_names),
        "stats": reference.stats,
    }
    arrays = {name: getattr(reference, name) for name in ARRAYS}
    path.parent.mkdir(parents=True, exist_ok=True)
    write_npz_atomic(path, {"meta": np.array(json.dumps(meta)), **arrays})


def read_reference(path: Path, motion: str, dt: float) -> Reference:
    """Read a cached reference, checking that it is whole and is the one asked for."""
    try:
        with np.load(path, allow_pickle=False) as stored:
            meta = json.loads(str(stored["meta"]))
            arrays = {name: stored[name] for name in ARRAYS}
        reference = Reference(
            motion=meta["motion"],
            loop=meta["loop"],
            dt=meta["dt"],
            duration=meta["duration"],
            joint_names=tuple(meta["joint_names"]),
            stats=meta["stats"],
            **arrays,
        )
    except Exception as error:  # any file that cannot be read is built again
        raise CacheError(f"{path} cannot be read ({type(error).__name__}: {error})") from None
    _check(path, reference, motion, dt)
    return reference


def _check(path: Path, reference: Reference, motion: str, dt: float) -> None:
    """Refuse a file that is not the motion asked for or whose arrays do not fit together."""
    rows = len(reference.qpos)
    shapes_fit = (
        reference.qpos.ndim == 2
        and rows >= 2
        and reference.qvel.shape[0] == rows
        and reference.body_pos.shape[0] == rows
        and reference.body_pos.shape[-1:] == (3,)
        and reference.cycle_offset.shape == (3,)
    )
    if reference.motion != motion or reference.dt != dt or not shapes_fit:
        raise CacheError(f"{path} does not hold the {motion} reference at dt {dt}")
    if not all(np.isfinite(getattr(reference, name)).all() for name in ARRAYS):
        raise CacheError(f"{path} holds values that are not finite")


def _code_files() -> list[Path]:
    """Return the retargeting sources, in a fixed order."""
    files = []
    for relative in CODE:
        path = REPO_ROOT / relative
        files.extend(sorted(path.rglob("*.py")) if path.is_dir() else [path])
    return files


def _version(library: str) -> str:
    """Return an installed library's version without importing it."""
    try:
        return metadata.version(library)
    except metadata.PackageNotFoundError:
        return "absent"
