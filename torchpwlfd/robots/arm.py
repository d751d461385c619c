"""Any serial arm of a URDF: forward kinematics, Jacobian and batched inverse kinematics.

The URDF is parsed and validated in float64 by :mod:`torchpwlfd.robots.urdf_tree` (the standard
library's XML parser; see there why not pytorch-kinematics'), and the chain from ``base_link`` to
``end_link`` is evaluated by :class:`~torchpwlfd.robots.serial.SerialKinematics`: revolute,
continuous and prismatic joints are the arm's joints, fixed joints are folded into the link
transforms, and mimic joints of the chain follow their master (they are not arm joints; PyBullet
replays set them too). A pytorch-kinematics chain (:meth:`Arm.chain`) is still built, from the
validated tree, for code that asks for one; nothing the arm computes depends on it. Poses are
always world poses of the tool frame:

    T_world_tool(q) = T_world_base  T_base_end(q)  T_end_tool

where ``base`` is ``base_link`` (default the URDF's root link) placed at ``base_position``,
``base_quaternion``, and ``tool`` is a fixed offset from ``end_link``. Quaternions are xyzw (see
:mod:`torchpwlfd.orientation`); pytorch-kinematics' wxyz is never exposed. The inverse kinematics is
:mod:`torchpwlfd.robots.ik`.
"""

from __future__ import annotations

import math
import os
from typing import Any, Mapping

import pytorch_kinematics as pk
import torch

from torchpwlfd._validation import as_float_tensor, check_unit_quaternion
from torchpwlfd.orientation import (
    matrix_to_quaternion,
    quaternion_inverse,
    quaternion_log,
    quaternion_multiply,
    quaternion_to_matrix,
)
from torchpwlfd.robots import ik as _ik
from torchpwlfd.robots import ik_targets as _targets
from torchpwlfd.robots.ik import allocating_on
from torchpwlfd.robots.serial import SerialKinematics, _skew, fixed_transform
from torchpwlfd.robots.urdf import PyBulletURDF, pybullet_urdf, quiet_urdf_parser, read_urdf
from torchpwlfd.robots.urdf_tree import MOVABLE, URDFTree, parse_urdf_tree

__all__ = ["Arm", "SerialKinematics"]

def _vector(value: Any, name: str, size: int, dtype: torch.dtype) -> torch.Tensor:
    if value is None:
        return torch.zeros(size, dtype=dtype, device="cpu")
    tensor = as_float_tensor(value, name, dtype=dtype)
    if tuple(tensor.shape) != (size,):
        raise ValueError(f"{name} must have shape ({size},), got {tuple(tensor.shape)}")
    return tensor.detach().clone()


def _unit_quaternion(value: Any, name: str, dtype: torch.dtype) -> torch.Tensor:
    if value is None:
        return torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=dtype, device="cpu")
    tensor = as_float_tensor(value, name, dtype=dtype)
    if tuple(tensor.shape) != (4,):
        raise ValueError(f"{name} must have shape (4,) xyzw, got {tuple(tensor.shape)}")
    return check_unit_quaternion(tensor, name).detach().clone()


def _check_links(tree: URDFTree, end_link: str, base_link: str | None) -> str:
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


class Arm(torch.nn.Module):
    """A serial arm of a URDF from ``base_link`` to ``end_link`` (see the module docstring).

    Build it with :meth:`from_urdf` (or a preset: :class:`~torchpwlfd.robots.IIWA`,
    :func:`~torchpwlfd.robots.panda`, :func:`~torchpwlfd.robots.adam`).

    Attributes:
        urdf_path: the URDF file (absolute path).
        end_link, base_link: the chain's end and base links (``end_effector_link`` is ``end_link``).
        joint_names: the `J` joint names, base to end; ``n_joints`` is `J`.
        joint_types: ``"revolute"``, ``"continuous"`` or ``"prismatic"`` per joint.
        link_names: every link of the URDF.
        mimic_joints: ``(name, master, multiplier, offset)`` for each mimic joint of the chain:
            ``q_name = multiplier * q_master + offset`` (the master an arm joint; not in ``joint_names``).
        package_dirs: ``{package: directory}`` for ``package://`` mesh URIs (PyBullet only).

    Buffers (``.to()`` moves them): ``joint_lower``, ``joint_upper`` `(J,)` (rad or m; +-inf for an
    unlimited continuous joint), ``velocity_limit``, ``effort_limit`` `(J,)`, ``rest_posture`` `(J,)`
    (the null-space pull's target for arms with more than six joints), ``base_position``,
    ``base_quaternion``, ``tool_position``, ``tool_quaternion``, ``root_position``,
    ``root_quaternion`` (the URDF root link in the base frame; identity unless ``base_link`` is set).
    """

    joint_lower: torch.Tensor
    joint_upper: torch.Tensor
    velocity_limit: torch.Tensor
    effort_limit: torch.Tensor
    rest_posture: torch.Tensor
    base_position: torch.Tensor
    base_quaternion: torch.Tensor
    tool_position: torch.Tensor
    tool_quaternion: torch.Tensor
    root_position: torch.Tensor
    root_quaternion: torch.Tensor

    def __init__(
        self,
        urdf_path: str | os.PathLike,
        end_link: str,
        base_link: str | None = None,
        *,
        base_position: Any = None,
        base_quaternion: Any = None,
        tool_position: Any = None,
        tool_quaternion: Any = None,
        package_dirs: Mapping[str, str | os.PathLike] | None = None,
        velocity_limit: Any = None,
        rest_posture: Any = None,
        dtype: torch.dtype = torch.float64,
    ):
        super().__init__()
        if not isinstance(end_link, str):
            raise TypeError(f"end_link must be a link name (str), got {type(end_link).__name__}")
        if base_link is not None and not isinstance(base_link, str):
            raise TypeError(f"base_link must be a link name (str) or None, got {type(base_link).__name__}")
        self.urdf_path = os.path.abspath(os.fspath(urdf_path))
        self._urdf = read_urdf(self.urdf_path)
        self._tree = parse_urdf_tree(self._urdf, "urdf_path")
        root = _check_links(self._tree, end_link, base_link)
        self.end_link, self.base_link, self.root_link = end_link, base_link or root, root
        self.package_dirs = {str(k): os.fspath(v) for k, v in (package_dirs or {}).items()}
        self.link_names = list(self._tree.links)
        # pytorch-kinematics chains are not nn.Modules; one copy per (dtype, device) in use.
        self._chains: dict[tuple[torch.dtype, torch.device], pk.SerialChain] = {}
        self._kinematics: dict[tuple[torch.dtype, torch.device], SerialKinematics] = {}
        serial = self.kinematics(torch.float64, "cpu")
        self.joint_names: list[str] = list(serial.joint_names)
        self.n_joints = len(self.joint_names)
        if self.n_joints == 0:
            raise ValueError(f"end_link {end_link!r}: the chain from {self.base_link!r} has no movable joint")
        self.joint_types = [self._tree.joint(name).type for name in self.joint_names]
        # (mimic joint, master, multiplier, offset): chain joints that follow an arm joint
        self.mimic_joints = tuple((name, *relation) for name, relation in serial.mimics.items())
        self._register_limits(velocity_limit, dtype)
        rest = self.sample_range()[0] * 0.5 + self.sample_range()[1] * 0.5
        if rest_posture is not None:
            rest = self.clamp(_vector(rest_posture, "rest_posture", self.n_joints, dtype))
        self.register_buffer("rest_posture", rest.to(dtype))
        self.register_buffer("base_position", _vector(base_position, "base_position", 3, dtype))
        self.register_buffer("base_quaternion", _unit_quaternion(base_quaternion, "base_quaternion", dtype))
        self.register_buffer("tool_position", _vector(tool_position, "tool_position", 3, dtype))
        self.register_buffer("tool_quaternion", _unit_quaternion(tool_quaternion, "tool_quaternion", dtype))
        self._register_root(dtype)
        self._frame_cache: dict[tuple[torch.dtype, torch.device], tuple] = {}
        self._pybullet: PyBulletURDF | None = None

    @classmethod
    def from_urdf(
        cls,
        urdf_path: str | os.PathLike,
        end_link: str,
        base_link: str | None = None,
        *,
        base_position: Any = None,
        base_quaternion: Any = None,
        tool_position: Any = None,
        tool_quaternion: Any = None,
        package_dirs: Mapping[str, str | os.PathLike] | None = None,
        velocity_limit: Any = None,
        rest_posture: Any = None,
        dtype: torch.dtype = torch.float64,
    ) -> "Arm":
        """The serial arm of ``urdf_path`` from ``base_link`` to ``end_link``.

        Args:
            urdf_path: the URDF file. Meshes are not needed (kinematics ignores them; PyBullet
                drops those it cannot find, with one warning).
            end_link: the link whose frame (times the tool offset) is the tool frame.
            base_link: the link the arm is mounted on; default the URDF's root link. The joints
                between the root and ``base_link`` must be fixed.
            base_position: `(3,)` world position (m) of ``base_link``; default the origin.
            base_quaternion: `(4,)` xyzw world orientation of ``base_link``; default identity.
            tool_position: `(3,)` tool frame position (m) in the ``end_link`` frame; default zero.
            tool_quaternion: `(4,)` xyzw tool orientation in the ``end_link`` frame; default identity.
            package_dirs: ``{package name: directory}`` resolving ``package://name/...`` mesh URIs.
            velocity_limit: `(J,)` positive joint velocity limits replacing the URDF's.
            rest_posture: `(J,)` rest posture of the null-space pull (arms with more than six
                joints); default the middle of the joint ranges.
            dtype: dtype of the buffers (default float64).

        Returns:
            An :class:`Arm`.

        Raises:
            ValueError: no file at ``urdf_path`` or not a URDF; a malformed joint tree (a link with
                two parents, a missing link, a closed loop, a non-finite origin, a zero axis, an
                unknown joint type, a bad ``<mimic>``: :mod:`torchpwlfd.robots.urdf_tree`, the
                message names the joint or link); ``end_link`` / ``base_link`` not links of it (the
                message lists the links); ``base_link`` not below the root on the way to
                ``end_link`` or attached through movable joints; no movable joint in the chain; a
                floating or planar joint in the chain, or a mimic joint of the chain whose master is
                outside it; bad shapes, NaN, non-unit quaternions, non-positive velocity limits.
            TypeError: link names that are not strings, non-numeric poses.
        """
        return Arm(
            urdf_path, end_link, base_link, base_position=base_position, base_quaternion=base_quaternion,
            tool_position=tool_position, tool_quaternion=tool_quaternion, package_dirs=package_dirs,
            velocity_limit=velocity_limit, rest_posture=rest_posture, dtype=dtype,
        )

    # ------------------------------------------------------------------ construction helpers
    def _build_chain(self) -> pk.SerialChain:
        # pytorch-kinematics allocates on the default device; the chain is built on the CPU and moved.
        # It reads the validated tree's minimal URDF, so tags its parser refuses never reach it.
        with allocating_on("cpu"), quiet_urdf_parser():
            root = "" if self.base_link == self.root_link else self.base_link
            return pk.build_serial_chain_from_urdf(self._tree.kinematic_text(), self.end_link, root)

    def _urdf_limits(self) -> tuple[list[float], list[float], list[float], list[float]]:
        """lower, upper, velocity, effort of the arm's joints from the URDF; a mimic joint's range,
        mapped through its relation, narrows its master's."""
        joints = [self._tree.joint(name) for name in self.joint_names]
        lower, upper = [j.lower for j in joints], [j.upper for j in joints]
        for name, master, multiplier, offset in self.mimic_joints:
            mimic, i = self._tree.joint(name), self.joint_names.index(master)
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

    def _register_limits(self, velocity_limit: Any, dtype: torch.dtype) -> None:
        lower, upper, velocity, effort = self._urdf_limits()
        lower, upper = (torch.tensor(v, dtype=dtype, device="cpu") for v in (lower, upper))
        self.register_buffer("joint_lower", lower)
        self.register_buffer("joint_upper", upper)
        if velocity_limit is None:
            velocity_limit = torch.tensor(velocity, dtype=dtype, device="cpu")
        else:
            velocity_limit = _vector(velocity_limit, "velocity_limit", self.n_joints, dtype)
            if not bool((velocity_limit > 0).all()):
                raise ValueError(f"velocity_limit must be positive, got {velocity_limit.tolist()}")
        self.register_buffer("velocity_limit", velocity_limit)
        self.register_buffer("effort_limit", torch.tensor(effort, dtype=dtype, device="cpu"))

    def _register_root(self, dtype: torch.dtype) -> None:
        """The URDF root link's pose in the base frame (where PyBullet's base goes)."""
        position = torch.zeros(3, dtype=dtype, device="cpu")
        quaternion = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=dtype, device="cpu")
        if self.base_link != self.root_link:
            m = fixed_transform(self._tree.joints_between(self.root_link, self.base_link))  # float64
            R_inv = m[:3, :3].transpose(0, 1)
            position, quaternion = (-(R_inv @ m[:3, 3])).to(dtype), matrix_to_quaternion(R_inv).to(dtype)
        self.register_buffer("root_position", position)
        self.register_buffer("root_quaternion", quaternion)

    def extra_repr(self) -> str:
        return (
            f"urdf={os.path.basename(self.urdf_path)!r}, base_link={self.base_link!r}, end_link={self.end_link!r}, "
            f"n_joints={self.n_joints}, base_position={self.base_position.tolist()}, "
            f"tool_position={self.tool_position.tolist()}"
        )

    @property
    def end_effector_link(self) -> str:
        """The chain's end link (the tool frame is it times the tool offset)."""
        return self.end_link

    @property
    def urdf_tree(self) -> URDFTree:
        """The parsed, validated joint tree of the URDF (float64)."""
        return self._tree

    def pybullet_urdf(self) -> PyBulletURDF:
        """The URDF prepared for PyBullet (meshes resolved through ``package_dirs``, missing ones dropped
        with one warning); computed once."""
        if self._pybullet is None:
            self._pybullet = pybullet_urdf(self.urdf_path, self.package_dirs)
        return self._pybullet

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

    # ------------------------------------------------------------------ kinematics
    def chain(self, dtype: torch.dtype = torch.float64, device: torch.device | str = "cpu") -> pk.SerialChain:
        """The pytorch-kinematics serial chain (``base_link`` to ``end_link``) on ``device``, built from
        the validated tree (:attr:`urdf_tree`). pytorch-kinematics keeps origins in float32 and knows
        no mimic joints (they are independent joints there); the arm's own FK, Jacobian and IK do not use it."""
        key = (dtype, torch.device(device))
        if key not in self._chains:
            with allocating_on("cpu"):
                self._chains[key] = self._build_chain().to(dtype=dtype, device=key[1])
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

    # ------------------------------------------------------------------ inverse kinematics
    def ik_step(
        self, like: torch.Tensor, damping: float = 1e-6, lm_damping: float = 0.1, max_step: float = 0.5,
        null_space_gain: float = 0.01, position_tolerance: float = 1e-3,
    ) -> _ik.IKStep:
        """The settings of one step of the IK core (:mod:`torchpwlfd.robots.ik`) in ``like``'s dtype and device;
        the null-space pull acts in full above 10x the position tolerance."""
        return _ik.IKStep(
            lower=self.joint_lower.to(like), upper=self.joint_upper.to(like), rest=self.rest_posture.to(like),
            damping=damping, lm_damping=lm_damping, max_step=max_step, null_space_gain=null_space_gain,
            null_space_scale=10 * position_tolerance,
        )

    def track(
        self,
        q: Any,
        position: Any,
        quaternion: Any = None,
        *,
        iterations: int = 4,
        position_tolerance: float = 1e-3,
        orientation_tolerance: float = 1e-2,
        damping: float = 1e-6,
        lm_damping: float = 0.1,
        max_step: float = 0.5,
        null_space_gain: float = 0.0,
        return_residual: bool = False,
        tool_axis: Any = None,
        axis_direction: Any = None,
    ) -> tuple[torch.Tensor, ...]:
        """A few warm-started steps of the IK core from ``q`` (e.g. the previous solution), no restarts.

        Each pose stops once within ``0.1 x`` the tolerances; at most ``iterations`` steps. No
        null-space pull by default: a warm start that already meets its pose stays exactly where it
        is, so re-solving an unchanged horizon (a repeated control tick) returns the same joints.

        Args:
            q: `(N, J)` start configurations (clamped into the limits).
            position: `(N, 3)` world tool positions, m.
            quaternion: `(N, 4)` unit xyzw; None: the position alone (or, with ``tool_axis``, the
                position and one tool axis), as for :meth:`inverse_kinematics`.
            iterations: most steps.
            position_tolerance, orientation_tolerance: m, rad; each pose stops within 0.1x them.
            damping, lm_damping, max_step, null_space_gain: as for :meth:`inverse_kinematics`.
            return_residual: also return the residual ``e (N, m)`` at ``q``: target - reached
                position (m) and (full pose, ``m = 6``) the world rotation vector
                ``log(q_target q_reached^-1)`` (rad), from which the reached poses follow without
                another forward-kinematics pass; ``m = 3`` (position) or 5 (position and axis).
            tool_axis, axis_direction: `(3,)` and `(N, 3)`, as for :meth:`inverse_kinematics`.

        Returns:
            ``q (N, J)`` inside the limits, ``position_error (N,)`` m, ``orientation_error (N,)`` rad
            (float64; NaN for the position alone), and with ``return_residual`` ``e (N, m)``.

        Raises:
            ValueError: shapes that do not agree, too few joints for the objective, NaN.
        """
        q = self.clamp(self.check_joints(q).to(torch.float64))
        position = as_float_tensor(position, "position", device=q.device)
        if q.dim() != 2 or tuple(position.shape) != (q.shape[0], 3):
            raise ValueError(
                f"track: q (N, J) and position (N, 3) must agree, got {tuple(q.shape)}, {tuple(position.shape)}"
            )
        targets = _targets.resolve_targets(self, position, quaternion, tool_axis, axis_direction, "track")
        position, orientation = targets.position, targets.orientation
        step = self.ik_step(q, damping, lm_damping, max_step, null_space_gain, position_tolerance)
        converged = (0.1 * position_tolerance, 0.1 * orientation_tolerance)
        with torch.no_grad():
            q, e = _ik.solve(targets.objective, q, position, orientation, step, iterations, converged,
                             stall_iterations=None)
        free = targets.kind == _targets.POSITION  # the orientation is not constrained: NaN
        rotation_error = torch.full_like(e[:, 0], math.nan) if free else e[:, 3:].norm(dim=-1)
        if return_residual:
            return q, e[:, :3].norm(dim=-1), rotation_error, e
        return q, e[:, :3].norm(dim=-1), rotation_error

    def _reference(self, q0: Any, batch: tuple[int, ...], like: torch.Tensor) -> torch.Tensor:
        n, J = math.prod(batch), self.n_joints
        if q0 is None:
            return self.rest_posture.to(like).expand(n, J)
        q0 = as_float_tensor(q0, "q0", dtype=torch.float64, device=like.device)
        if tuple(q0.shape) == (J,):
            reference = q0.expand(n, J)
        elif tuple(q0.shape) == batch + (J,):
            reference = q0.reshape(n, J)
        else:
            raise ValueError(f"q0 must have shape ({J},) or (*B, {J}) = {batch + (J,)}, got {tuple(q0.shape)}")
        return torch.maximum(torch.minimum(reference, self.joint_upper.to(like)), self.joint_lower.to(like))

    def inverse_kinematics(
        self,
        position: Any,
        quaternion: Any = None,
        q0: Any = None,
        times: Any = None,
        *,
        position_tolerance: float = 1e-3,
        orientation_tolerance: float = 1e-2,
        n_restarts: int = 16,
        restart_iterations: int = 20,
        chunk_size: int = 10,
        tracking_iterations: int = 2,
        max_iterations: int = 50,
        damping: float = 1e-6,
        lm_damping: float = 0.1,
        max_step: float = 0.5,
        null_space_gain: float = 0.01,
        generator: torch.Generator | None = None,
        tool_axis: Any = None,
        axis_direction: Any = None,
    ) -> _ik.IKResult:
        """Joint targets for tool-pose trajectories, continuous along each trajectory, inside the limits.

        What is solved (:mod:`~torchpwlfd.robots.ik_targets`): the full pose where ``quaternion`` is
        given (6 joints or more); the position alone where it is None (any arm of 3 joints or
        more, e.g. the 5-joint SO-100/SO-101; ``orientation_error`` is then NaN, not constrained);
        the position and the direction of one tool axis, roll about it free, where ``tool_axis``
        and ``axis_direction`` are given (5 joints or more).

        Five stages of the IK core (:mod:`torchpwlfd.robots.ik`), all batched over the trajectories `*B`:

        1. **First pose**: the core's steps from ``q0`` and from ``n_restarts``
           random in-limit configurations, all at once (the same random set for every trajectory, so a
           trajectory's answer does not depend on its batch); the converged candidate nearest
           ``q0`` (default: ``rest_posture``, the middle of the joint ranges unless given) is
           kept, then refined.
        2. **Tracking**: the trajectory is walked in chunks of ``chunk_size`` samples; every pose
           of a chunk starts from the last good solution (within 10x the tolerances),
           extrapolated at its joint velocity, and takes ``tracking_iterations`` steps. Starting
           each pose next to its predecessor's solution keeps the arm on one branch: no elbow or
           wrist flips; starting from the last *good* pose keeps a stretch of unreachable poses
           from dragging the arm into a stretched configuration.
        3. **Refinement**: all `*B x T` poses at once until the residual is below ``1e-3 x`` the
           tolerances or stops improving (at most ``max_iterations`` steps).
        4. **Retry**: poses still out of tolerance are solved again as in stage 1, with the
           solution of the last reachable pose before them as reference, kept only where within
           tolerance.
        5. **Within tolerance**: poses still out are re-solved by Levenberg-Marquardt with the
           residual in units of the tolerances (so a pose just beyond exact reach trades a little
           orientation for position), from the last good pose before them and from their own
           solution, kept only where within both tolerances. Whatever is left is flagged
           ``reachable = False``; its ``q`` is the closest in-limit configuration found.

        Every step respects the joint limits (an active set) and, for arms with more joints than the
        objective has residuals (6, 3 or 5), pulls the self-motion toward ``rest_posture`` with
        ``null_space_gain``. Near a
        singularity the solution stays continuous in the pose but joints may move fast;
        ``max_joint_step`` and, with ``times``, ``velocity_violations`` show it.

        Args:
            position: `(*B, T, 3)` tool positions in the world frame, m.
            quaternion: `(*B, T, 4)` unit xyzw tool orientations; None: the position alone (or, with
                ``tool_axis``, the position and one tool axis).
            q0: `(J,)` or `(*B, J)` joint configuration to start from (e.g. the robot's current one).
            times: `(T,)` or `(*B, T)` sample times (s), strictly increasing; when given, joint
                velocities are checked against the velocity limits.
            position_tolerance: m, a pose counts as reachable below it (default 1 mm).
            orientation_tolerance: rad (default 0.01 rad).
            n_restarts: random restarts for the first pose.
            restart_iterations: most steps from each restart for the first pose.
            chunk_size: samples solved jointly per tracking chunk.
            tracking_iterations: steps per chunk in the tracking pass.
            max_iterations: most steps of the refinement.
            damping: constant DLS damping (m^2).
            lm_damping: Levenberg-Marquardt damping factor: ``lm_damping * |e|^2`` is added.
            max_step: longest joint step per iteration (rad).
            null_space_gain: pull toward ``rest_posture`` per step (redundant arms; 0 disables it).
            generator: random restarts; default a fixed seed, so results are reproducible.
            tool_axis: `(3,)` a direction in the tool frame (normalised), e.g. the gripper's approach
                axis; with ``axis_direction`` and no ``quaternion``.
            axis_direction: `(*B, T, 3)` world directions (normalised) ``tool_axis`` must point along.

        Returns:
            :class:`~torchpwlfd.robots.IKResult`, tensors in ``position``'s dtype and device (solved in float64).

        Raises:
            ValueError: shapes that do not agree, fewer than 2 dimensions, NaN/Inf, non-unit
                quaternions, zero directions, bad ``times`` or ``q0``, non-positive tolerances, too
                few joints for the objective (fewer than 6 for a full pose: the message names the
                objectives the arm can hold), ``quaternion`` together with ``tool_axis``.
            TypeError: non-numeric input.
        """
        targets = _targets.resolve_targets(
            self, position, quaternion, tool_axis, axis_direction, "inverse_kinematics"
        )
        position = targets.position
        if not (position_tolerance > 0 and orientation_tolerance > 0):
            raise ValueError("position_tolerance and orientation_tolerance must be positive")
        if n_restarts < 0 or tracking_iterations < 0:
            raise ValueError("n_restarts and tracking_iterations must be >= 0")
        if restart_iterations < 1 or max_iterations < 1 or chunk_size < 1:
            raise ValueError("restart_iterations, max_iterations and chunk_size must be >= 1")
        batch, T = tuple(position.shape[:-2]), position.shape[-2]
        n = math.prod(batch)
        target_p = position.reshape(n, T, 3)
        target_q = targets.orientation.reshape(n, T, targets.orientation.shape[-1])
        q_reference = self._reference(q0, batch, target_p)
        sample_lower, sample_upper = (v.to(target_p) for v in self.sample_range())
        options = _ik.TrajectoryOptions(
            tolerance=(position_tolerance, orientation_tolerance), n_restarts=n_restarts,
            restart_iterations=restart_iterations, chunk_size=chunk_size, tracking_iterations=tracking_iterations,
            max_iterations=max_iterations, generator=generator if generator is not None else torch.Generator().manual_seed(0),
            sample_lower=sample_lower, sample_upper=sample_upper,
        )
        step = self.ik_step(target_p, damping, lm_damping, max_step, null_space_gain, position_tolerance)
        q, e = _ik.solve_trajectories(targets.objective, target_p, target_q, q_reference, step, options)
        return _targets.ik_result(self, q, e, batch, T, times, options.tolerance, targets)
