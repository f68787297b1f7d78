"""Convert Bob's `.rbs` description into the MJCF model that the whole project simulates.

Regenerate the committed model with ``python -m shared.robot.mjcf`` (or ``bobmimic model``).
Each body frame sits at the joint that attaches it to its parent (the pelvis frame at its
centre of mass), axes aligned with the world at the rest pose, in MuJoCo coordinates.
"""

from __future__ import annotations

import argparse
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from shared.assets import asset_path
from shared.robot import constants as C
from shared.robot.rbs import Joint, RobotDescription, parse_rbs

MODEL_PATH = Path(__file__).with_name("bob.xml")
RBS_ASSET = "bob/bob.rbs"


def mj(v: np.ndarray) -> np.ndarray:
    """Express an `.rbs` vector in MuJoCo coordinates."""
    return C.RBS_TO_MJ @ np.asarray(v, dtype=float)


def mj_inertia(moi: np.ndarray) -> np.ndarray:
    """Express an `.rbs` inertia ``Ixx Iyy Izz Ixy Ixz Iyz`` as a MuJoCo 3x3 tensor."""
    ixx, iyy, izz, ixy, ixz, iyz = moi
    tensor = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    return C.RBS_TO_MJ @ tensor @ C.RBS_TO_MJ.T


def fmt(values) -> str:
    """Format numbers for MJCF attributes, exactly enough to round-trip a float64."""
    return " ".join(f"{float(v):.17g}" for v in np.atleast_1d(values))


def rest_layout(desc: RobotDescription) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Return each body's rest centre of mass and frame origin (its parent joint), `.rbs` frame."""
    root = desc.bodies[0]
    com = {root.name: root.position if root.position is not None else np.zeros(3)}
    origin = {root.name: com[root.name]}
    for joint in desc.joints:  # the file lists every parent joint before its children
        if joint.parent not in com:
            raise ValueError(f"joint {joint.name}: parent {joint.parent} is not placed yet")
        origin[joint.child] = com[joint.parent] + joint.parent_pos
        com[joint.child] = origin[joint.child] - joint.child_pos
    return com, origin


def _visual_radius(name: str) -> float:
    """Choose a capsule radius that makes a render look like Bob."""
    for part, radius in (("Leg", 0.055), ("Arm", 0.04), ("Hand", 0.025), ("neck", 0.035)):
        if part in name:
            return radius
    return 0.06


def build_mjcf(desc: RobotDescription) -> ET.Element:
    """Build Bob's MJCF element tree from a parsed `.rbs` description."""
    com, origin = rest_layout(desc)
    root_body = desc.bodies[0].name
    children: dict[str, list[Joint]] = {}
    for joint in desc.joints:
        children.setdefault(joint.parent, []).append(joint)

    top = ET.Element("mujoco", model="bob")
    ET.SubElement(top, "compiler", angle="radian", autolimits="true")
    ET.SubElement(top, "option", timestep=fmt(C.SIM_DT), integrator="implicitfast")
    visual = ET.SubElement(top, "visual")
    ET.SubElement(visual, "global", offwidth="1280", offheight="720")
    ET.SubElement(visual, "quality", shadowsize="2048")
    _assets(top)
    default = ET.SubElement(ET.SubElement(top, "default"), "default", attrib={"class": "bob"})
    ET.SubElement(default, "joint", armature=fmt(C.ARMATURE), limited="true")
    ET.SubElement(default, "geom", contype="2", conaffinity="1", condim="3", friction="1 0.05 0.01")
    world = ET.SubElement(top, "worldbody")
    ET.SubElement(world, "light", pos="0 0 4", dir="0 0 -1", directional="true")
    ET.SubElement(
        world,
        "geom",
        name="floor",
        type="plane",
        size="0 0 0.05",
        material="grid",
        contype="1",
        conaffinity="2",
    )

    def add_body(parent_el: ET.Element, name: str, joint: Joint | None) -> None:
        parent_origin = origin[joint.parent] if joint else np.zeros(3)
        attrs = {"name": name, "pos": fmt(mj(origin[name] - parent_origin)), "childclass": "bob"}
        body_el = ET.SubElement(parent_el, "body", attrs)
        if joint is None:
            ET.SubElement(body_el, "freejoint", name="root")
        else:
            _hinge(body_el, joint)
        rb = desc.body(name)
        ET.SubElement(
            body_el,
            "inertial",
            pos=fmt(mj(com[name] - origin[name])),
            mass=fmt(rb.mass),
            fullinertia=fmt(_full(mj_inertia(rb.moi))),
        )
        for index, (centre, radius) in enumerate(rb.spheres):
            ET.SubElement(
                body_el,
                "geom",
                name=f"{name}_sphere{index}",
                type="sphere",
                size=fmt(radius),
                pos=fmt(mj(centre + com[name] - origin[name])),
                rgba="0.9 0.4 0.2 0.4",
                group="3",
                mass="0",
            )
        _visuals(
            body_el,
            name,
            [origin[j.child] - origin[name] for j in children.get(name, [])],
            com[name] - origin[name],
        )
        for child_joint in children.get(name, []):
            add_body(body_el, child_joint.child, child_joint)

    add_body(world, root_body, None)
    _actuators(top, desc)
    return top


def _full(tensor: np.ndarray) -> list[float]:
    """Order a symmetric 3x3 tensor as MJCF's fullinertia ``ixx iyy izz ixy ixz iyz``."""
    return [tensor[0, 0], tensor[1, 1], tensor[2, 2], tensor[0, 1], tensor[0, 2], tensor[1, 2]]


def _hinge(body_el: ET.Element, joint: Joint) -> None:
    """Add the hinge of ``joint`` (springref: its default angle); held joints get a stiff spring."""
    attrs = {
        "name": joint.name,
        "type": "hinge",
        "axis": fmt(mj(joint.axis)),
        "range": fmt(joint.limits),
        "springref": fmt(joint.default_angle),
    }
    if joint.name not in C.MAPPED_JOINTS:
        attrs.update(stiffness=fmt(C.HOLD_STIFFNESS), damping=fmt(C.HOLD_DAMPING))
    ET.SubElement(body_el, "joint", attrs)


def _visuals(body_el: ET.Element, name: str, child_offsets: list[np.ndarray], com: np.ndarray):
    """Add visual-only capsules along the bones, and boxes or spheres for feet, torso and head."""
    visual = {"contype": "0", "conaffinity": "0", "group": "1", "mass": "0"}
    if "_tmp" in name:  # link bodies between hinges: only the bone to the next joint
        for end in child_offsets:
            if np.linalg.norm(end) > 1e-6:
                ET.SubElement(
                    body_el,
                    "geom",
                    type="capsule",
                    fromto=fmt(np.r_[0, 0, 0, mj(end)]),
                    size=fmt(_visual_radius(name)),
                    rgba="0.85 0.85 0.9 1",
                    **visual,
                )
        return
    shapes = {
        "head": dict(type="sphere", size="0.1", pos=fmt(mj(com))),
        "torso": dict(type="box", size="0.09 0.15 0.13", pos=fmt(mj(com))),
        "pelvis": dict(type="box", size="0.08 0.15 0.06", pos=fmt(mj(com))),
        "lumbar": dict(type="box", size="0.07 0.12 0.08", pos=fmt(mj(com))),
    }
    if name in shapes:
        ET.SubElement(body_el, "geom", rgba="0.35 0.55 0.85 1", **shapes[name], **visual)
    elif name.endswith("Foot"):
        ET.SubElement(
            body_el,
            "geom",
            type="box",
            size="0.07 0.04 0.02",
            pos=fmt(mj(com + np.array([0.0, -0.01, 0.0]))),
            rgba="0.2 0.2 0.25 1",
            **visual,
        )
    elif name.endswith("Toes"):
        ET.SubElement(
            body_el,
            "geom",
            type="box",
            size="0.02 0.04 0.012",
            pos=fmt(mj(com)),
            rgba="0.2 0.2 0.25 1",
            **visual,
        )
    else:
        ends = child_offsets or [2.0 * com]
        for end in ends:
            if np.linalg.norm(end) > 1e-6:
                ET.SubElement(
                    body_el,
                    "geom",
                    type="capsule",
                    fromto=fmt(np.r_[0, 0, 0, mj(end)]),
                    size=fmt(_visual_radius(name)),
                    rgba="0.85 0.85 0.9 1",
                    **visual,
                )


def _assets(top: ET.Element) -> None:
    """Add the floor texture and material."""
    asset = ET.SubElement(top, "asset")
    ET.SubElement(
        asset,
        "texture",
        name="grid",
        type="2d",
        builtin="checker",
        width="512",
        height="512",
        rgb1="0.25 0.3 0.35",
        rgb2="0.35 0.4 0.45",
    )
    ET.SubElement(
        asset, "material", name="grid", texture="grid", texrepeat="8 8", reflectance="0.1"
    )


def _actuators(top: ET.Element, desc: RobotDescription) -> None:
    """Add PD position servos (kp, kd, torque limit) on the 26 joints that Table 1 maps."""
    actuator = ET.SubElement(top, "actuator")
    for joint in desc.joints:
        if joint.name in C.MAPPED_JOINTS:
            ET.SubElement(
                actuator,
                "position",
                name=joint.name,
                joint=joint.name,
                kp=fmt(C.KP),
                kv=fmt(C.KD),
                ctrlrange=fmt(joint.limits),
                forcerange=fmt([-C.TORQUE_LIMIT, C.TORQUE_LIMIT]),
            )


def write_model(rbs_path: str | Path, out: str | Path = MODEL_PATH) -> Path:
    """Convert ``rbs_path`` and write the MJCF to ``out``."""
    tree = ET.ElementTree(build_mjcf(parse_rbs(rbs_path)))
    ET.indent(tree, space="  ")
    header = "<!-- Generated by `python -m shared.robot.mjcf` from bob.rbs: do not edit. -->\n"
    Path(out).write_text(header + ET.tostring(tree.getroot(), encoding="unicode") + "\n")
    return Path(out)


def main(argv: list[str] | None = None) -> None:
    """Regenerate the committed MJCF model of Bob."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument(
        "--assets", help="assets directory (default: $BOBMIMIC_ASSETS or ../shared/assets)"
    )
    parser.add_argument("--out", default=str(MODEL_PATH), help="output MJCF file")
    args = parser.parse_args(argv)
    print(write_model(asset_path(RBS_ASSET, args.assets), args.out))


if __name__ == "__main__":
    main()
