"""The reference each environment imitates: its clip sampled at its time, in its command frame.

A clip's reference trajectory is built once and kept on disk (`shared.motion.cache`), then read
once per process (`reference_for`); `sample_motions` interpolates each row's clip,
`to_command_frame` turns it to the commanded heading and speed, `phase` is the clock the policy
sees (eq. 1), and `ReferenceBlocks` samples all of it ahead.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import numpy as np

from shared.env.state import ReferenceSample
from shared.motion import quat
from shared.motion.cache import cached_reference
from shared.motion.clip import load_clip
from shared.motion.retarget import Reference, build_reference

if TYPE_CHECKING:
    from shared.env.config import EnvConfig

_REFERENCES: dict[tuple[str, float, str | None, bool, bool], Reference] = {}


def reference_for(
    motion: str, dt: float, assets: str | None, limit_ik: bool = False, mend: bool = False
) -> Reference:
    """Return the reference trajectory of a motion (kept per process, and on disk between
    processes); ``limit_ik``: its clamped frames solved by IK (`build_reference`); ``mend``:
    its clip's seam mended first (`build_reference`)."""
    key = (motion, dt, assets, limit_ik, mend)
    if key not in _REFERENCES:
        _REFERENCES[key] = cached_reference(
            motion,
            dt,
            assets,
            limit_ik,
            lambda: build_reference(load_clip(motion, assets), dt, limit_ik=limit_ik, mend=mend),
            mend=mend,
        )
    return _REFERENCES[key]


def references_for(config: EnvConfig) -> list[Reference]:
    """Return the reference of each of a configuration's motions, in its order."""
    return [
        reference_for(
            m, config.control_dt, config.assets, m in config.limit_ik, m in config.mend_seams
        )
        for m in config.motions
    ]


def sample_motions(
    references: Sequence[Reference], times: np.ndarray, motions: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return (qpos, qvel, body positions) of each row's motion at its time."""
    if len(references) == 1:
        return references[0].at(times)
    first = references[0]
    qpos = np.empty((len(times), first.qpos.shape[1]))
    qvel = np.empty((len(times), first.qvel.shape[1]))
    body = np.empty((len(times),) + first.body_pos.shape[1:])
    for m in np.unique(motions):
        sel = motions == m
        qpos[sel], qvel[sel], body[sel] = references[m].at(times[sel])
    return qpos, qvel, body


def to_command_frame(
    qpos: np.ndarray,
    qvel: np.ndarray,
    body: np.ndarray,
    heading: np.ndarray,
    speed_ratio: np.ndarray,
) -> None:
    """Turn a reference about +Z by ``heading`` and scale its travel by ``speed_ratio``, in place.

    Root position and velocity: p_xy <- R_z(heading) (ratio p_xy); orientation: q <- q_z q;
    bodies keep their offsets from the root, turned: b <- p + R_z(heading) (b - p_old).
    """
    c, s = np.cos(heading), np.sin(heading)
    root = qpos[:, :3].copy()
    relative = body - root[:, None, :]
    root[:, :2] *= speed_ratio[:, None]
    qpos[:, :3] = _turn_about_z(root, c, s)
    qpos[:, 3:7] = quat.mul(quat.from_yaw(heading), qpos[:, 3:7])
    qvel[:, :2] *= speed_ratio[:, None]
    qvel[:, :3] = _turn_about_z(qvel[:, :3], c, s)
    body[:] = qpos[:, None, :3] + _turn_about_z(relative, c, s)


def _turn_about_z(v: np.ndarray, c: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Rotate vectors [N, ..., 3] about +Z by the angle of (cos, sin) = (c, s) [N], in place."""
    x, y = v[..., 0].copy(), v[..., 1].copy()
    cc, ss = c.reshape((-1,) + (1,) * (v.ndim - 2)), s.reshape((-1,) + (1,) * (v.ndim - 2))
    v[..., 0], v[..., 1] = cc * x - ss * y, ss * x + cc * y
    return v


def phase(times: np.ndarray, durations: np.ndarray, looping: np.ndarray) -> np.ndarray:
    """Return phi = (t mod T) / T for `wrap` clips and min(t / T, 1) for `none` ones (eq. 1)."""
    if looping.all():
        return np.mod(times, durations) / durations
    wrapped = np.mod(times, durations) / durations
    return np.where(looping, wrapped, np.minimum(times / durations, 1.0))


Sampler = Callable[[np.ndarray, np.ndarray], ReferenceSample]


class ReferenceBlocks:
    """Every environment's reference for the next ``length`` control steps, sampled ahead.

    Sampling the reference (interpolation, command frame, the pose term's chain rotations)
    costs about the same few dozen numpy calls for 8 rows as for 128, so the environments
    sample ``length`` steps ahead in one call and read one slot per step. Each slot remembers
    the time and motion it was sampled for; an environment whose clock does not match (a new
    episode, or a test that moved its clock) is sampled again from that slot on.
    """

    def __init__(self, sample: Sampler, num_envs: int, dt: float, length: int = 16):
        """Keep ``length`` slots per environment, filled by ``sample(times, rows)``."""
        self.sample, self.dt, self.length = sample, dt, length
        self.slot = 0
        self.times = np.full((num_envs, length), np.nan)
        self.motion = np.full(num_envs, -1)
        self.arrays: tuple[np.ndarray, ...] | None = None

    def next(
        self, start_time: np.ndarray, steps: np.ndarray, motion: np.ndarray
    ) -> ReferenceSample:
        """Return the reference at each environment's next step (start + (steps + 1) dt)."""
        j = self.slot
        times = start_time + (steps + 1) * self.dt
        stale = (times != self.times[:, j]) | (motion != self.motion)
        if stale.any():
            self._fill(np.flatnonzero(stale), j, start_time, steps + 1, motion)
        self.slot = (j + 1) % self.length
        return ReferenceSample(*(a[:, j] for a in self.arrays))

    def start(
        self, rows: np.ndarray, start_time: np.ndarray, motion: np.ndarray
    ) -> ReferenceSample:
        """Begin episodes ``rows``: return their reference at ``start_time`` and keep the steps
        after it in the slots `next` reads from the next step on, sampled in the same call
        (a new episode's start and its look-ahead are one call instead of two)."""
        j = self.slot
        ahead = np.arange(self.length - j + 1)  # the start, then what `next` will ask for
        times = start_time[rows, None] + ahead * self.dt
        sampled = self._sample(rows, times)
        self._store(rows, j, [values[:, 1:] for values in sampled], times[:, 1:], motion)
        return ReferenceSample(*(np.ascontiguousarray(values[:, 0]) for values in sampled))

    def _fill(self, rows, j, start_time, steps, motion) -> None:
        """Sample slots j.. of ``rows``, the same expression per slot as `next` will compute."""
        ahead = steps[rows, None] + np.arange(self.length - j)
        times = start_time[rows, None] + ahead * self.dt
        self._store(rows, j, self._sample(rows, times), times, motion)

    def _sample(self, rows: np.ndarray, times: np.ndarray) -> list[np.ndarray]:
        """Sample ``rows`` at ``times`` [len(rows), K]; return each field as [len(rows), K, ...]."""
        sampled = self.sample(times.ravel(), np.repeat(rows, times.shape[1]))
        return [values.reshape(times.shape + values.shape[1:]) for values in sampled]

    def _store(self, rows, j, sampled, times, motion) -> None:
        """Keep ``sampled`` [len(rows), length - j, ...] of ``rows`` in slots j.. ."""
        if self.arrays is None:
            n = len(self.times)
            self.arrays = tuple(np.zeros((n, self.length) + a.shape[2:]) for a in sampled)
        for block, values in zip(self.arrays, sampled, strict=True):
            block[rows, j:] = values
        self.times[rows, j:] = times
        self.motion[rows] = motion[rows]
