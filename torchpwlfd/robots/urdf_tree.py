"""The joint tree of a URDF, parsed in float64 and validated before anything else touches it.

Parsed here with :mod:`xml.etree.ElementTree` (standard library) rather than by
pytorch-kinematics' bundled ``urdf_parser_py``, for two reasons measured on files as they are
found in the wild: that parser is strict about tags kinematics does not need (a ``<transmission>``
whose ``<mechanicalReduction>`` holds text, as in pybullet_data's xArm 6 and ROS PR2-style
descriptions, raises ``ParseError ... could not convert string to float``), and it stores every
origin in float32 (a UR5's elbow offset 0.425 becomes 0.42500001192..., so FK is off by up to
3.5e-7 m). Only ``<link name>`` and ``<joint>`` (``origin``, ``axis``, ``limit``, ``mimic``,
``parent``, ``child``) are read; ``transmission``, ``gazebo``, ``sensor``, ``material`` and
geometry are ignored (meshes matter to PyBullet only, see :mod:`torchpwlfd.robots.urdf`).

Validation (each error names the joint or link and says what to change): every joint has a
known type (``revolute``, ``continuous``, ``prismatic``, ``fixed``, ``floating``, ``planar``), a
``<parent>`` and ``<child>`` that are links of the file; no link has two parent joints; the tree has
exactly one root and no closed loop; origins are three finite numbers each; the axis of a movable
joint is finite and non-zero (it is normalised); limits are numbers with ``lower <= upper``; a
``<mimic>`` names another movable joint and a finite multiplier and offset, and mimic relations do
not form a cycle.

The transform of joint ``j`` from its parent link's frame to its child's, URDF convention:

    T_parent_child(q) = [R(rpy) | xyz] M(axis, q),   R(rpy) = Rz(yaw) Ry(pitch) Rx(roll),

``M`` a rotation by ``q`` about ``axis`` (revolute, continuous) or a translation by ``q axis``
(prismatic); identity for fixed joints.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ElementTree
from dataclasses import dataclass
from typing import Iterator

__all__ = ["URDFJoint", "URDFMimic", "URDFTree", "parse_urdf_tree", "rpy_matrix"]

MOVABLE = ("revolute", "continuous", "prismatic")
_KNOWN = MOVABLE + ("fixed", "floating", "planar")
_FIX = "; fix the URDF"


@dataclass(frozen=True)
class URDFMimic:
    """``q_joint = multiplier * q_master + offset`` (URDF ``<mimic joint multiplier offset>``)."""

    master: str
    multiplier: float
    offset: float


@dataclass(frozen=True)
class URDFJoint:
    """One joint, float64, as written in the URDF (axis normalised).

    Attributes:
        name, type, parent, child: the joint's name, type and its parent and child links.
        xyz: `(3,)` origin translation (m). rpy: `(3,)` roll, pitch, yaw (rad).
        axis: `(3,)` unit axis in the joint frame (``(1, 0, 0)`` where the URDF gives none).
        lower, upper: limits (rad or m); +-inf for continuous joints and where none are written.
        velocity, effort: limits (rad/s or m/s, N m or N); inf where none are written.
        mimic: the joint's mimic relation, or None.
    """

    name: str
    type: str
    parent: str
    child: str
    xyz: tuple[float, float, float]
    rpy: tuple[float, float, float]
    axis: tuple[float, float, float]
    lower: float
    upper: float
    velocity: float
    effort: float
    mimic: URDFMimic | None


@dataclass(frozen=True)
class URDFTree:
    """A validated URDF joint tree.

    Attributes:
        links: every link name, in file order.
        joints: every joint, in file order.
        root: the one link without a parent joint.
    """

    links: tuple[str, ...]
    joints: tuple[URDFJoint, ...]
    root: str

    def parent_joint(self, link: str) -> URDFJoint | None:
        """The joint whose child is ``link`` (None for the root)."""
        for joint in self.joints:
            if joint.child == link:
                return joint
        return None

    def joint(self, name: str) -> URDFJoint:
        """The joint called ``name`` (KeyError if none)."""
        for joint in self.joints:
            if joint.name == name:
                return joint
        raise KeyError(name)

    def path_to_root(self, link: str) -> list[str]:
        """Links from ``link`` up to the root, ``link`` first."""
        path = [link]
        while (joint := self.parent_joint(path[-1])) is not None:
            path.append(joint.parent)
        return path

    def joints_between(self, base: str, end: str) -> list[URDFJoint]:
        """The joints from ``base`` down to ``end`` (``base`` must be an ancestor of ``end``)."""
        path = self.path_to_root(end)
        if base not in path:
            raise ValueError(f"{base!r} is not on the path from the URDF root to {end!r}: {' <- '.join(path)}")
        return [self.parent_joint(link) for link in reversed(path[: path.index(base)])]

    def resolve_mimic(self, joint: URDFJoint) -> tuple[str, float, float]:
        """The independent joint a mimic joint follows, through mimics of mimics:
        ``(master, multiplier, offset)`` with ``q_joint = multiplier * q_master + offset``."""
        multiplier, offset, current = 1.0, 0.0, joint
        while current.mimic is not None:
            offset += multiplier * current.mimic.offset
            multiplier *= current.mimic.multiplier
            current = self.joint(current.mimic.master)
        return current.name, multiplier, offset

    def kinematic_text(self) -> str:
        """The tree as a minimal URDF (links and joints only, floating and planar joints written as
        fixed) for code that needs a pytorch-kinematics chain; no tag its parser could refuse."""
        robot = ElementTree.Element("robot", name="kinematics")
        for link in self.links:
            ElementTree.SubElement(robot, "link", name=link)
        for j in self.joints:
            kind = j.type if j.type in MOVABLE else "fixed"
            element = ElementTree.SubElement(robot, "joint", name=j.name, type=kind)
            ElementTree.SubElement(element, "parent", link=j.parent)
            ElementTree.SubElement(element, "child", link=j.child)
            ElementTree.SubElement(element, "origin", xyz=_text(j.xyz), rpy=_text(j.rpy))
            ElementTree.SubElement(element, "axis", xyz=_text(j.axis))
            limits = {"lower": j.lower, "upper": j.upper, "velocity": j.velocity, "effort": j.effort}
            written = {key: repr(value) for key, value in limits.items() if math.isfinite(value)}
            if kind != "fixed" and written:
                ElementTree.SubElement(element, "limit", **written)
        return ElementTree.tostring(robot, encoding="unicode")


def _text(values: tuple[float, ...]) -> str:
    return " ".join(repr(v) for v in values)


def rpy_matrix(rpy: tuple[float, float, float]) -> list[list[float]]:
    """``Rz(yaw) Ry(pitch) Rx(roll)`` as nested lists, float64."""
    roll, pitch, yaw = rpy
    cr, sr, cp, sp, cy, sy = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw), math.sin(yaw)
    return [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]


# --------------------------------------------------------------------------------------------- parsing
def _numbers(element: ElementTree.Element | None, attribute: str, default: tuple[float, ...], where: str) -> tuple[float, ...]:
    """Three finite numbers of an attribute (``default`` where the element or attribute is absent)."""
    if element is None or element.get(attribute) is None:
        return default
    text = element.get(attribute, "")
    try:
        values = tuple(float(v) for v in text.split())
    except ValueError:
        values = ()
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise ValueError(f"{where}: <{element.tag} {attribute}={text!r}> must be three finite numbers{_FIX}")
    return values


def _number(element: ElementTree.Element | None, attribute: str, default: float, where: str) -> float:
    if element is None or element.get(attribute) is None:
        return default
    text = element.get(attribute, "")
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if math.isnan(value):
        raise ValueError(f"{where}: <{element.tag} {attribute}={text!r}> is not a number{_FIX}")
    return value


def _axis(element: ElementTree.Element, kind: str, where: str) -> tuple[float, float, float]:
    axis = _numbers(element.find("axis"), "xyz", (1.0, 0.0, 0.0), where)
    norm = math.sqrt(sum(v * v for v in axis))
    if kind in MOVABLE and not norm > 0:
        raise ValueError(f"{where}: the axis {axis} is zero; give the joint a non-zero <axis xyz=...>{_FIX}")
    return tuple(v / norm for v in axis) if norm > 0 else (1.0, 0.0, 0.0)


def _limits(element: ElementTree.Element, kind: str, where: str) -> tuple[float, float, float, float]:
    """lower, upper, velocity, effort (URDF: lower and upper default to 0 where ``<limit>`` is given)."""
    limit = element.find("limit")
    velocity = abs(_number(limit, "velocity", math.inf, where))
    effort = abs(_number(limit, "effort", math.inf, where))
    if kind == "continuous" or limit is None or kind not in MOVABLE:
        return -math.inf, math.inf, velocity, effort
    lower, upper = _number(limit, "lower", 0.0, where), _number(limit, "upper", 0.0, where)
    if lower > upper:
        raise ValueError(f"{where}: lower limit {lower} is above the upper limit {upper}{_FIX}")
    return lower, upper, velocity, effort


def _mimic(element: ElementTree.Element, where: str) -> URDFMimic | None:
    mimic = element.find("mimic")
    if mimic is None:
        return None
    master = mimic.get("joint")
    if not master:
        raise ValueError(f"{where}: <mimic> names no joint; write <mimic joint='MASTER' .../>{_FIX}")
    multiplier, offset = _number(mimic, "multiplier", 1.0, where), _number(mimic, "offset", 0.0, where)
    if not (math.isfinite(multiplier) and math.isfinite(offset)):
        raise ValueError(f"{where}: <mimic> multiplier and offset must be finite{_FIX}")
    return URDFMimic(master, multiplier, offset)


def _joint(element: ElementTree.Element, links: set[str]) -> URDFJoint:
    name = element.get("name")
    if not name:
        raise ValueError(f"a <joint> has no name{_FIX}")
    where = f"joint {name!r}"
    kind = element.get("type", "")
    if kind not in _KNOWN:
        raise ValueError(f"{where}: unknown type {kind!r}; a URDF joint is one of {', '.join(_KNOWN)}{_FIX}")
    ends = []
    for tag in ("parent", "child"):
        end = element.find(tag)
        link = end.get("link") if end is not None else None
        if not link:
            raise ValueError(f"{where}: no <{tag} link=...>{_FIX}")
        if link not in links:
            raise ValueError(
                f"{where}: its {tag} link {link!r} is not a link of the URDF; add <link name={link!r}/> "
                f"or name an existing link in <{tag} link=...>"
            )
        ends.append(link)
    origin = element.find("origin")
    xyz = _numbers(origin, "xyz", (0.0, 0.0, 0.0), where)
    rpy = _numbers(origin, "rpy", (0.0, 0.0, 0.0), where)
    lower, upper, velocity, effort = _limits(element, kind, where)
    return URDFJoint(name, kind, ends[0], ends[1], xyz, rpy, _axis(element, kind, where), lower, upper, velocity,
                     effort, _mimic(element, where))


def _unique(names: list[str], what: str) -> None:
    seen: set[str] = set()
    for name in names:
        if name in seen:
            raise ValueError(f"two <{what}> elements are named {name!r}; rename one{_FIX}")
        seen.add(name)


def _check_tree(links: tuple[str, ...], joints: tuple[URDFJoint, ...]) -> str:
    """One parent per link, one root, no loop; returns the root."""
    parent: dict[str, URDFJoint] = {}
    for joint in joints:
        if joint.child in parent:
            raise ValueError(
                f"link {joint.child!r} is the child of two joints, {parent[joint.child].name!r} and "
                f"{joint.name!r}; a URDF is a tree (one parent joint per link): remove one of them or give "
                "it another child link"
            )
        parent[joint.child] = joint
    roots = [link for link in links if link not in parent]
    reached = {link for root in roots for link in _descendants(root, joints)}
    looped = [link for link in links if link not in reached and link in parent]
    if looped or not roots:
        raise ValueError(
            f"the links {looped} form a closed loop (each is below itself through joints "
            f"{sorted({parent[link].name for link in looped})}); a URDF is a tree: cut the loop at one joint"
        )
    if len(roots) > 1:
        raise ValueError(
            f"the links {roots} have no parent joint; a URDF is one tree with one root link: connect them "
            "with joints (fixed where they do not move)"
        )
    return roots[0]


def _descendants(root: str, joints: tuple[URDFJoint, ...]) -> Iterator[str]:
    children: dict[str, list[str]] = {}
    for joint in joints:
        children.setdefault(joint.parent, []).append(joint.child)
    stack = [root]
    while stack:
        link = stack.pop()
        yield link
        stack.extend(children.get(link, ()))


def _check_mimics(joints: tuple[URDFJoint, ...]) -> None:
    by_name = {joint.name: joint for joint in joints}
    for joint in joints:
        seen = [joint.name]
        current = joint
        while current.mimic is not None:
            master = by_name.get(current.mimic.master)
            if master is None or master.type not in MOVABLE:
                what = "is not a joint of the URDF" if master is None else f"is a {master.type} joint"
                raise ValueError(
                    f"joint {current.name!r}: its <mimic joint={current.mimic.master!r}> {what}; a mimic joint "
                    "follows a movable joint: name one, or remove the <mimic>"
                )
            if master.name in seen:
                raise ValueError(f"joints {seen} mimic each other in a cycle; one of them must be independent{_FIX}")
            seen.append(master.name)
            current = master


def parse_urdf_tree(data: bytes | str, name: str = "urdf_path") -> URDFTree:
    """Parse and validate the joint tree of URDF text (see the module docstring).

    Args:
        data: the URDF file's bytes or text.
        name: the argument named in error messages.

    Returns:
        :class:`URDFTree`.

    Raises:
        ValueError: not XML, no ``<robot>`` root, or any of the defects the module docstring lists;
            the message starts with ``name`` and names the joint or link.
    """
    try:
        root = ElementTree.fromstring(data)
    except ElementTree.ParseError as error:
        raise ValueError(f"{name}: not valid XML ({error})") from error
    if root.tag != "robot":
        raise ValueError(f"{name}: not a URDF (root element <{root.tag}>, expected <robot>)")
    try:
        link_names = [link.get("name", "") for link in root.findall("link")]
        if not link_names or not all(link_names):
            raise ValueError(f"every <link> needs a name and the URDF needs at least one{_FIX}")
        _unique(link_names, "link")
        joints = tuple(_joint(element, set(link_names)) for element in root.findall("joint"))
        _unique([joint.name for joint in joints], "joint")
        links = tuple(link_names)
        tree_root = _check_tree(links, joints)
        _check_mimics(joints)
    except ValueError as error:
        raise ValueError(f"{name}: {error}") from None
    return URDFTree(links, joints, tree_root)
