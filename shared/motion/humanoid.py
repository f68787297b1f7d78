"""The DeepMimic humanoid as a kinematic MuJoCo body tree, for its forward kinematics and renders.

Built from ``characters/humanoid3d.txt``: spherical joints become ball joints, revolute joints
hinges about the joint's local z axis, and the body shapes become visual geoms.
"""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from functools import cache
from pathlib import Path

import mujoco
import numpy as np

from shared.assets import asset_path
from shared.motion.clip import Clip
from shared.robot.constants import DM_REVOLUTE_AXIS_MJ, DM_TO_MJ
from shared.robot.mjcf import MODEL_PATH, fmt

CHARACTER_ASSET = "deepmimic/characters/humanoid3d.txt"
PREFIX = "dm_"
# Capsules and boxes are along the joint's local y (DeepMimic's up), which is MuJoCo's z.
_SHAPE_AXIS = DM_TO_MJ @ np.array([0.0, 1.0, 0.0])


def load_character(assets: str | Path | None = None) -> dict:
    """Read the DeepMimic humanoid's skeleton and body definitions."""
    return json.loads(asset_path(CHARACTER_ASSET, assets).read_text())


def humanoid_body(character: dict, base: np.ndarray) -> ET.Element:
    """Build the humanoid's body tree, its root placed at ``base`` (names prefixed ``dm_``)."""
    joints = {j["ID"]: j for j in character["Skeleton"]["Joints"]}
    shapes = {b["ID"]: b for b in character["BodyDefs"]}
    elements: dict[int, ET.Element] = {}
    root = None
    for jid in sorted(joints):
        joint = joints[jid]
        attach = DM_TO_MJ @ np.array([joint["AttachX"], joint["AttachY"], joint["AttachZ"]])
        parent = joint["Parent"]
        pos = base if parent < 0 else attach
        body = ET.Element("body", name=PREFIX + joint["Name"], pos=fmt(pos))
        if parent < 0:
            ET.SubElement(body, "freejoint", name=PREFIX + "root")
            root = body
        else:
            elements[parent].append(body)
        if joint["Type"] == "spherical":
            ET.SubElement(body, "joint", name=PREFIX + joint["Name"], type="ball")
        elif joint["Type"] == "revolute":
            ET.SubElement(
                body,
                "joint",
                name=PREFIX + joint["Name"],
                type="hinge",
                axis=fmt(DM_REVOLUTE_AXIS_MJ),
            )
        _shape(body, shapes[jid])
        elements[jid] = body
    return root


def _shape(body: ET.Element, shape: dict) -> None:
    """Add one DeepMimic body shape as a visual geom with its mass."""
    centre = DM_TO_MJ @ np.array([shape["AttachX"], shape["AttachY"], shape["AttachZ"]])
    p0, p1, p2 = shape["Param0"], shape["Param1"], shape["Param2"]
    attrs = {
        "contype": "0",
        "conaffinity": "0",
        "rgba": "0.47 0.55 0.69 0.9",
        "mass": fmt(shape["Mass"]),
        "name": PREFIX + shape["Name"] + "_geom",
    }
    if shape["Shape"] == "sphere":
        attrs.update(type="sphere", size=fmt(p0 / 2), pos=fmt(centre))
    elif shape["Shape"] == "capsule":
        half = 0.5 * p1 * _SHAPE_AXIS
        attrs.update(
            type="capsule", size=fmt(p0 / 2), fromto=fmt(np.r_[centre - half, centre + half])
        )
    else:  # box: Param0..2 are full extents along DeepMimic's x, y, z
        extents = np.abs(DM_TO_MJ @ np.array([p0, p1, p2])) / 2
        attrs.update(type="box", size=fmt(extents), pos=fmt(centre))
    ET.SubElement(body, "geom", attrs)


def scene_model(assets: str | Path | None = None, offset=(0.0, -1.0, 0.0)) -> mujoco.MjModel:
    """Build Bob's model with the DeepMimic humanoid beside him, for replays and renders."""
    tree = ET.parse(MODEL_PATH)
    world = tree.getroot().find("worldbody")
    world.append(humanoid_body(load_character(assets), np.asarray(offset, dtype=float)))
    return mujoco.MjModel.from_xml_string(ET.tostring(tree.getroot(), encoding="unicode"))


def humanoid_qpos(
    model: mujoco.MjModel, clip: Clip, frame: int, offset: np.ndarray | None = None
) -> dict:
    """Return {qpos address: values} placing the humanoid in ``clip``'s pose at ``frame``."""
    offset = np.zeros(3) if offset is None else offset
    values = {}
    root = model.joint(PREFIX + "root")
    values[root.qposadr[0]] = np.r_[clip.root_pos[frame] + offset, clip.root_quat[frame]]
    for name, q in clip.spherical.items():
        values[model.joint(PREFIX + name).qposadr[0]] = q[frame]
    for name, a in clip.revolute.items():
        values[model.joint(PREFIX + name).qposadr[0]] = np.array([a[frame]])
    return values


def foot_bottom_heights(model: mujoco.MjModel, data: mujoco.MjData) -> float:
    """Return the lowest point of the humanoid's foot boxes after ``mj_kinematics``."""
    lowest = np.inf
    for side in ("right_ankle", "left_ankle"):
        geom = model.geom(PREFIX + side + "_geom")
        corners = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T * geom.size
        world = data.geom_xpos[geom.id] + corners @ data.geom_xmat[geom.id].reshape(3, 3).T
        lowest = min(lowest, world[:, 2].min())
    return float(lowest)


@cache
def humanoid_model(assets: str | None = None) -> mujoco.MjModel:
    """Build a model holding only the humanoid, for its forward kinematics."""
    top = ET.Element("mujoco", model="deepmimic_humanoid")
    world = ET.SubElement(top, "worldbody")
    world.append(humanoid_body(load_character(assets), np.zeros(3)))
    return mujoco.MjModel.from_xml_string(ET.tostring(top, encoding="unicode"))


def humanoid_poses(clip: Clip) -> np.ndarray:
    """Return the humanoid's qpos [frames, nq] (`humanoid_model`) for every frame of ``clip``."""
    model = humanoid_model()
    poses = np.zeros((clip.frames, model.nq))
    for frame in range(clip.frames):
        for address, values in humanoid_qpos(model, clip, frame).items():
            poses[frame, address : address + len(values)] = values
    return poses


def humanoid_lowest_points(poses: np.ndarray) -> np.ndarray:
    """Return the humanoid's lowest foot point in each of ``poses`` (`humanoid_poses`)."""
    model = humanoid_model()
    data = mujoco.MjData(model)
    lows = np.empty(len(poses))
    for frame, pose in enumerate(poses):
        data.qpos[:] = pose
        mujoco.mj_kinematics(model, data)
        lows[frame] = foot_bottom_heights(model, data)
    return lows


def rest_hip_to_sole() -> float:
    """Return the humanoid's hip height above its soles at the rest pose."""
    model = humanoid_model()
    data = mujoco.MjData(model)
    data.qpos[3] = 1.0
    mujoco.mj_kinematics(model, data)
    return float(
        data.xpos[model.body(PREFIX + "right_hip").id, 2] - foot_bottom_heights(model, data)
    )
