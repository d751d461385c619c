"""KUKA LBR iiwa 7: forward kinematics and batched, trajectory-continuous inverse kinematics.

The kinematic chain is built by pytorch-kinematics from ``pybullet_data``'s
``kuka_iiwa/model.urdf``, the very file :mod:`torchpwlfd.sim` loads into PyBullet, so the two sides
agree to machine precision. The end effector is the frame of ``lbr_iiwa_link_7`` (the flange),
optionally moved by a fixed tool offset; the robot's base frame (the URDF's ``lbr_iiwa_link_0``)
may sit anywhere in the world. Poses are always world poses of the tool frame:

    T_world_tool(q) = T_world_base  T_base_link7(q)  T_link7_tool

Quaternions are xyzw (see :mod:`torchpwlfd.orientation`); pytorch-kinematics' wxyz is never exposed.
Inverse kinematics is described in :meth:`IIWA.inverse_kinematics`.
"""

from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass
from typing import Any

import pytorch_kinematics as pk
import torch

from torchpwlfd._validation import as_float_tensor, check_last_dim, check_times, check_unit_quaternion
from torchpwlfd.orientation import (
    matrix_to_quaternion,
    quaternion_inverse,
    quaternion_log,
    quaternion_multiply,
    quaternion_to_matrix,
)

__all__ = ["IIWA", "IKResult", "default_urdf_path"]

logger = logging.getLogger(__name__)

END_EFFECTOR_LINK = "lbr_iiwa_link_7"
N_JOINTS = 7


def default_urdf_path() -> str:
    """Path of ``pybullet_data``'s ``kuka_iiwa/model.urdf`` (ships with the ``pybullet`` wheel).

    Raises:
        ImportError: ``pybullet`` (which provides ``pybullet_data``) is not installed.
    """
    try:
        import pybullet_data
    except ImportError as error:  # pragma: no cover - depends on the environment
        raise ImportError(
            "the iiwa URDF comes from pybullet_data, which ships with pybullet: pip install 'torchpwlfd[sim]'"
        ) from error
    return os.path.join(pybullet_data.getDataPath(), "kuka_iiwa", "model.urdf")


def _skew(v: torch.Tensor) -> torch.Tensor:
    """`(..., 3)` -> `(..., 3, 3)` cross-product matrices: ``skew(a) b = a x b``."""
    zero = torch.zeros_like(v[..., 0])
    x, y, z = v.unbind(-1)
    return torch.stack(
        [torch.stack([zero, -z, y], -1), torch.stack([z, zero, -x], -1), torch.stack([-y, x, zero], -1)], -2
    )


@dataclass(frozen=True, eq=False)
class IKResult:
    """Joint targets for a pose trajectory and how well they reach it.

    Attributes:
        q: `(*B, T, 7)` joint positions (rad), always inside the URDF joint limits.
        position_error: `(*B, T)` distance (m) between the tool position reached by ``q`` (forward
            kinematics) and the requested one.
        orientation_error: `(*B, T)` geodesic angle (rad) between reached and requested orientation.
        reachable: `(*B, T)` ``position_error <= position_tolerance`` and
            ``orientation_error <= orientation_tolerance``. Where False, ``q`` is the closest
            in-limit configuration found, *not* a solution: do not send it to a robot unflagged.
        max_joint_step: `(*B,)` largest change of any joint between consecutive samples (rad); a
            branch switch (elbow flip) shows up here as a jump.
        position_tolerance: m, used for ``reachable``.
        orientation_tolerance: rad, used for ``reachable``.
        joint_velocity: `(*B, T - 1, 7)` finite-difference joint velocities (rad/s) over each sample
            interval, or None when no ``times`` were given.
        velocity_limit: `(7,)` URDF joint velocity limits (rad/s).
        velocity_violations: `(*B, T - 1)` True where some joint exceeds its velocity limit on that
            interval, or None when no ``times`` were given.
    """

    q: torch.Tensor
    position_error: torch.Tensor
    orientation_error: torch.Tensor
    reachable: torch.Tensor
    max_joint_step: torch.Tensor
    position_tolerance: float
    orientation_tolerance: float
    joint_velocity: torch.Tensor | None
    velocity_limit: torch.Tensor
    velocity_violations: torch.Tensor | None

    @property
    def all_reachable(self) -> bool:
        """Every pose was reached within the tolerances."""
        return bool(self.reachable.all())

    @property
    def velocity_ok(self) -> bool | None:
        """No joint velocity limit is exceeded (None when no ``times`` were given)."""
        if self.velocity_violations is None:
            return None
        return not bool(self.velocity_violations.any())

    @property
    def ok(self) -> bool:
        """All poses reached and (when ``times`` were given) no velocity limit exceeded."""
        return self.all_reachable and self.velocity_ok is not False

    def __repr__(self) -> str:
        shape = tuple(self.q.shape)
        reached = int(self.reachable.sum())
        text = (
            f"IKResult(q={shape}, reachable={reached}/{self.reachable.numel()}, "
            f"max_position_error={float(self.position_error.max()):.3g} m, "
            f"max_orientation_error={float(self.orientation_error.max()):.3g} rad"
        )
        if self.velocity_violations is not None:
            text += f", velocity_violations={int(self.velocity_violations.sum())}"
        return text + ")"


class IIWA(torch.nn.Module):
    """The KUKA LBR iiwa 7 of ``pybullet_data`` (``kuka_iiwa/model.urdf``), end effector ``lbr_iiwa_link_7``.

    Args:
        base_position: `(3,)` position (m) of the robot's base frame (``lbr_iiwa_link_0``) in the
            world; default the origin.
        base_quaternion: `(4,)` xyzw orientation of the base frame in the world; default identity.
        tool_position: `(3,)` position (m) of the tool frame in the ``lbr_iiwa_link_7`` frame;
            default zero (the flange).
        tool_quaternion: `(4,)` xyzw orientation of the tool frame in the link-7 frame; default identity.
        velocity_limit: `(7,)` joint velocity limits (rad/s) replacing the URDF's, which are
            10 rad/s for every joint in pybullet_data's model (a real iiwa 7 allows 1.7-3.1 rad/s).
        urdf_path: the URDF to load; default :func:`default_urdf_path`. It must contain the link
            ``lbr_iiwa_link_7`` with seven revolute joints before it.
        dtype: dtype of the buffers (default float64).

    Buffers (``.to()`` moves them): ``joint_lower``, ``joint_upper`` `(7,)` rad and
    ``velocity_limit``, ``effort_limit`` `(7,)` (rad/s, N m), read from the URDF;
    ``base_position``, ``base_quaternion``, ``tool_position``, ``tool_quaternion``.

    Raises:
        ValueError: bad shapes, NaN, or non-unit quaternions in the poses.
    """

    joint_lower: torch.Tensor
    joint_upper: torch.Tensor
    velocity_limit: torch.Tensor
    effort_limit: torch.Tensor
    base_position: torch.Tensor
    base_quaternion: torch.Tensor
    tool_position: torch.Tensor
    tool_quaternion: torch.Tensor

    end_effector_link = END_EFFECTOR_LINK
    n_joints = N_JOINTS

    def __init__(
        self,
        base_position: Any = None,
        base_quaternion: Any = None,
        tool_position: Any = None,
        tool_quaternion: Any = None,
        *,
        velocity_limit: Any = None,
        urdf_path: str | os.PathLike | None = None,
        dtype: torch.dtype = torch.float64,
    ):
        super().__init__()
        self.urdf_path = str(urdf_path) if urdf_path is not None else default_urdf_path()
        with open(self.urdf_path, "rb") as file:
            self._urdf = file.read()
        chain = pk.build_serial_chain_from_urdf(self._urdf, END_EFFECTOR_LINK)
        self.joint_names: list[str] = list(chain.get_joint_parameter_names())
        if len(self.joint_names) != N_JOINTS:
            raise ValueError(f"urdf_path must describe a 7-joint arm up to {END_EFFECTOR_LINK}, got {self.joint_names}")
        lower, upper = chain.get_joint_limits()
        _, velocity = chain.get_joint_velocity_limits()
        _, effort = chain.get_joint_effort_limits()
        self.register_buffer("joint_lower", torch.tensor(lower, dtype=dtype))
        self.register_buffer("joint_upper", torch.tensor(upper, dtype=dtype))
        if velocity_limit is None:
            velocity_limit = torch.tensor(velocity, dtype=dtype)
        else:
            velocity_limit = self._vector(velocity_limit, "velocity_limit", N_JOINTS, dtype)
            if not bool((velocity_limit > 0).all()):
                raise ValueError(f"velocity_limit must be positive, got {velocity_limit.tolist()}")
        self.register_buffer("velocity_limit", velocity_limit)
        self.register_buffer("effort_limit", torch.tensor(effort, dtype=dtype))
        self.register_buffer("base_position", self._vector(base_position, "base_position", 3, dtype))
        self.register_buffer("base_quaternion", self._unit_quaternion(base_quaternion, "base_quaternion", dtype))
        self.register_buffer("tool_position", self._vector(tool_position, "tool_position", 3, dtype))
        self.register_buffer("tool_quaternion", self._unit_quaternion(tool_quaternion, "tool_quaternion", dtype))
        # pytorch-kinematics chains are not nn.Modules; one copy per (dtype, device) in use.
        self._chains: dict[tuple[torch.dtype, torch.device], pk.SerialChain] = {}

    @staticmethod
    def _vector(value: Any, name: str, size: int, dtype: torch.dtype) -> torch.Tensor:
        if value is None:
            return torch.zeros(size, dtype=dtype)
        tensor = as_float_tensor(value, name, dtype=dtype)
        if tuple(tensor.shape) != (size,):
            raise ValueError(f"{name} must have shape ({size},), got {tuple(tensor.shape)}")
        return tensor.detach().clone()

    @staticmethod
    def _unit_quaternion(value: Any, name: str, dtype: torch.dtype) -> torch.Tensor:
        if value is None:
            return torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=dtype)
        tensor = as_float_tensor(value, name, dtype=dtype)
        if tuple(tensor.shape) != (4,):
            raise ValueError(f"{name} must have shape (4,) xyzw, got {tuple(tensor.shape)}")
        return check_unit_quaternion(tensor, name).detach().clone()

    def extra_repr(self) -> str:
        return (
            f"urdf={os.path.basename(self.urdf_path)!r}, end_effector={END_EFFECTOR_LINK!r}, "
            f"base_position={self.base_position.tolist()}, tool_position={self.tool_position.tolist()}"
        )

    # ------------------------------------------------------------------ kinematics
    def chain(self, dtype: torch.dtype = torch.float64, device: torch.device | str = "cpu") -> pk.SerialChain:
        """The pytorch-kinematics serial chain (base ``lbr_iiwa_link_0`` to ``lbr_iiwa_link_7``) on ``device``."""
        key = (dtype, torch.device(device))
        if key not in self._chains:
            chain = pk.build_serial_chain_from_urdf(self._urdf, END_EFFECTOR_LINK)
            self._chains[key] = chain.to(dtype=dtype, device=key[1])
        return self._chains[key]

    def _check_q(self, q: Any, name: str = "q") -> torch.Tensor:
        q = as_float_tensor(q, name)
        check_last_dim(q, name, N_JOINTS)
        return q

    def _frames(self, like: torch.Tensor):
        """Base and tool rotations/positions in ``like``'s dtype and device."""
        kw = dict(dtype=like.dtype, device=like.device)
        return (
            quaternion_to_matrix(self.base_quaternion.to(**kw)),
            self.base_position.to(**kw),
            quaternion_to_matrix(self.tool_quaternion.to(**kw)),
            self.tool_position.to(**kw),
        )

    def _pose_and_jacobian(self, q: torch.Tensor, with_jacobian: bool = True):
        """World tool pose and geometric Jacobian for ``q (N, 7)`` (float64 inside).

        Returns ``R (N, 3, 3)``, ``p (N, 3)`` and ``J (N, 6, 7)`` (rows: linear velocity of the
        tool point, angular velocity, both in the world frame), or ``J = None``.
        """
        chain = self.chain(q.dtype, q.device)
        if with_jacobian:
            J, m = chain.jacobian(q, ret_eef_pose=True)
        else:
            m = chain.forward_kinematics(q).get_matrix()
            J = None
        R_b, p_b, R_t, p_t = self._frames(q)
        R7, p7 = m[:, :3, :3], m[:, :3, 3]
        offset = R7 @ p_t  # tool point relative to the flange, base frame
        R = R_b @ R7 @ R_t
        p = p_b + (R_b @ (p7 + offset).unsqueeze(-1)).squeeze(-1)
        if J is not None:
            # v_tool = v_flange + w x offset = J_v qdot - skew(offset) J_w qdot; then rotate to world.
            J_v = J[:, :3] - _skew(offset) @ J[:, 3:]
            J = torch.cat([R_b @ J_v, R_b @ J[:, 3:]], dim=1)
        return R, p, J

    def forward_kinematics(self, q: Any) -> tuple[torch.Tensor, torch.Tensor]:
        """World pose of the tool frame.

        Args:
            q: `(*B, T, 7)` (any leading shape) joint positions, rad.

        Returns:
            ``position`` `(*B, T, 3)` m and ``quaternion`` `(*B, T, 4)` unit xyzw, in ``q``'s dtype
            and device (computed in float64).

        Raises:
            ValueError: last dimension not 7, NaN/Inf.
            TypeError: non-numeric ``q``.
        """
        q = self._check_q(q)
        flat = q.reshape(-1, N_JOINTS).to(torch.float64)
        R, p, _ = self._pose_and_jacobian(flat, with_jacobian=False)
        quaternion = matrix_to_quaternion(R)
        lead = q.shape[:-1]
        return p.reshape(*lead, 3).to(q.dtype), quaternion.reshape(*lead, 4).to(q.dtype)

    def jacobian(self, q: Any) -> torch.Tensor:
        """Geometric Jacobian of the tool frame in the world frame.

        Args:
            q: `(..., 7)` joint positions, rad.

        Returns:
            `(..., 6, 7)`: rows 0-2 map joint velocities to the tool point's linear velocity (m/s),
            rows 3-5 to the angular velocity (rad/s), both in world coordinates.
        """
        q = self._check_q(q)
        _, _, J = self._pose_and_jacobian(q.reshape(-1, N_JOINTS).to(torch.float64))
        return J.reshape(*q.shape[:-1], 6, N_JOINTS).to(q.dtype)

    def clamp(self, q: Any) -> torch.Tensor:
        """``q (..., 7)`` clamped into the joint limits (a new tensor)."""
        q = self._check_q(q)
        return torch.maximum(torch.minimum(q, self.joint_upper.to(q)), self.joint_lower.to(q))

    def within_limits(self, q: Any, atol: float = 0.0) -> torch.Tensor:
        """`(...)` bool: every joint of ``q (..., 7)`` lies within ``[lower - atol, upper + atol]``."""
        q = self._check_q(q)
        return ((q >= self.joint_lower.to(q) - atol) & (q <= self.joint_upper.to(q) + atol)).all(-1)

    # ------------------------------------------------------------------ inverse kinematics
    def _pose_error(self, q: torch.Tensor, target_p: torch.Tensor, target_q: torch.Tensor, with_jacobian: bool = True):
        """Pose residual ``e (N, 6)`` = (target - reached position, world rotation vector
        ``log(q_target q^-1)``) and the Jacobian at ``q (N, 7)``."""
        R, p, J = self._pose_and_jacobian(q, with_jacobian)
        reached = matrix_to_quaternion(R)
        rotation = quaternion_log(quaternion_multiply(target_q, quaternion_inverse(reached)))
        return torch.cat([target_p - p, rotation], dim=-1), J

    def _dls_step(
        self, q: torch.Tensor, e: torch.Tensor, J: torch.Tensor, damping: float, lm_damping: float, max_step: float
    ) -> torch.Tensor:
        """One damped-least-squares step with the joint limits as an active set.

            dq = J_a^T (J_a J_a^T + (damping + lm_damping |e|^2) I)^-1 e

        where ``J_a`` has the columns of joints that sit at a limit and would be pushed past it
        zeroed, so the other joints take over the motion (plain clamping would stall there).
        """
        lower, upper = self.joint_lower.to(q), self.joint_upper.to(q)
        eye = torch.eye(6, dtype=q.dtype, device=q.device)
        mu = (damping + lm_damping * (e * e).sum(-1)).reshape(-1, 1, 1)

        def solve(Jm: torch.Tensor) -> torch.Tensor:
            A = Jm @ Jm.transpose(-1, -2) + mu * eye
            return (Jm.transpose(-1, -2) @ torch.linalg.solve(A, e.unsqueeze(-1))).squeeze(-1)

        dq = solve(J)
        blocked = ((q <= lower) & (dq < 0)) | ((q >= upper) & (dq > 0))
        if bool(blocked.any()):
            dq = solve(J * (~blocked).unsqueeze(-2).to(J.dtype))
        # A step longer than max_step (near singularities, unreachable targets) is shortened.
        scale = (max_step / dq.abs().amax(-1, keepdim=True).clamp_min(1e-300)).clamp(max=1.0)
        return torch.maximum(torch.minimum(q + scale * dq, upper), lower)

    def _refine(
        self,
        q: torch.Tensor,
        target_p: torch.Tensor,
        target_q: torch.Tensor,
        iterations: int,
        damping: float,
        lm_damping: float,
        max_step: float,
        converged_position: float,
        converged_orientation: float,
    ) -> torch.Tensor:
        """DLS iterations on every problem independently until its residual is below the
        convergence thresholds or stops improving; converged problems are frozen (and not computed)."""
        q = q.clone()
        active = torch.arange(q.shape[0], device=q.device)
        best = torch.full((q.shape[0],), math.inf, dtype=q.dtype, device=q.device)
        no_progress = torch.zeros(q.shape[0], dtype=torch.long, device=q.device)
        for _ in range(iterations):
            if active.numel() == 0:
                break
            qa = q[active]
            e, J = self._pose_error(qa, target_p[active], target_q[active])
            pos, rot = e[:, :3].norm(dim=-1), e[:, 3:].norm(dim=-1)
            done = (pos <= converged_position) & (rot <= converged_orientation)
            # Unreachable targets: stop after 3 iterations without a (relative 1e-9) improvement.
            err = pos + rot
            improved = err < best[active] * (1 - 1e-9)
            no_progress[active] = torch.where(improved, 0, no_progress[active] + 1)
            best[active] = torch.minimum(best[active], err)
            step = self._dls_step(qa, e, J, damping, lm_damping, max_step)
            keep = ~(done | (no_progress[active] >= 3))
            q[active[keep]] = step[keep]
            active = active[keep]
        return q

    def _initial_solutions(
        self,
        target_p: torch.Tensor,
        target_q: torch.Tensor,
        q_reference: torch.Tensor,
        n_restarts: int,
        generator: torch.Generator,
        tolerance: tuple[float, float],
        iterations: int,
    ) -> torch.Tensor:
        """Solve the first pose of every trajectory from ``q0`` plus random restarts with
        pytorch-kinematics' batched ``PseudoInverseIK``; pick per problem the converged candidate
        nearest ``q_reference`` (normalised by the joint ranges), else the one with the least residual."""
        lower, upper = self.joint_lower.to(target_p), self.joint_upper.to(target_p)
        n = target_p.shape[0]
        random = torch.rand(n_restarts, N_JOINTS, generator=generator, dtype=torch.float64)
        random = lower + (upper - lower) * random.to(target_p.device)
        # Every problem gets its reference (q0 or the joint-range centre) plus the same random set,
        # so a problem's answer does not depend on which other problems share the batch.
        candidates = torch.cat([q_reference.unsqueeze(1), random.unsqueeze(0).expand(n, -1, -1)], dim=1)
        n_candidates = candidates.shape[1]

        # pk's IK works on the flange in the base frame: T_base_link7 = T_world_base^-1 T_world_tool T_link7_tool^-1.
        R_b, p_b, R_t, p_t = self._frames(target_p)
        R_target = quaternion_to_matrix(target_q)
        R7 = R_b.transpose(-1, -2) @ R_target @ R_t.transpose(-1, -2)
        p7 = (R_b.transpose(-1, -2) @ (target_p - p_b).unsqueeze(-1)).squeeze(-1) - (R7 @ p_t.unsqueeze(-1)).squeeze(-1)
        goal = torch.eye(4, dtype=target_p.dtype, device=target_p.device).repeat(n, 1, 1)
        goal[:, :3, :3], goal[:, :3, 3] = R7, p7
        chain = self.chain(target_p.dtype, target_p.device)
        solver = pk.PseudoInverseIK(
            chain,
            retry_configs=candidates[0],
            joint_limits=torch.stack([lower, upper], dim=-1),
            pos_tolerance=tolerance[0],
            rot_tolerance=tolerance[1],
            max_iterations=iterations,
            early_stopping_any_converged=False,
            early_stopping_no_improvement=None,
            clamp_to_limits=True,
        )
        # Per-problem initial configurations: pk's solve() accepts (problems, retries, dof) but its
        # constructor only validates a shared (retries, dof) set, so the batch is set afterwards.
        solver.initial_config = candidates
        solution = solver.solve(pk.Transform3d(matrix=goal))
        q_all = solution.solutions.reshape(n, n_candidates, N_JOINTS)
        q_all = torch.maximum(torch.minimum(q_all, upper), lower)
        # Residuals measured here (in the tool frame), not pk's sticky bookkeeping.
        e, _ = self._pose_error(
            q_all.reshape(-1, N_JOINTS),
            target_p.repeat_interleave(n_candidates, 0),
            target_q.repeat_interleave(n_candidates, 0),
            with_jacobian=False,
        )
        pos = e[:, :3].norm(dim=-1).reshape(n, n_candidates)
        rot = e[:, 3:].norm(dim=-1).reshape(n, n_candidates)
        converged = (pos <= tolerance[0]) & (rot <= tolerance[1])
        distance = (((q_all - q_reference.unsqueeze(1)) / (upper - lower)) ** 2).sum(-1)
        score = torch.where(converged, distance, math.inf + distance)
        fallback = (pos + rot).argmin(-1)
        choice = torch.where(converged.any(-1), score.argmin(-1), fallback)
        logger.debug("first pose: %d of %d problems converged", int(converged.any(-1).sum()), n)
        return q_all[torch.arange(n, device=q_all.device), choice]

    def _retry_unreachable(
        self,
        q: torch.Tensor,
        e: torch.Tensor,
        target_p: torch.Tensor,
        target_q: torch.Tensor,
        q_reference: torch.Tensor,
        tolerance: tuple[float, float],
        n_restarts: int,
        restart_iterations: int,
        max_iterations: int,
        generator: torch.Generator,
        dls: dict,
        converge: dict,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Re-solve poses still out of tolerance from random restarts (``q (n, T, 7)``, ``e (n, T, 6)``).

        The candidate nearest the solution of the last reachable pose before it (or the
        trajectory's reference) is taken, so poses after a gap share one branch; a new solution
        replaces the old only where it is within tolerance. Truly unreachable poses keep their
        closest in-limit configuration.
        """
        n, T = q.shape[:2]
        bad = (e[..., :3].norm(dim=-1) > tolerance[0]) | (e[..., 3:].norm(dim=-1) > tolerance[1])
        if not bool(bad.any()):
            return q, e
        # reference per pose: the last reachable solution before it in time, else q_reference
        index = torch.arange(T, device=q.device).expand(n, T)
        last_good = torch.where(~bad, index, -1).cummax(dim=-1).values
        reference = torch.where(
            (last_good >= 0).unsqueeze(-1),
            q[torch.arange(n, device=q.device).unsqueeze(-1), last_good.clamp(min=0)],
            q_reference.unsqueeze(1).expand(n, T, N_JOINTS),
        )
        which = bad.nonzero(as_tuple=True)
        q_new = self._initial_solutions(
            target_p[which], target_q[which], reference[which], n_restarts, generator, tolerance, restart_iterations
        )
        q_new = self._refine(q_new, target_p[which], target_q[which], max_iterations, **dls, **converge)
        e_new, _ = self._pose_error(q_new, target_p[which], target_q[which], with_jacobian=False)
        fixed = (e_new[:, :3].norm(dim=-1) <= tolerance[0]) & (e_new[:, 3:].norm(dim=-1) <= tolerance[1])
        q, e = q.clone(), e.clone()
        rows, cols = which[0][fixed], which[1][fixed]
        q[rows, cols], e[rows, cols] = q_new[fixed], e_new[fixed]
        return q, e

    def inverse_kinematics(
        self,
        position: Any,
        quaternion: Any,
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
        generator: torch.Generator | None = None,
    ) -> IKResult:
        """Joint targets for tool-pose trajectories, continuous along each trajectory, inside the limits.

        Three stages, all batched over the trajectories `*B`:

        1. **First pose**: pytorch-kinematics' ``PseudoInverseIK`` from ``q0`` plus ``n_restarts``
           random in-limit configurations (the same random set for every trajectory, so a
           trajectory's answer does not depend on its batch); the converged candidate nearest
           ``q0`` (default: the middle of the joint ranges, away from the limits) is kept.
        2. **Tracking**: the trajectory is walked in chunks of ``chunk_size`` samples; every pose
           of a chunk starts from the previous chunk's last solution, extrapolated at its joint
           velocity, and takes ``tracking_iterations`` damped-least-squares steps (all poses of the
           chunk and all trajectories in one batch). Starting each pose next to its predecessor's
           solution keeps the redundant 7-joint arm on one branch: no elbow or wrist flips.
           The warm start is always the last pose solved within 10x the tolerances, so a stretch
           of unreachable poses does not drag the arm into a stretched configuration.
        3. **Refinement**: all `*B x T` poses at once, DLS until the residual is below
           ``1e-3 x`` the tolerances or stops improving (at most ``max_iterations``).
        4. **Retry**: poses still out of tolerance are solved again as in stage 1, with the
           solution of the last reachable pose before them as reference; a retry is kept only
           where it is within tolerance. Whatever is left is flagged ``reachable = False``; its
           ``q`` is the closest in-limit configuration found, and the trajectory may jump where
           it leaves or re-enters the reachable set.

        Measured with :func:`torchpwlfd.benchmarks.ik.run_ik_benchmark`'s 32 trajectories x 200
        poses (one CPU thread, shared machine): chunks of 1 / 5 / 10 / 25 samples took
        3.7 / 1.6 / 1.0 / 0.8 s, equally accurate; chunks of 25 and 50 produced branch jumps
        (0.26-1.7 rad between neighbouring samples), chunks of 10 or fewer none (largest joint
        step 0.037 rad, the same as solving sample by sample), hence the default of 10.

        Stages 2 and 3 are a hand-written DLS on pk's Jacobian rather than ``PseudoInverseIK``
        (pytorch-kinematics 0.10, read from its source): its ``solve`` does take per-problem
        initial configurations (stage 1 sets them after construction, since the constructor only
        validates one shared set), but it keeps, per problem, the first iterate that enters the
        tolerance ("sticky" convergence, not refined further), iterates all problems in lockstep,
        and handles limits by clamping and re-solving, which stalls when a joint sits at its limit. The DLS here freezes each problem once converged, refines to
        ``1e-3 x`` the tolerances, and treats the joint limits as an active set (see
        ``_dls_step``), so joint targets are always inside the limits. Near a singularity
        (joints 2, 4 or 6 close to 0) the solution stays continuous in the pose but joints may
        move fast; ``max_joint_step`` and, with ``times``, ``velocity_violations`` show it.

        Args:
            position: `(*B, T, 3)` tool positions in the world frame, m.
            quaternion: `(*B, T, 4)` unit xyzw tool orientations.
            q0: `(7,)` or `(*B, 7)` joint configuration to start from (e.g. the robot's current
                one); the first solution is the converged candidate nearest to it.
            times: `(T,)` or `(*B, T)` sample times (s), strictly increasing; when given, joint
                velocities are checked against the URDF limits.
            position_tolerance: m, a pose counts as reachable below it (default 1 mm).
            orientation_tolerance: rad (default 0.01 rad).
            n_restarts: random restarts for the first pose.
            restart_iterations: iterations of pk's solver for the first pose.
            chunk_size: samples solved jointly per tracking chunk.
            tracking_iterations: DLS steps per chunk in the tracking pass.
            max_iterations: most DLS iterations of the refinement.
            damping: constant DLS damping (m^2).
            lm_damping: Levenberg-Marquardt damping factor: ``lm_damping * |e|^2`` is added.
            max_step: longest joint step per iteration (rad).
            generator: random restarts; default a fixed seed, so results are reproducible.

        Returns:
            :class:`IKResult`, tensors in ``position``'s dtype and device (solved in float64).

        Raises:
            ValueError: shapes that do not agree, fewer than 2 dimensions, NaN/Inf, non-unit
                quaternions, bad ``times`` or ``q0``, non-positive tolerances.
            TypeError: non-numeric input.
        """
        position = as_float_tensor(position, "position")
        out_dtype, device = position.dtype, position.device
        quaternion = as_float_tensor(quaternion, "quaternion", dtype=torch.float64, device=device)
        position = position.to(torch.float64)
        if position.dim() < 2 or position.shape[-1] != 3:
            raise ValueError(f"position must have shape (*B, T, 3), got {tuple(position.shape)}")
        if quaternion.shape[:-1] != position.shape[:-1] or quaternion.shape[-1] != 4:
            raise ValueError(
                f"quaternion must have shape (*B, T, 4) = {tuple(position.shape[:-1]) + (4,)} to match "
                f"position, got {tuple(quaternion.shape)}"
            )
        quaternion = check_unit_quaternion(quaternion, "quaternion")
        if position.shape[-2] == 0:
            raise ValueError("position must hold at least one pose (T >= 1)")
        if not (position_tolerance > 0 and orientation_tolerance > 0):
            raise ValueError("position_tolerance and orientation_tolerance must be positive")
        if n_restarts < 0 or tracking_iterations < 0:
            raise ValueError("n_restarts and tracking_iterations must be >= 0")
        if restart_iterations < 1 or max_iterations < 1 or chunk_size < 1:
            raise ValueError("restart_iterations, max_iterations and chunk_size must be >= 1")
        batch, T = tuple(position.shape[:-2]), position.shape[-2]
        n = math.prod(batch)
        target_p = position.reshape(n, T, 3)
        target_q = quaternion.reshape(n, T, 4)
        lower, upper = self.joint_lower.to(target_p), self.joint_upper.to(target_p)

        if q0 is None:
            q_reference = ((lower + upper) / 2).expand(n, N_JOINTS)
        else:
            q0 = as_float_tensor(q0, "q0", dtype=torch.float64, device=device)
            if q0.shape == (N_JOINTS,):
                q_reference = q0.expand(n, N_JOINTS)
            elif tuple(q0.shape) == batch + (N_JOINTS,):
                q_reference = q0.reshape(n, N_JOINTS)
            else:
                raise ValueError(f"q0 must have shape (7,) or (*B, 7) = {batch + (N_JOINTS,)}, got {tuple(q0.shape)}")
            q_reference = torch.maximum(torch.minimum(q_reference, upper), lower)
        generator = generator if generator is not None else torch.Generator().manual_seed(0)
        dls = dict(damping=damping, lm_damping=lm_damping, max_step=max_step)
        converge = dict(
            converged_position=1e-3 * position_tolerance, converged_orientation=1e-3 * orientation_tolerance
        )

        with torch.no_grad():
            q_first = self._initial_solutions(
                target_p[:, 0],
                target_q[:, 0],
                q_reference,
                n_restarts,
                generator,
                (position_tolerance, orientation_tolerance),
                restart_iterations,
            )
            q_first = self._refine(q_first, target_p[:, 0], target_q[:, 0], max_iterations, **dls, **converge)
            rows = torch.arange(n, device=device)
            trajectory = [q_first.unsqueeze(1)]
            # The warm start is the last *good* solution (residual within 10x the tolerances), so
            # a stretch of unreachable poses does not drag the arm into a stretched, singular
            # configuration the poses after it cannot recover from.
            last, last_index, velocity = q_first, torch.zeros(n, 1, 1, device=device), torch.zeros_like(q_first)
            for start in range(1, T, chunk_size):
                stop = min(start + chunk_size, T)
                k = stop - start
                # Each pose of the chunk starts from the last good solution, extrapolated at its velocity.
                index = torch.arange(start, stop, device=device, dtype=last.dtype).reshape(1, k, 1)
                guess = last.unsqueeze(1) + (index - last_index) * velocity.unsqueeze(1)
                q = torch.maximum(torch.minimum(guess, upper), lower).reshape(n * k, N_JOINTS)
                chunk_p = target_p[:, start:stop].reshape(n * k, 3)
                chunk_q = target_q[:, start:stop].reshape(n * k, 4)
                for _ in range(tracking_iterations):
                    e, J = self._pose_error(q, chunk_p, chunk_q)
                    q = self._dls_step(q, e, J, **dls)
                e, _ = self._pose_error(q, chunk_p, chunk_q, with_jacobian=False)
                good = (e[:, :3].norm(dim=-1) <= 10 * position_tolerance) & (
                    e[:, 3:].norm(dim=-1) <= 10 * orientation_tolerance
                )
                q, good = q.reshape(n, k, N_JOINTS), good.reshape(n, k)
                trajectory.append(q)
                any_good = good.any(-1)
                newest = (k - 1) - good.flip(-1).to(torch.int64).argmax(-1)  # last good pose of the chunk
                new_last = q[rows, newest]
                new_index = (start + newest).to(last.dtype).reshape(n, 1, 1)
                new_velocity = (new_last - last) / (new_index - last_index).reshape(n, 1)
                velocity = torch.where(any_good.unsqueeze(-1), new_velocity, torch.zeros_like(velocity))
                last = torch.where(any_good.unsqueeze(-1), new_last, last)
                last_index = torch.where(any_good.reshape(n, 1, 1), new_index, last_index)
            q = torch.cat(trajectory, dim=1).reshape(n * T, N_JOINTS)
            flat_p, flat_q = target_p.reshape(n * T, 3), target_q.reshape(n * T, 4)
            q = self._refine(q, flat_p, flat_q, max_iterations, **dls, **converge)
            e, _ = self._pose_error(q, flat_p, flat_q, with_jacobian=False)
            q, e = self._retry_unreachable(
                q.reshape(n, T, N_JOINTS),
                e.reshape(n, T, 6),
                target_p,
                target_q,
                q_reference,
                (position_tolerance, orientation_tolerance),
                n_restarts,
                restart_iterations,
                max_iterations,
                generator,
                dls,
                converge,
            )

        q = q.reshape(*batch, T, N_JOINTS)
        position_error = e[..., :3].norm(dim=-1).reshape(*batch, T)
        orientation_error = e[..., 3:].norm(dim=-1).reshape(*batch, T)
        reachable = (position_error <= position_tolerance) & (orientation_error <= orientation_tolerance)
        if T > 1:
            max_joint_step = (q[..., 1:, :] - q[..., :-1, :]).abs().amax(dim=(-1, -2))
        else:
            max_joint_step = torch.zeros(batch, dtype=q.dtype, device=device)
        joint_velocity = velocity_violations = None
        velocity_limit = self.velocity_limit.to(q)
        if times is not None:
            joint_velocity, velocity_violations = self._joint_velocity(q, times, batch, T, velocity_limit)
        if not bool(reachable.all()):
            logger.warning(
                "inverse_kinematics: %d of %d poses are unreachable (position error up to %.3g m)",
                int((~reachable).sum()),
                reachable.numel(),
                float(position_error.max()),
            )
        return IKResult(
            q=q.to(out_dtype),
            position_error=position_error.to(out_dtype),
            orientation_error=orientation_error.to(out_dtype),
            reachable=reachable,
            max_joint_step=max_joint_step.to(out_dtype),
            position_tolerance=float(position_tolerance),
            orientation_tolerance=float(orientation_tolerance),
            joint_velocity=None if joint_velocity is None else joint_velocity.to(out_dtype),
            velocity_limit=velocity_limit.to(out_dtype),
            velocity_violations=velocity_violations,
        )

    @staticmethod
    def _joint_velocity(q: torch.Tensor, times: Any, batch: tuple[int, ...], T: int, limit: torch.Tensor):
        times = as_float_tensor(times, "times", dtype=q.dtype, device=q.device)
        if times.dim() == 1:
            check_times(times, "times")
        elif tuple(times.shape) == batch + (T,):
            for row in times.reshape(-1, T):
                check_times(row, "times")
        else:
            raise ValueError(f"times must have shape (T,) or (*B, T) with T = {T}, got {tuple(times.shape)}")
        if times.shape[-1] != T:
            raise ValueError(f"times must hold T = {T} times, got {times.shape[-1]}")
        dt = (times[..., 1:] - times[..., :-1]).unsqueeze(-1)
        velocity = (q[..., 1:, :] - q[..., :-1, :]) / dt
        return velocity, (velocity.abs() > limit).any(-1)
