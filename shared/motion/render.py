"""Offscreen renders (EGL) of Bob, alone, with his reference as a ghost, or beside the DeepMimic
humanoid: videos, GIFs and contact sheets, with figures written on the frames."""

from __future__ import annotations

import copy
import xml.etree.ElementTree as ET
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

import imageio.v2 as imageio
import mujoco
import numpy as np
from PIL import Image, ImageDraw, ImageFont
from tqdm import tqdm

from shared.robot.mjcf import MODEL_PATH

VIDEO_SUFFIXES = (".mp4", ".gif")
IMAGE_SUFFIXES = (".png",)
GHOST_PREFIX = "ghost_"
GHOST_RGBA = "0.3 0.85 0.4 0.35"
COLLISION_GROUP = "3"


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


def ghost_model() -> mujoco.MjModel:
    """Build Bob's model with a second, kinematic Bob (the reference pose) for renders.

    The ghost's bodies, joints and geoms are Bob's, renamed ``ghost_*``, drawn translucent green,
    without collision spheres and colliding with nothing. Its qpos follows Bob's in the model
    (``qpos[:nq_bob]`` is Bob, the rest the ghost); only kinematics are ever computed on it.
    """
    tree = ET.parse(MODEL_PATH)
    world = tree.getroot().find("worldbody")
    ghost = copy.deepcopy(world.find("body"))
    for element in ghost.iter():
        if "name" in element.attrib:
            element.set("name", GHOST_PREFIX + element.get("name"))
        for geom in [g for g in element.findall("geom") if g.get("group") == COLLISION_GROUP]:
            element.remove(geom)
        if element.tag == "geom":
            element.attrib.update(rgba=GHOST_RGBA, contype="0", conaffinity="0")
    world.append(ghost)
    return mujoco.MjModel.from_xml_string(ET.tostring(tree.getroot(), encoding="unicode"))


def follow(model: mujoco.MjModel, bodies: Sequence[str], height: float = 0.8):
    """Return a camera target: the mean position of ``bodies``, at a fixed ``height``."""
    ids = [model.body(name).id for name in bodies]

    def target(data: mujoco.MjData) -> np.ndarray:
        point = data.xpos[ids].mean(axis=0)
        point[2] = height
        return point

    return target


def annotate(image: np.ndarray, lines: Sequence[str], size: int = 0) -> np.ndarray:
    """Write ``lines`` in the top-left corner of an RGB image (size 0: scaled to its height)."""
    picture = Image.fromarray(image)
    draw = ImageDraw.Draw(picture)
    font = ImageFont.load_default(size=size or max(12, image.shape[0] // 24))
    draw.multiline_text(
        (10, 8),
        "\n".join(lines),
        fill=(255, 255, 255),
        font=font,
        stroke_width=2,
        stroke_fill=(0, 0, 0),
    )
    return np.asarray(picture)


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
