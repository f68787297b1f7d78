"""Load DeepMimic clips (`humanoid3d_*.txt`) into MuJoCo's frame (Z up, facing +X)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from shared.assets import AssetError, motion_file
from shared.motion import quat
from shared.robot.constants import DM_TO_MJ

FRAME_WIDTH = 44
MIN_QUAT_NORM = 0.1
# DeepMimic frame layout after duration, root position and root rotation: (joint, width).
JOINT_LAYOUT: tuple[tuple[str, int], ...] = (
    ("chest", 4),
    ("neck", 4),
    ("right_hip", 4),
    ("right_knee", 1),
    ("right_ankle", 4),
    ("right_shoulder", 4),
    ("right_elbow", 1),
    ("left_hip", 4),
    ("left_knee", 1),
    ("left_ankle", 4),
    ("left_shoulder", 4),
    ("left_elbow", 1),
)


@dataclass(frozen=True)
class Clip:
    """A DeepMimic clip in MuJoCo coordinates; rotations are local to each joint's parent."""

    name: str
    loop: str
    durations: np.ndarray  # [N] seconds from each frame to the next (the last is unused)
    root_pos: np.ndarray  # [N, 3]
    root_quat: np.ndarray  # [N, 4]
    spherical: dict[str, np.ndarray]  # joint -> [N, 4]
    revolute: dict[str, np.ndarray]  # joint -> [N] radians about the joint's local z

    @property
    def frames(self) -> int:
        """Return the number of frames."""
        return len(self.durations)

    @property
    def times(self) -> np.ndarray:
        """Return the start time of every frame."""
        return np.concatenate([[0.0], np.cumsum(self.durations[:-1])])

    @property
    def duration(self) -> float:
        """Return the clip's length in seconds (first to last frame)."""
        return float(np.sum(self.durations[:-1]))


def load_clip(name: str, assets: str | Path | None = None) -> Clip:
    """Load a clip by motion name (``walk``, ``run``, ...) from the assets directory."""
    return parse_clip(motion_file(name, assets), name)


def parse_clip(path: str | Path, name: str | None = None) -> Clip:
    """Parse and validate a DeepMimic clip file; errors name the file and frame."""
    path = Path(path)
    try:
        document = json.loads(path.read_text())
        frames, loop = document["Frames"], document.get("Loop", "none")
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise AssetError(f"clip {path} is not valid JSON (corrupt or truncated): {error}") from None
    except (KeyError, TypeError):
        raise AssetError(f"clip {path} has no 'Frames' list") from None
    if loop not in ("wrap", "none"):
        raise AssetError(f"clip {path}: Loop must be 'wrap' or 'none', not {loop!r}")
    if not isinstance(frames, list) or len(frames) < 2:
        raise AssetError(f"clip {path} needs at least 2 frames")
    data = np.empty((len(frames), FRAME_WIDTH))
    for index, frame in enumerate(frames):
        data[index] = _frame(path, index, frame, last=index == len(frames) - 1)
    return _to_mujoco(name or path.stem.removeprefix("humanoid3d_"), loop, data)


def _frame(path: Path, index: int, frame: object, last: bool) -> np.ndarray:
    """Check one frame: 44 finite numbers, a positive duration (but the last), unit quaternions."""
    where = f"clip {path}, frame {index}"
    if not isinstance(frame, list) or len(frame) != FRAME_WIDTH:
        size = len(frame) if isinstance(frame, list) else type(frame).__name__
        raise AssetError(f"{where}: expected {FRAME_WIDTH} numbers, got {size}")
    try:
        row = np.array(frame, dtype=float)
    except (TypeError, ValueError):
        raise AssetError(f"{where}: contains a value that is not a number") from None
    if not np.all(np.isfinite(row)):
        raise AssetError(f"{where}: contains a non-finite value (NaN or infinity)")
    if row[0] <= 0 and not last:
        raise AssetError(f"{where}: frame duration must be positive, got {row[0]}")
    offset = 4
    for joint, width in (("root", 4),) + JOINT_LAYOUT:
        # The shipped clips hold quaternions up to 40 % off unit length: normalised on load.
        if width == 4 and np.linalg.norm(row[offset : offset + 4]) < MIN_QUAT_NORM:
            raise AssetError(f"{where}: {joint} quaternion is degenerate (near zero)")
        offset += width
    return row


def _to_mujoco(name: str, loop: str, data: np.ndarray) -> Clip:
    """Split the frame matrix into named joints and rotate Y up into Z up."""
    spherical, revolute = {}, {}
    offset = 8
    for joint, width in JOINT_LAYOUT:
        block = data[:, offset : offset + width]
        if width == 4:
            spherical[joint] = quat.rotate_frame(quat.normalize(block), DM_TO_MJ)
        else:
            revolute[joint] = block[:, 0].copy()
        offset += width
    return Clip(
        name=name,
        loop=loop,
        durations=data[:, 0].copy(),
        root_pos=data[:, 1:4] @ DM_TO_MJ.T,
        root_quat=quat.rotate_frame(quat.normalize(data[:, 4:8]), DM_TO_MJ),
        spherical=spherical,
        revolute=revolute,
    )


def interpolate(clip: Clip, times: np.ndarray) -> Clip:
    """Sample the clip at ``times`` within [0, duration]: slerp rotations, lerp the rest."""
    times = np.clip(times, 0.0, clip.duration)
    index = np.clip(np.searchsorted(clip.times, times, side="right") - 1, 0, clip.frames - 2)
    frac = (times - clip.times[index]) / clip.durations[index]

    def lerp(values: np.ndarray) -> np.ndarray:
        f = frac.reshape((-1,) + (1,) * (values.ndim - 1))
        return (1 - f) * values[index] + f * values[index + 1]

    return Clip(
        name=clip.name,
        loop=clip.loop,
        durations=np.full(len(times), np.nan),
        root_pos=lerp(clip.root_pos),
        root_quat=quat.slerp(clip.root_quat[index], clip.root_quat[index + 1], frac),
        spherical={j: quat.slerp(q[index], q[index + 1], frac) for j, q in clip.spherical.items()},
        revolute={j: lerp(a) for j, a in clip.revolute.items()},
    )
