"""An independent float64 evaluation of a URDF's text (the oracle of the kinematics tests):
``tests/robots/test_urdf_arms.py`` (FK of public arm chains) and ``tests/obstacles/test_arm.py``
(the capsules of the whole-arm obstacle model)."""

from __future__ import annotations

import xml.etree.ElementTree as ElementTree

import numpy as np
from scipy.spatial.transform import Rotation

MOVABLE = ("revolute", "continuous", "prismatic")


def oracle_fk(urdf_path: str, base: str | None, end: str, values: dict[str, float], dtype=np.float64):
    """The pose of ``end`` in ``base`` (the URDF root for None) straight from the URDF text: walk
    the <joint> elements from ``end`` up, compose ``origin(xyz, rpy) motion(axis, q)`` (scipy's
    extrinsic xyz Euler angles for rpy, its rotation vector for a revolute motion), in ``dtype``. A
    mimic joint not in ``values`` takes ``multiplier * q_master + offset`` from its <mimic> tag.
    Returns ``(R (3, 3), p (3,))``."""
    return _fk(ElementTree.parse(urdf_path).getroot(), base, end, values, dtype)


def _fk(root: ElementTree.Element, base: str | None, end: str, values: dict[str, float], dtype=np.float64):
    """:func:`oracle_fk` of the parsed text."""
    by_child = {j.find("child").get("link"): j for j in root.findall("joint")}
    by_name = {j.get("name"): j for j in root.findall("joint")}

    def value(joint) -> float:
        mimic = joint.find("mimic")
        if mimic is None or joint.get("name") in values:
            return values[joint.get("name")]
        return float(mimic.get("multiplier", 1)) * value(by_name[mimic.get("joint")]) + float(mimic.get("offset", 0))

    chain, link = [], end
    while link != base and link in by_child:
        chain.append(by_child[link])
        link = by_child[link].find("parent").get("link")
    R, p = np.eye(3, dtype=dtype), np.zeros(3, dtype=dtype)
    for joint in reversed(chain):
        origin = joint.find("origin")
        xyz = np.array((origin.get("xyz", "0 0 0") if origin is not None else "0 0 0").split(), dtype=np.float64)
        rpy = np.array((origin.get("rpy", "0 0 0") if origin is not None else "0 0 0").split(), dtype=np.float64)
        p = p + R @ xyz.astype(dtype)
        R = R @ Rotation.from_euler("xyz", rpy).as_matrix().astype(dtype)
        kind = joint.get("type")
        if kind in MOVABLE:
            axis_element = joint.find("axis")
            axis = np.array((axis_element.get("xyz") if axis_element is not None else "1 0 0").split(), dtype=np.float64)
            axis = axis / np.linalg.norm(axis)
            q = value(joint)
            if kind == "prismatic":
                p = p + R @ (axis * q).astype(dtype)
            else:
                R = R @ Rotation.from_rotvec(axis * q).as_matrix().astype(dtype)
    return R, p


def held_values(urdf_path: str, moving: set[str]) -> dict[str, float]:
    """Every movable joint of the URDF text outside ``moving``, where the checks hold it: 0, or the
    nearest limit (URDF: a <limit> without lower / upper means 0; continuous joints have none)."""
    held = {}
    for joint in ElementTree.parse(urdf_path).getroot().findall("joint"):
        if joint.get("type") not in MOVABLE or joint.get("name") in moving:
            continue
        limit = joint.find("limit")
        value = 0.0
        if limit is not None and joint.get("type") != "continuous":
            value = min(max(0.0, float(limit.get("lower", 0))), float(limit.get("upper", 0)))
        held[joint.get("name")] = value
    return held


def world_link_pose(urdf: str | ElementTree.Element, base: str, link: str, values: dict[str, float],
                    base_rotation: np.ndarray, base_position: np.ndarray):
    """``link``'s world pose ``(R (3, 3), p (3,))`` for ``base`` placed at ``(base_rotation,
    base_position)``: both links' poses in the URDF root frame, composed through the root
    (``urdf``: the file or its parsed root element)."""
    root = ElementTree.parse(urdf).getroot() if isinstance(urdf, str) else urdf
    R_rl, p_rl = _fk(root, None, link, values)
    R_rb, p_rb = _fk(root, None, base, values)
    R_bl, p_bl = R_rb.T @ R_rl, R_rb.T @ (p_rl - p_rb)
    return base_rotation @ R_bl, base_position + base_rotation @ p_bl


def chain_joints(urdf_path: str, base: str, end: str) -> list[tuple[str, bool]]:
    """The movable joints from ``base`` down to ``end``, read from the text: ``(name, is mimic)``."""
    root = ElementTree.parse(urdf_path).getroot()
    by_child = {j.find("child").get("link"): j for j in root.findall("joint")}
    chain, link = [], end
    while link != base:
        joint = by_child[link]
        if joint.get("type") in MOVABLE:
            chain.append((joint.get("name"), joint.find("mimic") is not None))
        link = joint.find("parent").get("link")
    return chain[::-1]


def oracle_capsules(urdf_path: str, base: str, end: str, links, a: np.ndarray, b: np.ndarray, q: np.ndarray,
                    base_rotation: np.ndarray, base_position: np.ndarray):
    """World capsule ends ``(M, E, 3)`` (ends ``a``, ``b`` `(E, 3)` in the frames of ``links``) and the
    chain joints' world axes and origins ``(M, Jc, 3)`` at the arm's joints ``q (M, J)`` (the
    chain's independent joints, base to end), every other joint held (:func:`held_values`, mimic
    joints of the chain following their master), and the deepest link's number of joints from the root."""
    root = ElementTree.parse(urdf_path).getroot()
    joints = {j.get("name"): j for j in root.findall("joint")}
    chain = chain_joints(urdf_path, base, end)
    independent = [name for name, mimic in chain if not mimic]
    held = held_values(urdf_path, {name for name, _ in chain})
    ends, axes, origins = [], [], []
    for row in q:
        values = dict(held, **dict(zip(independent, row.tolist())))
        pose = lambda link: world_link_pose(root, base, link, values, base_rotation, base_position)
        ends.append([[R @ x + p for x in (a[e], b[e])] for e, (R, p) in enumerate(pose(link) for link in links)])
        axes_row, origins_row = [], []
        for name, _ in chain:
            R, p = pose(joints[name].find("child").get("link"))
            axis_element = joints[name].find("axis")
            axis = np.array((axis_element.get("xyz") if axis_element is not None else "1 0 0").split(), dtype=np.float64)
            axes_row.append(R @ (axis / np.linalg.norm(axis)))
            origins_row.append(p)
        axes.append(axes_row)
        origins.append(origins_row)
    ends = np.array(ends)  # (M, E, 2, 3)
    depth = max(_depth(root, link) for link in list(links) + [end])
    return ends[:, :, 0], ends[:, :, 1], np.array(axes), np.array(origins), depth


def _depth(root: ElementTree.Element, link: str) -> int:
    by_child = {j.find("child").get("link"): j for j in root.findall("joint")}
    n = 0
    while link in by_child:
        link, n = by_child[link].find("parent").get("link"), n + 1
    return n
