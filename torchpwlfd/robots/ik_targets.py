"""What inverse kinematics drives to zero: the full tool pose, the tool position alone, or the
position and one tool axis; and the checks, reach bound and result of a solve.

The IK core (:mod:`torchpwlfd.robots.ik`) iterates on any residual ``e (N, m)`` whose first three
entries are the position residual (m) and whose others are an orientation residual (rad), with the
Jacobian ``J (N, m, J)`` of what they measure (``e`` is target minus reached, ``J`` maps joint
velocities to the reached quantity's velocity). Three objectives:

- ``"pose"`` (m = 6): the arm's :meth:`~torchpwlfd.robots.Arm.pose_error`, ``e = (p* - p,
  log(q* q^-1))``. Needs 6 joints.
- ``"position"`` (m = 3): ``e = p* - p``, ``J = J_v`` (the linear rows). The orientation is free;
  for arms with fewer than six joints, or wherever the orientation does not matter. Needs 3 joints.
- ``"position+axis"`` (m = 5): the position and the direction of one tool axis ``u`` (a unit vector
  in the tool frame) with the roll about it free, what a 5-joint arm (SO-100/SO-101 class) can
  hold. With ``a = R u`` the axis in the world and ``d`` the target direction,

      theta = atan2(|a x d|, a . d),   r = theta (a x d) / |a x d|   (the rotation taking a onto d)
      e = (p* - p, B^T r),   J = (J_v, B^T J_w)

  where ``B (3, 2)`` is an orthonormal basis of the plane perpendicular to ``a``: ``r`` lies in that
  plane, so ``|B^T r| = theta``, and a tool rotation ``w`` moves the axis by ``w x a``, which to
  first order changes ``a x d`` by ``-(I - a a^T) w`` near alignment: the 2 rows ``B^T J_w`` (the
  component of ``w`` along ``a``, the free roll, drops out). Which basis ``B`` is taken does not
  matter: the damped least-squares step is invariant to an orthogonal change of the residual's
  coordinates. Needs 5 joints.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch

from torchpwlfd._validation import as_float_tensor, check_unit_quaternion
from torchpwlfd.robots import ik as _ik

__all__ = ["AxisObjective", "PositionObjective", "Targets", "perpendicular_basis", "resolve_targets", "reach"]

POSE, POSITION, POSITION_AXIS = "pose", "position", "position+axis"


def min_joints(kind: str) -> int:
    """Fewest joints that hold an objective in general: as many as it has residuals."""
    return {POSE: 6, POSITION: 3, POSITION_AXIS: 5}[kind]


class PositionObjective:
    """The tool position alone: ``e = p* - p`` `(N, 3)`, ``J = J_v`` `(N, 3, J)` (module docstring).
    The orientation targets it is handed are `(N, 0)`: nothing."""

    def __init__(self, arm):
        self.arm, self.n_joints = arm, arm.n_joints

    def pose_error(self, q: torch.Tensor, target_p: torch.Tensor, target_q: torch.Tensor, with_jacobian: bool = True):
        _, p, J = self.arm.pose_and_jacobian(q, with_jacobian)
        return target_p - p, (None if J is None else J[:, :3])


def perpendicular_basis(a: torch.Tensor) -> torch.Tensor:
    """`(N, 3, 2)`: two unit vectors perpendicular to each unit ``a (N, 3)`` and to each other, a
    smooth branch-free construction except across ``a_z = 0`` (Duff et al., "Building an orthonormal
    basis, revisited", JCGT 6(1), 2017)."""
    x, y, z = a.unbind(-1)
    sign = torch.where(z >= 0, 1.0, -1.0).to(a)
    k = -1.0 / (sign + z)
    b = x * y * k
    first = torch.stack([1.0 + sign * x * x * k, sign * b, -sign * x], -1)
    second = torch.stack([b, sign + y * y * k, -y], -1)
    return torch.stack([first, second], -1)


class AxisObjective:
    """The tool position and the world direction of the tool axis ``tool_axis`` `(3,)` (unit, tool
    frame): ``e`` `(N, 5)`, ``J`` `(N, 5, J)` (module docstring). The targets are the positions and
    the unit directions `(N, 3)`."""

    def __init__(self, arm, tool_axis: torch.Tensor):
        self.arm, self.n_joints, self.tool_axis = arm, arm.n_joints, tool_axis

    def pose_error(self, q: torch.Tensor, target_p: torch.Tensor, target_d: torch.Tensor, with_jacobian: bool = True):
        R, p, J = self.arm.pose_and_jacobian(q, with_jacobian)
        a = (R @ self.tool_axis.to(R).unsqueeze(-1)).squeeze(-1)
        cross = torch.linalg.cross(a, target_d)
        sin = cross.norm(dim=-1, keepdim=True)
        cos = (a * target_d).sum(-1, keepdim=True)
        angle = torch.atan2(sin, cos)
        basis = perpendicular_basis(a)
        tiny = torch.finfo(a.dtype).tiny
        # angle / sin -> 1 as the axes align; exactly opposite axes (sin = 0, cos < 0) turn by pi
        # about any perpendicular, the first basis vector.
        rotation = torch.where(sin > tiny, angle / sin.clamp_min(tiny), torch.ones_like(sin)) * cross
        rotation = torch.where((sin <= tiny) & (cos < 0), math.pi * basis[..., 0], rotation)
        e = torch.cat([target_p - p, (basis.transpose(-1, -2) @ rotation.unsqueeze(-1)).squeeze(-1)], -1)
        if J is None:
            return e, None
        return e, torch.cat([J[:, :3], basis.transpose(-1, -2) @ J[:, 3:]], 1)


@dataclass(frozen=True)
class Targets:
    """Checked IK targets.

    Attributes:
        kind: ``"pose"``, ``"position"`` or ``"position+axis"``.
        objective: what the core solves (the arm itself for a full pose).
        position: `(*B, T, 3)` float64 world tool positions, m.
        orientation: `(*B, T, K)` float64: unit quaternions (K = 4), unit directions (K = 3) or nothing (K = 0).
        out_dtype: the dtype of the results (``position``'s as given).
    """

    kind: str
    objective: Any
    position: torch.Tensor
    orientation: torch.Tensor
    out_dtype: torch.dtype


def check_joint_count(arm, kind: str, caller: str) -> None:
    """Raise where the chain has too few joints to hold ``kind`` in general, naming the objectives it can hold."""
    if arm.n_joints >= min_joints(kind):
        return
    what = {POSE: "a full pose (position and orientation)", POSITION_AXIS: "a position and a tool axis",
            POSITION: "a position"}[kind]
    hint = {
        POSE: "; pass quaternion=None for position-only IK"
              + (", or tool_axis= and axis_direction= for the position and one tool axis (free roll)"
                 if arm.n_joints >= 5 else ""),
        POSITION_AXIS: "; pass quaternion=None and no tool_axis for position-only IK",
        POSITION: "",
    }[kind]
    raise ValueError(
        f"{caller}: the chain {arm.base_link!r} -> {arm.end_link!r} has {arm.n_joints} joints; {what} needs "
        f"at least {min_joints(kind)}{hint}"
    )


def _directions(axis_direction: Any, shape: torch.Size, device: torch.device) -> torch.Tensor:
    direction = as_float_tensor(axis_direction, "axis_direction", dtype=torch.float64, device=device)
    if direction.shape != shape:
        raise ValueError(f"axis_direction must have shape (*B, T, 3) = {tuple(shape)} to match position, "
                         f"got {tuple(direction.shape)}")
    norm = direction.norm(dim=-1, keepdim=True)
    if bool((norm == 0).any()):
        raise ValueError("axis_direction must hold non-zero directions (they are normalised); some are zero")
    return direction / norm


def tool_axis_tensor(tool_axis: Any) -> torch.Tensor:
    """``tool_axis`` as a unit float64 `(3,)` CPU tensor (normalised; zero is refused)."""
    axis = as_float_tensor(tool_axis, "tool_axis", dtype=torch.float64, device="cpu")
    if tuple(axis.shape) != (3,):
        raise ValueError(f"tool_axis must have shape (3,) (a direction in the tool frame), got {tuple(axis.shape)}")
    norm = axis.norm()
    if float(norm) == 0.0:
        raise ValueError("tool_axis must be a non-zero direction in the tool frame, got (0, 0, 0)")
    return axis / norm


def _kind(quaternion: Any, tool_axis: Any, axis_direction: Any) -> str:
    if (tool_axis is None) != (axis_direction is None):
        raise ValueError("tool_axis (3,) and axis_direction (*B, T, 3) go together: give both or neither")
    if tool_axis is not None and quaternion is not None:
        raise ValueError("give either quaternion (a full pose) or tool_axis with axis_direction (position and "
                         "one tool axis), not both")
    if tool_axis is not None:
        return POSITION_AXIS
    return POSE if quaternion is not None else POSITION


def resolve_targets(arm, position: Any, quaternion: Any, tool_axis: Any, axis_direction: Any, caller: str) -> Targets:
    """Check IK targets and pick the objective: a full pose where ``quaternion`` `(*B, T, 4)` is
    given, the position and a tool axis where ``tool_axis`` `(3,)` and ``axis_direction``
    `(*B, T, 3)` are, else the position alone.

    Raises:
        ValueError: bad shapes, NaN/Inf, non-unit quaternions, zero directions, both a quaternion
            and a tool axis, too few joints for the objective (naming the ones the arm can hold).
    """
    kind = _kind(quaternion, tool_axis, axis_direction)
    check_joint_count(arm, kind, caller)
    position = as_float_tensor(position, "position")
    out_dtype = position.dtype
    position = position.to(torch.float64)
    if position.dim() < 2 or position.shape[-1] != 3:
        raise ValueError(f"position must have shape (*B, T, 3), got {tuple(position.shape)}")
    if position.shape[-2] == 0:
        raise ValueError("position must hold at least one pose (T >= 1)")
    if kind == POSE:
        orientation = as_float_tensor(quaternion, "quaternion", dtype=torch.float64, device=position.device)
        if orientation.shape[:-1] != position.shape[:-1] or orientation.shape[-1] != 4:
            raise ValueError(
                f"quaternion must have shape (*B, T, 4) = {tuple(position.shape[:-1]) + (4,)} to match "
                f"position, got {tuple(orientation.shape)}"
            )
        return Targets(kind, arm, position, check_unit_quaternion(orientation, "quaternion"), out_dtype)
    if kind == POSITION_AXIS:
        orientation = _directions(axis_direction, position.shape, position.device)
        return Targets(kind, AxisObjective(arm, tool_axis_tensor(tool_axis)), position, orientation, out_dtype)
    orientation = position.new_zeros(position.shape[:-1] + (0,))
    return Targets(kind, PositionObjective(arm), position, orientation, out_dtype)


def reach(arm) -> float:
    """An upper bound (m) on the distance of the tool point from ``base_link``'s origin: the lengths
    of the chain's segments (base -> joint 1 -> ... -> joint J -> tool point, constant under revolute
    motion) plus the travel of every prismatic joint; inf for an unlimited prismatic joint."""
    kinematics = arm.kinematics(torch.float64, "cpu")
    zero = torch.zeros(1, arm.n_joints, dtype=torch.float64, device="cpu")
    R_end, p_end, _ = kinematics(zero, with_jacobian=False)
    _, origins = kinematics.joint_frames(zero)
    tool = p_end[0] + R_end[0] @ arm.tool_position.to(device="cpu", dtype=torch.float64)
    points = torch.cat([origins.new_zeros(1, 3), origins[0], tool.unsqueeze(0)])
    length = float((points[1:] - points[:-1]).norm(dim=-1).sum())
    for kind, lower, upper in zip(arm.joint_types, arm.joint_lower.tolist(), arm.joint_upper.tolist()):
        if kind == "prismatic":
            length += max(abs(lower), abs(upper))
    return length


#: Targets further from the base than this many times the arm's reach are not a reach problem but
#: (nearly always) a unit one: millimetres fitted as metres put them ~1000x out, centimetres ~100x.
IMPLAUSIBLE_REACH = 10.0


def unit_hint(arm, target_p: torch.Tensor) -> str:
    """A sentence naming the likely unit mistake where a target of ``target_p (..., 3)`` (world, m)
    lies beyond :data:`IMPLAUSIBLE_REACH` times the arm's :func:`reach` from its base, else ``""``."""
    distance = float((target_p - arm.base_position.to(target_p)).norm(dim=-1).max())
    bound = reach(arm)
    if not (math.isfinite(bound) and bound > 0 and distance > IMPLAUSIBLE_REACH * bound):
        return ""
    return (f"; the targets lie up to {distance:.3g} m from the arm's base, {distance / bound:.0f}x its reach "
            f"({bound:.3g} m, the sum of its link lengths): are the positions in metres (not millimetres)?")


def ik_result(arm, q: torch.Tensor, e: torch.Tensor, batch: tuple[int, ...], T: int, times: Any,
              tolerance: tuple[float, float], targets: Targets):
    """The :class:`~torchpwlfd.robots.IKResult` of ``q (n, T, J)`` and its residual ``e (n, T, m)``;
    logs a warning (with :func:`unit_hint`) where poses are unreachable."""
    out_dtype = targets.out_dtype
    position_error = e[..., :3].norm(dim=-1).reshape(*batch, T)
    if targets.kind == POSITION:
        orientation_error = torch.full_like(position_error, math.nan)  # not constrained
        reachable = position_error <= tolerance[0]
    else:
        orientation_error = e[..., 3:].norm(dim=-1).reshape(*batch, T)
        reachable = (position_error <= tolerance[0]) & (orientation_error <= tolerance[1])
    q = q.reshape(*batch, T, arm.n_joints)
    if T > 1:
        max_joint_step = (q[..., 1:, :] - q[..., :-1, :]).abs().amax(dim=(-1, -2))
    else:
        max_joint_step = torch.zeros(batch, dtype=q.dtype, device=q.device)
    joint_velocity = velocity_violations = None
    velocity_limit = arm.velocity_limit.to(q)
    if times is not None:
        joint_velocity, velocity_violations = _ik.joint_velocity(q, times, batch, T, velocity_limit)
    if not bool(reachable.all()):
        _ik.logger.warning(
            "inverse_kinematics: %d of %d poses are unreachable (position error up to %.3g m)%s",
            int((~reachable).sum()), reachable.numel(), float(position_error.max()), unit_hint(arm, targets.position),
        )
    return _ik.IKResult(
        q=q.to(out_dtype),
        position_error=position_error.to(out_dtype),
        orientation_error=orientation_error.to(out_dtype),
        reachable=reachable,
        max_joint_step=max_joint_step.to(out_dtype),
        position_tolerance=float(tolerance[0]),
        orientation_tolerance=float(tolerance[1]),
        joint_velocity=None if joint_velocity is None else joint_velocity.to(out_dtype),
        velocity_limit=velocity_limit.to(out_dtype),
        velocity_violations=velocity_violations,
        objective=targets.kind,
    )
