"""Building an :class:`~torchpwlfd.robots.Arm` from its URDF: the argument checks, the chain's links,
the joint limits and the buffers :meth:`Arm.__init__ <torchpwlfd.robots.Arm>` registers.

Kept apart from the arm so that the class reads as what an arm does (its kinematics in
:mod:`~torchpwlfd.robots.arm_kinematics`, its inverse kinematics in
:mod:`~torchpwlfd.robots.ik_solver`); the functions here run once, at construction.
"""

from __future__ import annotations

from typing import Any

import pytorch_kinematics as pk
import torch

from torchpwlfd._validation import as_float_tensor, check_unit_quaternion
from torchpwlfd.orientation import matrix_to_quaternion
from torchpwlfd.robots.ik import allocating_on
from torchpwlfd.robots.serial import fixed_transform
from torchpwlfd.robots.urdf import quiet_urdf_parser
from torchpwlfd.robots.urdf_tree import MOVABLE, URDFTree

__all__ = ["vector", "unit_quaternion", "check_links", "check_link_names", "build_chain", "register_limits",
           "register_frames"]


def vector(value: Any, name: str, size: int, dtype: torch.dtype) -> torch.Tensor:
    """``value`` as a `(size,)` CPU tensor of ``dtype`` (a copy), zeros for None."""
    if value is None:
        return torch.zeros(size, dtype=dtype, device="cpu")
    tensor = as_float_tensor(value, name, dtype=dtype)
    if tuple(tensor.shape) != (size,):
        raise ValueError(f"{name} must have shape ({size},), got {tuple(tensor.shape)}")
    return tensor.detach().clone()


def unit_quaternion(value: Any, name: str, dtype: torch.dtype) -> torch.Tensor:
    """``value`` as a checked unit xyzw `(4,)` CPU tensor of ``dtype`` (a copy), identity for None."""
    if value is None:
        return torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=dtype, device="cpu")
    tensor = as_float_tensor(value, name, dtype=dtype)
    if tuple(tensor.shape) != (4,):
        raise ValueError(f"{name} must have shape (4,) xyzw, got {tuple(tensor.shape)}")
    return check_unit_quaternion(tensor, name).detach().clone()


def check_link_names(end_link: Any, base_link: Any) -> None:
    """Raise TypeError where ``end_link`` is not a str or ``base_link`` neither a str nor None."""
    if not isinstance(end_link, str):
        raise TypeError(f"end_link must be a link name (str), got {type(end_link).__name__}")
    if base_link is not None and not isinstance(base_link, str):
        raise TypeError(f"base_link must be a link name (str) or None, got {type(base_link).__name__}")


def check_links(tree: URDFTree, end_link: str, base_link: str | None) -> str:
    """Validate ``end_link`` / ``base_link`` against the tree; return the URDF's root link."""
    for name, value in (("end_link", end_link), ("base_link", base_link)):
        if value is not None and value not in tree.links:
            raise ValueError(f"{name} {value!r} is not a link of the URDF; its links are: {', '.join(tree.links)}")
    path = tree.path_to_root(end_link)
    if base_link is None or base_link == tree.root:
        return tree.root
    if base_link not in path:
        raise ValueError(
            f"base_link {base_link!r} is not on the path from the URDF root to end_link {end_link!r}: "
            f"{' <- '.join(path)}"
        )
    # a floating or planar joint above the base (a mobile base's) is held at its origin, as PyBullet holds it
    movable = [joint.name for joint in tree.joints_between(tree.root, base_link) if joint.type in MOVABLE]
    if movable:
        raise ValueError(
            f"base_link {base_link!r}: the joints {movable} between the URDF root and it are movable; "
            "choose a base_link fixed to the root (or the root itself)"
        )
    return tree.root


def build_chain(tree: URDFTree, base_link: str, root_link: str, end_link: str) -> pk.SerialChain:
    """The pytorch-kinematics chain ``base_link`` -> ``end_link`` on the CPU (float32 origins)."""
    # pytorch-kinematics allocates on the default device; the chain is built on the CPU and moved.
    # It reads the validated tree's minimal URDF, so tags its parser refuses never reach it.
    with allocating_on("cpu"), quiet_urdf_parser():
        root = "" if base_link == root_link else base_link
        return pk.build_serial_chain_from_urdf(tree.kinematic_text(), end_link, root)


def urdf_limits(tree: URDFTree, joint_names: list[str], mimic_joints: tuple) -> tuple[list[float], ...]:
    """lower, upper, velocity, effort of the arm's joints from the URDF; a mimic joint's range,
    mapped through its relation, narrows its master's."""
    joints = [tree.joint(name) for name in joint_names]
    lower, upper = [j.lower for j in joints], [j.upper for j in joints]
    for name, master, multiplier, offset in mimic_joints:
        mimic, i = tree.joint(name), joint_names.index(master)
        if multiplier == 0:
            continue
        ends = sorted(((mimic.lower - offset) / multiplier, (mimic.upper - offset) / multiplier))
        lower[i], upper[i] = max(lower[i], ends[0]), min(upper[i], ends[1])
        if lower[i] > upper[i]:
            raise ValueError(
                f"urdf_path: joint {name!r} mimics {master!r}, but no value of {master!r} keeps both within "
                "their limits; fix the limits or the <mimic> multiplier and offset"
            )
    return lower, upper, [j.velocity for j in joints], [j.effort for j in joints]


def register_limits(arm: torch.nn.Module, velocity_limit: Any, dtype: torch.dtype) -> None:
    """Register ``joint_lower``, ``joint_upper``, ``velocity_limit`` and ``effort_limit`` `(J,)` on ``arm``."""
    lower, upper, velocity, effort = urdf_limits(arm.urdf_tree, arm.joint_names, arm.mimic_joints)
    lower, upper = (torch.tensor(v, dtype=dtype, device="cpu") for v in (lower, upper))
    arm.register_buffer("joint_lower", lower)
    arm.register_buffer("joint_upper", upper)
    if velocity_limit is None:
        velocity_limit = torch.tensor(velocity, dtype=dtype, device="cpu")
    else:
        velocity_limit = vector(velocity_limit, "velocity_limit", arm.n_joints, dtype)
        if not bool((velocity_limit > 0).all()):
            raise ValueError(f"velocity_limit must be positive, got {velocity_limit.tolist()}")
    arm.register_buffer("velocity_limit", velocity_limit)
    arm.register_buffer("effort_limit", torch.tensor(effort, dtype=dtype, device="cpu"))


def _register_root(arm: torch.nn.Module, dtype: torch.dtype) -> None:
    """The URDF root link's pose in the base frame (where PyBullet's base goes)."""
    position = torch.zeros(3, dtype=dtype, device="cpu")
    quaternion = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=dtype, device="cpu")
    if arm.base_link != arm.root_link:
        m = fixed_transform(arm.urdf_tree.joints_between(arm.root_link, arm.base_link))  # float64
        R_inv = m[:3, :3].transpose(0, 1)
        position, quaternion = (-(R_inv @ m[:3, 3])).to(dtype), matrix_to_quaternion(R_inv).to(dtype)
    arm.register_buffer("root_position", position)
    arm.register_buffer("root_quaternion", quaternion)


def register_frames(arm: torch.nn.Module, poses: dict[str, Any], rest_posture: Any, dtype: torch.dtype) -> None:
    """Register ``rest_posture`` (default the middle of :meth:`sample_range`, else clamped into the
    limits), the base and tool poses of ``poses`` (``base_position``, ``base_quaternion``,
    ``tool_position``, ``tool_quaternion``) and the root pose on ``arm``, in this order."""
    lower, upper = arm.sample_range()
    rest = lower * 0.5 + upper * 0.5
    if rest_posture is not None:
        rest = arm.clamp(vector(rest_posture, "rest_posture", arm.n_joints, dtype))
    arm.register_buffer("rest_posture", rest.to(dtype))
    for name in ("base", "tool"):
        arm.register_buffer(f"{name}_position", vector(poses[f"{name}_position"], f"{name}_position", 3, dtype))
        arm.register_buffer(f"{name}_quaternion",
                            unit_quaternion(poses[f"{name}_quaternion"], f"{name}_quaternion", dtype))
    _register_root(arm, dtype)
