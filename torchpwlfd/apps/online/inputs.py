"""The robot's measurements a tick takes: its tool pose and its joints (NaN: reported, not used)."""

from __future__ import annotations

from typing import Any

import torch

from torchpwlfd._validation import as_float_tensor, check_last_dim
from torchpwlfd.apps.online.results import LoopEvent

__all__ = ["read_current_pose", "read_current_joints"]


def read_current_pose(current_pose: Any, events: list[LoopEvent]) -> tuple[torch.Tensor, torch.Tensor] | None:
    """The measured ``(position (3,) m, unit quaternion (4,) xyzw)``, ``None`` when not given or NaN.

    Raises:
        TypeError: not a pair. ValueError: wrong sizes or a quaternion not of unit norm.
    """
    if current_pose is None:
        return None
    if not isinstance(current_pose, (tuple, list)) or len(current_pose) != 2:
        raise TypeError("current_pose must be a (position (3,), quaternion (4,)) pair")
    p = as_float_tensor(current_pose[0], "current_pose[0]", dtype=torch.float64, allow_nan=True).reshape(-1)
    q = as_float_tensor(current_pose[1], "current_pose[1]", dtype=torch.float64, allow_nan=True).reshape(-1)
    if p.numel() != 3 or q.numel() != 4:
        raise ValueError("current_pose must be a (position (3,), quaternion (4,)) pair")
    if torch.isnan(p).any() or torch.isnan(q).any():
        events.append(LoopEvent("nan_observation", None, "current pose holds NaN: not used"))
        return None
    norm = float(q.norm())
    if abs(norm - 1) > 1e-3:
        raise ValueError(f"current_pose[1] must be a unit quaternion (xyzw), norm {norm:.6g}")
    return p, q / norm


def read_current_joints(current_joints: Any, robot: Any, events: list[LoopEvent]) -> torch.Tensor | None:
    """The measured joints `(J,)` rad clamped to ``robot``'s limits, ``None`` when not given or NaN.

    Raises:
        ValueError: not ``robot.n_joints`` values.
    """
    if current_joints is None:
        return None
    q = as_float_tensor(current_joints, "current_joints", dtype=torch.float64, allow_nan=True).reshape(-1)
    check_last_dim(q, "current_joints", robot.n_joints)
    if torch.isnan(q).any():
        events.append(LoopEvent("nan_observation", None, "current joints hold NaN: not used"))
        return None
    lower, upper = robot.joint_lower.to(q), robot.joint_upper.to(q)
    return torch.maximum(torch.minimum(q, upper), lower)
