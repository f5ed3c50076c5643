"""Kinematics and inertia of a serial chain of revolute joints, read from the URDF without pinocchio.

The URDF stays the one source of truth; pinocchio stays the reference. This reader exists because
importing pinocchio and building its model costs a compiled ``hydro-sim`` run about a tenth of its
budget: it gives what :class:`hydro_model.chain.SerialChain` needs (joint placements, axes, body
inertias with fixed links merged and a payload added as pinocchio adds them, the joint limits and
the frames), and ``test/test_fast_engine.py`` checks every array against pinocchio's model to
1e-12. Anything it does not handle (a joint that is not revolute, a tree) raises
:class:`UnsupportedURDFError`, and pinocchio reads the file instead.

Conventions as pinocchio's: joint ``i``'s frame sits at its ``<origin>`` in the frame of joint
``i - 1`` (the base for the first), rotation ``R = Rz(yaw) Ry(pitch) Rx(roll)``; a body's inertia
is in its joint's frame: mass, centre of mass and rotational inertia about the centre.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

GRAVITY = (0.0, 0.0, -9.81)  # m/s^2 in the base frame, pinocchio's default


class UnsupportedURDFError(ValueError):
    """The URDF is not a serial chain of revolute joints this reader handles."""


def rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """URDF's fixed-axis roll, pitch, yaw [rad] as a rotation matrix: ``Rz(yaw) Ry(pitch) Rx(roll)``."""
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw),
                              math.sin(yaw))
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


@dataclass
class Body:
    """Mass [kg], centre of mass [m] and rotational inertia about it [kg*m^2], in one frame."""

    mass: float = 0.0
    com: np.ndarray = field(default_factory=lambda: np.zeros(3))
    inertia: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))

    def moved(self, rotation: np.ndarray, translation: np.ndarray) -> Body:
        """The same body seen from a frame in which this one sits at ``(rotation, translation)``."""
        return Body(self.mass, rotation @ self.com + translation, rotation @ self.inertia @ rotation.T)

    def __add__(self, other: Body) -> Body:
        """Two bodies as one (pinocchio's ``Inertia.__add__``: common centre, parallel axes)."""
        m = self.mass + other.mass
        if m == 0.0:
            return Body()
        c = (self.mass * self.com + other.mass * other.com) / m
        total = np.zeros((3, 3))
        for b in (self, other):
            d = b.com - c
            total += b.inertia + b.mass * (float(d @ d) * np.eye(3) - np.outer(d, d))
        return Body(m, c, total)


@dataclass
class Frame:
    """A named frame: the joint it moves with (index) and its placement in that joint's frame."""

    joint: int
    rotation: np.ndarray
    translation: np.ndarray


@dataclass
class URDFChain:
    """What the URDF says of a serial revolute chain, one entry per movable joint, in order."""

    joint_names: list[str]
    lower: np.ndarray  # rad
    upper: np.ndarray  # rad
    rotation: np.ndarray  # (n, 3, 3) joint placements in the parent joint's frame
    translation: np.ndarray  # (n, 3) m
    axis: np.ndarray  # (n, 3) unit
    bodies: list[Body]
    frames: dict[str, Frame]

    def with_payload(self, mass: float, frame: str) -> URDFChain:
        """A copy whose body at ``frame`` carries a point mass [kg] there (as the plant's payload)."""
        f = self.frames[frame]
        bodies = list(self.bodies)
        bodies[f.joint] = bodies[f.joint] + Body(mass, f.translation.copy(), np.zeros((3, 3)))
        return URDFChain(self.joint_names, self.lower, self.upper, self.rotation, self.translation, self.axis, bodies,
                         self.frames)


def _vector(element: ET.Element | None, attribute: str, default: str = "0 0 0") -> np.ndarray:
    text = default if element is None else element.get(attribute, default)
    values = [float(v) for v in text.split()]
    if len(values) != 3:
        raise UnsupportedURDFError(f"{attribute}={text!r} is not three numbers")
    return np.array(values)


def _origin(element: ET.Element) -> tuple[np.ndarray, np.ndarray]:
    origin = element.find("origin")
    rpy = _vector(origin, "rpy")
    return rpy_matrix(*rpy), _vector(origin, "xyz")


def _body(link: ET.Element) -> Body:
    inertial = link.find("inertial")
    if inertial is None:
        return Body()
    rotation, xyz = _origin(inertial)
    mass_el, inertia_el = inertial.find("mass"), inertial.find("inertia")
    mass = float(mass_el.get("value", "0")) if mass_el is not None else 0.0

    def get(key: str) -> float:
        return float(inertia_el.get(key, "0")) if inertia_el is not None else 0.0

    local = np.array([[get("ixx"), get("ixy"), get("ixz")], [get("ixy"), get("iyy"), get("iyz")],
                      [get("ixz"), get("iyz"), get("izz")]])
    return Body(mass, xyz, rotation @ local @ rotation.T)


def read_chain(path: str | Path) -> URDFChain:
    """Parse a URDF of one serial chain of revolute joints (fixed joints merged into their parent body).

    Raises :class:`UnsupportedURDFError` for any other structure, ``OSError`` / ``ET.ParseError`` for
    an unreadable file."""
    root = ET.parse(str(path)).getroot()
    links = {link.get("name", ""): link for link in root.findall("link")}
    children: dict[str, list[ET.Element]] = {}
    parents = set()
    for joint in root.findall("joint"):
        parent, child = joint.find("parent"), joint.find("child")
        if parent is None or child is None:
            raise UnsupportedURDFError(f"joint {joint.get('name')} lacks a parent or child")
        children.setdefault(parent.get("link", ""), []).append(joint)
        parents.add(child.get("link", ""))
    roots = [name for name in links if name not in parents]
    if len(roots) != 1:
        raise UnsupportedURDFError("not one root link")
    names: list[str] = []
    lower: list[float] = []
    upper: list[float] = []
    rotations: list[np.ndarray] = []
    translations: list[np.ndarray] = []
    axes: list[np.ndarray] = []
    bodies: list[Body] = []
    frames: dict[str, Frame] = {}
    # walk from the root: each link's frame as a placement in the current movable joint's frame
    stack: list[tuple[str, int, np.ndarray, np.ndarray]] = [(roots[0], -1, np.eye(3), np.zeros(3))]
    while stack:
        link_name, joint_index, R, p = stack.pop()
        frames[link_name] = Frame(joint_index, R, p)
        if joint_index >= 0:
            bodies[joint_index] = bodies[joint_index] + _body(links[link_name]).moved(R, p)
        moving = [j for j in children.get(link_name, []) if j.get("type") != "fixed"]
        if len(moving) > 1:
            raise UnsupportedURDFError(f"link {link_name} has {len(moving)} movable child joints (not a chain)")
        for joint in children.get(link_name, []):
            kind = joint.get("type")
            child = joint.find("child")
            child_name = child.get("link", "") if child is not None else ""
            Rj, pj = _origin(joint)
            R_child, p_child = R @ Rj, R @ pj + p
            frames[joint.get("name", "")] = Frame(joint_index, R_child, p_child)
            if kind == "fixed":
                stack.append((child_name, joint_index, R_child, p_child))
                continue
            if kind != "revolute":
                raise UnsupportedURDFError(f"joint {joint.get('name')} is {kind}, not revolute")
            axis = _vector(joint.find("axis"), "xyz", "1 0 0")
            limit = joint.find("limit")
            names.append(joint.get("name", ""))
            lower.append(float(limit.get("lower", "0")) if limit is not None else 0.0)
            upper.append(float(limit.get("upper", "0")) if limit is not None else 0.0)
            rotations.append(R_child)
            translations.append(p_child)
            axes.append(axis / np.linalg.norm(axis))
            bodies.append(Body())
            frames[joint.get("name", "")] = Frame(len(names) - 1, np.eye(3), np.zeros(3))
            stack.append((child_name, len(names) - 1, np.eye(3), np.zeros(3)))
    if not names:
        raise UnsupportedURDFError("no revolute joint")
    return URDFChain(names, np.array(lower), np.array(upper), np.array(rotations), np.array(translations),
                     np.array(axes), bodies, frames)
