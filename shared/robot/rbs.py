"""Parse the `.rbs` robot description format (rigid bodies and revolute joints, Y up).

Semantics follow the CRL loader that wrote Bob: every body frame is aligned with the world at
the rest pose and sits at the body's centre of mass; a joint's ``jointPPos`` is its position in
the parent's frame and ``jointCPos`` in the child's; ``moi`` is ``Ixx Iyy Izz Ixy Ixz Iyz``.
A keyword given twice in one block (the pelvis gives ``mass`` and ``moi`` twice) keeps its last
value, as that loader does.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass
class RigidBody:
    """One `.rbs` rigid body, in the file's own (Y up) frame."""

    name: str
    mass: float = 0.0
    moi: np.ndarray = field(default_factory=lambda: np.zeros(6))
    position: np.ndarray | None = None
    spheres: list[tuple[np.ndarray, float]] = field(default_factory=list)
    end_effectors: list[tuple[np.ndarray, float]] = field(default_factory=list)


@dataclass
class Joint:
    """One `.rbs` revolute joint, in the file's own (Y up) frame."""

    name: str
    parent: str = ""
    child: str = ""
    axis: np.ndarray = field(default_factory=lambda: np.zeros(3))
    parent_pos: np.ndarray = field(default_factory=lambda: np.zeros(3))
    child_pos: np.ndarray = field(default_factory=lambda: np.zeros(3))
    limits: tuple[float, float] = (-np.pi, np.pi)
    default_angle: float = 0.0


@dataclass
class RobotDescription:
    """Bodies and joints of a `.rbs` file, in file order."""

    bodies: list[RigidBody]
    joints: list[Joint]

    def body(self, name: str) -> RigidBody:
        """Return the body called ``name``."""
        return next(b for b in self.bodies if b.name == name)


class RbsError(ValueError):
    """A malformed `.rbs` file; the message names the file and line."""


def _vec3(values: list[str], where: str) -> np.ndarray:
    """Read up to three numbers, padding missing trailing ones with zero (the loader does)."""
    numbers = _floats(values, where)
    if not 1 <= len(numbers) <= 3:
        raise RbsError(f"{where}: expected 3 numbers, got {len(values)}")
    return np.array(numbers + [0.0] * (3 - len(numbers)))


def _floats(values: list[str], where: str) -> list[float]:
    """Parse a list of numbers or raise an RbsError naming the line."""
    try:
        numbers = [float(v) for v in values]
    except ValueError as error:
        raise RbsError(f"{where}: {error}") from None
    if not np.all(np.isfinite(numbers)):
        raise RbsError(f"{where}: non-finite number")
    return numbers


def parse_rbs(path: str | Path) -> RobotDescription:
    """Parse a `.rbs` file into bodies and joints."""
    bodies: list[RigidBody] = []
    joints: list[Joint] = []
    current: RigidBody | Joint | None = None
    for number, raw in enumerate(Path(path).read_text().splitlines(), start=1):
        words = raw.split("#", 1)[0].split()
        if not words:
            continue
        key, values, where = words[0], words[1:], f"{path}:{number}"
        if key in ("RB", "RBJoint"):
            current = RigidBody("") if key == "RB" else Joint("")
            (bodies if key == "RB" else joints).append(current)
        elif key in ("/End_RB", "/End_Joint"):
            current = None
        elif current is None:
            raise RbsError(f"{where}: '{key}' outside an RB or RBJoint block")
        elif key == "name":
            current.name = values[0]
        elif isinstance(current, RigidBody):
            _body_field(current, key, values, where)
        else:
            _joint_field(current, key, values, where)
    return RobotDescription(bodies, joints)


def _body_field(body: RigidBody, key: str, values: list[str], where: str) -> None:
    """Set one keyword of a rigid body block."""
    if key == "mass":
        body.mass = _floats(values, where)[0]
    elif key == "moi":
        body.moi = np.array(_floats(values, where)[:6])
    elif key == "position":
        body.position = _vec3(values, where)
    elif key in ("collisionSphere", "endEffector"):
        numbers = _floats(values, where)
        target = body.spheres if key == "collisionSphere" else body.end_effectors
        target.append((np.array(numbers[:3]), numbers[3]))
    # mesh, meshTransformation and colours describe visuals that are not shipped: ignored.


def _joint_field(joint: Joint, key: str, values: list[str], where: str) -> None:
    """Set one keyword of a joint block."""
    if key == "jointAxis":
        joint.axis = _vec3(values, where)
    elif key == "parent":
        joint.parent = values[0]
    elif key == "child":
        joint.child = values[0]
    elif key == "jointPPos":
        joint.parent_pos = _vec3(values, where)
    elif key == "jointCPos":
        joint.child_pos = _vec3(values, where)
    elif key == "jointLimits":
        low, high = _floats(values, where)[:2]
        joint.limits = (low, high)
    elif key == "defaultAngle":
        joint.default_angle = _floats(values, where)[0]
