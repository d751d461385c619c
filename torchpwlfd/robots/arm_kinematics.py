"""The kinematics of an :class:`~torchpwlfd.robots.Arm`: forward kinematics, the Jacobian, the pose
residual the IK core drives to zero, joint checks and limits.

:class:`ArmKinematics` is a mixin of :class:`~torchpwlfd.robots.Arm` (an ``nn.Module``): it reads
the arm's buffers (``joint_lower``, ``base_position``, ...) and its parsed tree, and owns the
per-(dtype, device) copies of the chain (``_chains``, ``_kinematics``) and of the base and tool
frames (``_frame_cache``) that :meth:`Arm.__init__ <torchpwlfd.robots.Arm>` creates. Poses are
world poses of the tool frame, ``T_world_tool(q) = T_world_base T_base_end(q) T_end_tool``.
"""

from __future__ import annotations

import math
import os
from typing import Any

import pytorch_kinematics as pk
import torch

from torchpwlfd._validation import as_float_tensor
from torchpwlfd.orientation import (
    matrix_to_quaternion,
    quaternion_inverse,
    quaternion_log,
    quaternion_multiply,
    quaternion_to_matrix,
)
from torchpwlfd.robots.arm_builder import build_chain
from torchpwlfd.robots.ik import allocating_on
from torchpwlfd.robots.serial import SerialKinematics, _skew
from torchpwlfd.robots.urdf_tree import URDFTree

__all__ = ["ArmKinematics"]


class ArmKinematics:
    """Forward kinematics, Jacobian, pose residual and joint checks of a serial arm (a mixin of
    :class:`~torchpwlfd.robots.Arm`, whose docstring lists the attributes and buffers read here)."""

    urdf_path: str
    base_link: str
    root_link: str
    end_link: str
    n_joints: int
    joint_names: list[str]
    joint_types: list[str]
    joint_lower: torch.Tensor
    joint_upper: torch.Tensor
    base_position: torch.Tensor
    base_quaternion: torch.Tensor
    tool_position: torch.Tensor
    tool_quaternion: torch.Tensor
    _tree: URDFTree
    _chains: dict
    _kinematics: dict
    _frame_cache: dict

    def sample_range(self) -> tuple[torch.Tensor, torch.Tensor]:
        """`(J,)`, `(J,)`: the joint limits, with +-pi (revolute) or +-1 m (prismatic) for unlimited joints;
        where restarts are drawn and what the joint-range distance is normalised by."""
        default = torch.tensor(
            [1.0 if kind == "prismatic" else math.pi for kind in self.joint_types],
            dtype=self.joint_lower.dtype, device=self.joint_lower.device,
        )
        lower = torch.where(torch.isfinite(self.joint_lower), self.joint_lower, -default)
        upper = torch.where(torch.isfinite(self.joint_upper), self.joint_upper, default)
        return lower, upper

    def chain(self, dtype: torch.dtype = torch.float64, device: torch.device | str = "cpu") -> pk.SerialChain:
        """The pytorch-kinematics serial chain (``base_link`` to ``end_link``) on ``device``, built from
        the validated tree (:attr:`urdf_tree`). pytorch-kinematics keeps origins in float32 and knows
        no mimic joints (they are independent joints there); the arm's own FK, Jacobian and IK do not use it."""
        key = (dtype, torch.device(device))
        if key not in self._chains:
            with allocating_on("cpu"):
                chain = build_chain(self._tree, self.base_link, self.root_link, self.end_link)
                self._chains[key] = chain.to(dtype=dtype, device=key[1])
        return self._chains[key]

    def kinematics(self, dtype: torch.dtype = torch.float64, device: torch.device | str = "cpu") -> SerialKinematics:
        """The chain's :class:`SerialKinematics` on ``device`` (what every FK and Jacobian here
        evaluates), composed in float64 from the URDF text."""
        key = (dtype, torch.device(device))
        if key not in self._kinematics:
            with allocating_on(key[1]):
                self._kinematics[key] = SerialKinematics(self._tree, self.base_link, self.end_link, dtype, key[1])
        return self._kinematics[key]

    def check_joints(self, q: Any, name: str = "q") -> torch.Tensor:
        """``q`` as a float tensor whose last dimension is `J`.

        Raises:
            ValueError: the last dimension is not `J` (naming ``name`` and the joints), NaN/Inf.
            TypeError: non-numeric input.
        """
        q = as_float_tensor(q, name)
        if q.dim() == 0 or q.shape[-1] != self.n_joints:
            raise ValueError(
                f"{name} must have last dimension {self.n_joints} (J, the joints {self.joint_names} of "
                f"{os.path.basename(self.urdf_path)}), got shape {tuple(q.shape)}"
            )
        return q

    def _frames(self, like: torch.Tensor):
        """Base and tool rotations/positions in ``like``'s dtype and device.

        Kept between calls (every IK iteration needs them) and recomputed when a buffer is
        replaced (``.to()``) or changed in place (its version counter moves)."""
        buffers = (self.base_quaternion, self.base_position, self.tool_quaternion, self.tool_position)
        key = (like.dtype, like.device, tuple((id(b), b._version) for b in buffers))
        cached = self._frame_cache.get((like.dtype, like.device))
        if cached is not None and cached[0] == key:
            return cached[1]
        kw = dict(dtype=like.dtype, device=like.device)
        frames = (
            quaternion_to_matrix(self.base_quaternion.to(**kw)),
            self.base_position.to(**kw),
            quaternion_to_matrix(self.tool_quaternion.to(**kw)),
            self.tool_position.to(**kw),
        )
        self._frame_cache[(like.dtype, like.device)] = (key, frames)
        return frames

    def pose_and_jacobian(self, q: torch.Tensor, with_jacobian: bool = True):
        """World tool pose and geometric Jacobian for ``q (N, J)``, one kinematics pass.

        Returns ``R (N, 3, 3)``, ``p (N, 3)`` and ``J (N, 6, J)`` (rows: linear velocity of the
        tool point, angular velocity, both in the world frame), or ``J = None``.
        """
        R_e, p_e, J = self.kinematics(q.dtype, q.device)(q, with_jacobian)
        R_b, p_b, R_t, p_t = self._frames(q)
        offset = R_e @ p_t  # tool point relative to the end link, base frame
        R = R_b @ R_e @ R_t
        p = p_b + (R_b @ (p_e + offset).unsqueeze(-1)).squeeze(-1)
        if J is not None:
            # v_tool = v_end + w x offset = J_v qdot - skew(offset) J_w qdot; then rotate to world.
            J_v = J[:, :3] - _skew(offset) @ J[:, 3:]
            J = torch.cat([R_b @ J_v, R_b @ J[:, 3:]], dim=1)
        return R, p, J

    def pose_error(self, q: torch.Tensor, target_p: torch.Tensor, target_q: torch.Tensor, with_jacobian: bool = True):
        """Pose residual ``e (N, 6)`` = (target - reached position, world rotation vector
        ``log(q_target q^-1)``) and the Jacobian (or None) at ``q (N, J)``."""
        R, p, J = self.pose_and_jacobian(q, with_jacobian)
        rotation = quaternion_log(quaternion_multiply(target_q, quaternion_inverse(matrix_to_quaternion(R))))
        return torch.cat([target_p - p, rotation], dim=-1), J

    def flange_goal(self, target_p: torch.Tensor, target_q: torch.Tensor) -> torch.Tensor:
        """`(N, 4, 4)` goals of ``end_link`` in the base frame for world tool poses:
        ``T_base_end = T_world_base^-1 T_world_tool T_end_tool^-1`` (what pytorch-kinematics' IK solves for)."""
        R_b, p_b, R_t, p_t = self._frames(target_p)
        R_e = R_b.transpose(-1, -2) @ quaternion_to_matrix(target_q) @ R_t.transpose(-1, -2)
        p_e = (R_b.transpose(-1, -2) @ (target_p - p_b).unsqueeze(-1)).squeeze(-1) - (R_e @ p_t.unsqueeze(-1)).squeeze(-1)
        goal = torch.eye(4, dtype=target_p.dtype, device=target_p.device).repeat(target_p.shape[0], 1, 1)
        goal[:, :3, :3], goal[:, :3, 3] = R_e, p_e
        return goal

    def forward_kinematics(self, q: Any) -> tuple[torch.Tensor, torch.Tensor]:
        """World pose of the tool frame.

        Args:
            q: `(*B, T, J)` (any leading shape) joint positions (rad; m for prismatic joints).

        Returns:
            ``position`` `(*B, T, 3)` m and ``quaternion`` `(*B, T, 4)` unit xyzw, in ``q``'s dtype
            and device (computed in float64).

        Raises:
            ValueError: last dimension not `J`, NaN/Inf.
            TypeError: non-numeric ``q``.
        """
        q = self.check_joints(q)
        flat = q.reshape(-1, self.n_joints).to(torch.float64)
        R, p, _ = self.pose_and_jacobian(flat, with_jacobian=False)
        lead = q.shape[:-1]
        return p.reshape(*lead, 3).to(q.dtype), matrix_to_quaternion(R).reshape(*lead, 4).to(q.dtype)

    def jacobian(self, q: Any) -> torch.Tensor:
        """Geometric Jacobian of the tool frame in the world frame.

        Args:
            q: `(..., J)` joint positions.

        Returns:
            `(..., 6, J)`: rows 0-2 map joint velocities to the tool point's linear velocity (m/s),
            rows 3-5 to the angular velocity (rad/s), both in world coordinates.
        """
        q = self.check_joints(q)
        _, _, J = self.pose_and_jacobian(q.reshape(-1, self.n_joints).to(torch.float64))
        return J.reshape(*q.shape[:-1], 6, self.n_joints).to(q.dtype)

    def clamp(self, q: Any) -> torch.Tensor:
        """``q (..., J)`` clamped into the joint limits (a new tensor)."""
        q = self.check_joints(q)
        return torch.maximum(torch.minimum(q, self.joint_upper.to(q)), self.joint_lower.to(q))

    def within_limits(self, q: Any, atol: float = 0.0) -> torch.Tensor:
        """`(...)` bool: every joint of ``q (..., J)`` lies within ``[lower - atol, upper + atol]``."""
        q = self.check_joints(q)
        return ((q >= self.joint_lower.to(q) - atol) & (q <= self.joint_upper.to(q) + atol)).all(-1)
