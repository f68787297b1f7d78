"""Mend the seam where a mocap clip's halves were stitched together.

DeepMimic's run clip is a half cycle followed by its mirror image, and where the two meet
(frames 11 -> 12) the pose jumps: the pelvis turns 0.19 rad in one frame, three times the clip's
median step, and the joints jump with it. Followed as a target the jump costs a step of reward;
as a start (random state initialisation puts Bob at every phase) it hands Bob the reference's
velocity across it, the pelvis spinning at 5.6 rad/s, which no action arrests before the 0.5 m
rule (`bobmimic rescue --push 0`): starts there fail whatever the policy does.

`mend_seam` finds the frame step that departs most from the steps on either side of it and
spreads that excess over ``span_s`` on each side, half backward and half forward, as
`shared.motion.retarget.close_the_loop` spreads a loop's end-to-start mismatch over its cycle:
every rotation (the root's and each joint's) and every elbow and knee angle. Positions are left
as they are (the run's root moves on smoothly across the seam).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from shared.motion import quat
from shared.motion.clip import Clip

SPAN_S = 0.2
"""Seconds on each side of the seam over which its excess is spread."""

_IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


def _rotation_steps(q: np.ndarray) -> np.ndarray:
    """Return the rotations [N-1, 4] from each frame to the next (q[i+1] = step[i] * q[i])."""
    return quat.mul(q[1:], quat.conj(q[:-1]))


def _rotation_excess(q: np.ndarray) -> np.ndarray:
    """Return, per interior step [N-3], the rotation by which it exceeds the mean of its two
    neighbours (step = excess * mean)."""
    steps = _rotation_steps(q)
    expected = quat.slerp(steps[:-2], steps[2:], 0.5)
    return quat.mul(steps[1:-1], quat.conj(expected))


def _angle_excess(a: np.ndarray) -> np.ndarray:
    """Return, per interior step [N-3], how far an angle's step exceeds its neighbours' mean."""
    steps = np.diff(a)
    return steps[1:-1] - 0.5 * (steps[:-2] + steps[2:])


def excess_steps(clip: Clip) -> np.ndarray:
    """Return per frame step [N-1] the sum over the clip's rotations and angles of how far it
    departs from the mean of the steps on either side (rad); the first and last steps, which
    lack a neighbour on one side, read 0."""
    total = np.zeros(clip.frames - 1)
    for q in (clip.root_quat, *clip.spherical.values()):
        total[1:-1] += quat.angle(_rotation_excess(q))
    for a in clip.revolute.values():
        total[1:-1] += np.abs(_angle_excess(a))
    return total


def _ramp(frames: int, seam: int, span: int) -> np.ndarray:
    """Return each frame's signed share [N] of the excess at step ``seam``: -1/2 at the frame
    before it, +1/2 at the frame after, falling linearly to 0 ``span`` frames away."""
    index = np.arange(frames)
    before = np.maximum(0.0, 1.0 - (seam - index) / span) * (index <= seam)
    after = np.maximum(0.0, 1.0 - (index - seam - 1) / span) * (index > seam)
    return 0.5 * (after - before)


def _power(q: np.ndarray, share: np.ndarray) -> np.ndarray:
    """Return unit quaternion ``q`` raised to each ``share`` [N] (negative: the inverse's)."""
    target = np.where(share[:, None] < 0.0, quat.conj(q), q)
    return quat.slerp(np.broadcast_to(_IDENTITY, target.shape), target, np.abs(share))


def mend_seam(clip: Clip, span_s: float = SPAN_S) -> tuple[Clip, int]:
    """Return ``clip`` with its largest step's excess spread over ``span_s`` on each side, and
    that step's index (the seam lies between frames index and index + 1).

    After it the seam's step is, for each rotation and angle, the mean of its neighbours' (to
    within the second-order terms of rotations that do not commute); the steps within the span
    each take a share of the excess, about 1 / (2 * span frames) of it.
    """
    if clip.frames < 4:
        raise ValueError(f"clip {clip.name!r} has {clip.frames} frames: a seam needs 4")
    seam = 1 + int(np.argmax(excess_steps(clip)[1:-1]))  # an interior step: both neighbours
    span = max(1, int(round(span_s / float(np.median(clip.durations[:-1])))))
    share = _ramp(clip.frames, seam, span)

    def rotations(q: np.ndarray) -> np.ndarray:
        excess = _rotation_excess(q)[seam - 1]
        return quat.mul(_power(np.broadcast_to(excess, q.shape), -share), q)

    def angles(a: np.ndarray) -> np.ndarray:
        return a - share * _angle_excess(a)[seam - 1]

    mended = dataclasses.replace(
        clip,
        root_quat=rotations(clip.root_quat),
        spherical={joint: rotations(q) for joint, q in clip.spherical.items()},
        revolute={joint: angles(a) for joint, a in clip.revolute.items()},
    )
    return mended, seam


def seam_figures(clip: Clip, mended: Clip, seam: int) -> dict[str, float | int]:
    """Return what mending did at the pelvis: the seam's step (between frames ``seam`` and
    ``seam + 1``) before and after, and the clip's median step, in radians."""
    before, after = (quat.angle(_rotation_steps(c.root_quat)) for c in (clip, mended))
    return {
        "frame": seam,
        "root_step_rad": float(before[seam]),
        "median_root_step_rad": float(np.median(before)),
        "mended_root_step_rad": float(after[seam]),
    }
