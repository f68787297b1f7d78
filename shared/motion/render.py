"""Offscreen renders (EGL) of Bob, alone or beside the DeepMimic humanoid: videos and sheets."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path

import imageio.v2 as imageio
import mujoco
import numpy as np
from tqdm import tqdm

VIDEO_SUFFIXES = (".mp4", ".gif")
IMAGE_SUFFIXES = (".png",)


class Camera:
    """A tracking camera looking at a point from the side, slightly above."""

    def __init__(self, distance: float = 3.5, azimuth: float = 150.0, elevation: float = -12.0):
        self.cam = mujoco.MjvCamera()
        self.cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        self.cam.distance, self.cam.azimuth, self.cam.elevation = distance, azimuth, elevation

    def look_at(self, point: np.ndarray) -> mujoco.MjvCamera:
        """Aim at ``point`` and return the MuJoCo camera."""
        self.cam.lookat[:] = point
        return self.cam


def render_frames(
    model: mujoco.MjModel,
    poses: Iterable[np.ndarray],
    target: Callable[[mujoco.MjData], np.ndarray],
    width: int = 480,
    height: int = 320,
    camera: Camera | None = None,
    progress: str | None = None,
) -> list[np.ndarray]:
    """Render one RGB image per qpos in ``poses`` with the camera aimed at ``target(data)``."""
    if progress is not None:
        poses = tqdm(list(poses), desc=progress, unit="frame")
    camera = camera or Camera()
    data = mujoco.MjData(model)
    options = mujoco.MjvOption()
    options.geomgroup[:] = [1, 1, 1, 0, 0, 0]  # hide collision spheres (group 3)
    images = []
    with mujoco.Renderer(model, height=height, width=width) as renderer:
        for qpos in poses:
            data.qpos[:] = qpos
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera=camera.look_at(target(data)), scene_option=options)
            images.append(renderer.render().copy())
    return images


def write_media(images: list[np.ndarray], out: str | Path, fps: float, sheet_columns: int = 6):
    """Write frames as a video (.mp4, .gif) or a contact sheet of evenly spaced frames (.png)."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    suffix = out.suffix.lower()
    if suffix == ".mp4":
        imageio.mimwrite(out, images, fps=fps, macro_block_size=8)
    elif suffix == ".gif":
        imageio.mimwrite(out, images, duration=1000.0 / fps, loop=0)
    elif suffix == ".png":
        imageio.imwrite(out, contact_sheet(images, sheet_columns))
    else:
        raise ValueError(f"cannot write {out}: use one of {VIDEO_SUFFIXES + IMAGE_SUFFIXES}")
    return out


def contact_sheet(images: list[np.ndarray], columns: int = 6, rows: int = 2) -> np.ndarray:
    """Tile evenly spaced frames into one image, ``columns`` x ``rows``."""
    count = min(len(images), columns * rows)
    picks = np.linspace(0, len(images) - 1, count).round().astype(int)
    h, w, _ = images[0].shape
    sheet = np.full((rows * h, columns * w, 3), 255, dtype=np.uint8)
    for k, index in enumerate(picks):
        r, c = divmod(k, columns)
        sheet[r * h : (r + 1) * h, c * w : (c + 1) * w] = images[index]
    return sheet
