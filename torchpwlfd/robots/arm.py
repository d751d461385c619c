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

The class is assembled from three parts: construction from the URDF (the checks, limits and
buffers) in :mod:`~torchpwlfd.robots.arm_builder`, the kinematics (FK, Jacobian, pose residual,
joint checks) in :class:`~torchpwlfd.robots.arm_kinematics.ArmKinematics`, and the IK entry points
(``inverse_kinematics``, ``track``, ``ik_solver``: an :class:`~torchpwlfd.robots.ik_solver.IKSolver`
configured once) in :class:`~torchpwlfd.robots.ik_solver.ArmInverseKinematics`.
"""

from __future__ import annotations

import os
from typing import Any, Mapping

import torch

from torchpwlfd.robots import arm_builder as _builder
from torchpwlfd.robots.arm_kinematics import ArmKinematics
from torchpwlfd.robots.ik_solver import ArmInverseKinematics
from torchpwlfd.robots.serial import SerialKinematics
from torchpwlfd.robots.urdf import PyBulletURDF, pybullet_urdf, read_urdf
from torchpwlfd.robots.urdf_tree import URDFTree, parse_urdf_tree

__all__ = ["Arm", "SerialKinematics"]


class Arm(ArmKinematics, ArmInverseKinematics, torch.nn.Module):
    """A serial arm of a URDF from ``base_link`` to ``end_link`` (see the module docstring).

    Build it with :meth:`from_urdf` (or a preset: :class:`~torchpwlfd.robots.IIWA`,
    :func:`~torchpwlfd.robots.panda`, :func:`~torchpwlfd.robots.adam`).
    Code that solves IK again and again with the same settings builds the solver once:
    ``solver = arm.ik_solver(position_tolerance=1e-4)`` (an :class:`~torchpwlfd.robots.IKSolver`),
    then ``solver.solve(...)`` / ``solver.track(...)``.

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
        _builder.check_link_names(end_link, base_link)
        self.urdf_path = os.path.abspath(os.fspath(urdf_path))
        self._urdf = read_urdf(self.urdf_path)
        self._tree = parse_urdf_tree(self._urdf, "urdf_path")
        root = _builder.check_links(self._tree, end_link, base_link)
        self.end_link, self.base_link, self.root_link = end_link, base_link or root, root
        self.package_dirs = {str(k): os.fspath(v) for k, v in (package_dirs or {}).items()}
        self.link_names = list(self._tree.links)
        # pytorch-kinematics chains are not nn.Modules; one copy per (dtype, device) in use
        # (ArmKinematics.chain / .kinematics own these caches, and _frames the frame cache).
        self._chains: dict[tuple[torch.dtype, torch.device], Any] = {}
        self._kinematics: dict[tuple[torch.dtype, torch.device], SerialKinematics] = {}
        serial = self.kinematics(torch.float64, "cpu")
        self.joint_names: list[str] = list(serial.joint_names)
        self.n_joints = len(self.joint_names)
        if self.n_joints == 0:
            raise ValueError(f"end_link {end_link!r}: the chain from {self.base_link!r} has no movable joint")
        self.joint_types = [self._tree.joint(name).type for name in self.joint_names]
        # (mimic joint, master, multiplier, offset): chain joints that follow an arm joint
        self.mimic_joints = tuple((name, *relation) for name, relation in serial.mimics.items())
        _builder.register_limits(self, velocity_limit, dtype)
        poses = dict(base_position=base_position, base_quaternion=base_quaternion, tool_position=tool_position,
                     tool_quaternion=tool_quaternion)
        _builder.register_frames(self, poses, rest_posture, dtype)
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
