"""An inverse-kinematics solver configured once: :class:`IKOptions` (the settings) with the arm
they apply to, :class:`IKSolver`, and the arm's IK entry points (:class:`ArmInverseKinematics`).

pytorch-kinematics' ``PseudoInverseIK`` holds its settings the same way: a caller that solves again
and again (the online loop's ticks, :func:`torchpwlfd.joint` fits) builds the solver once with
:meth:`Arm.ik_solver <ArmInverseKinematics.ik_solver>` and calls :meth:`IKSolver.solve` (the
trajectory IK of :meth:`~torchpwlfd.robots.Arm.inverse_kinematics`) or :meth:`IKSolver.track`
(warm-started steps, :meth:`~torchpwlfd.robots.Arm.track`) without passing a dozen keywords each
time. ``Arm.inverse_kinematics`` and ``Arm.track`` keep their signatures and defaults: each builds
the solver of its keywords and runs the same operations on the same data, so old-style calls and
solver calls agree bit for bit. The iterations themselves are :mod:`torchpwlfd.robots.ik`; what is
driven to zero (full pose, position, position and tool axis) is :mod:`torchpwlfd.robots.ik_targets`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import torch

from torchpwlfd._validation import as_float_tensor
from torchpwlfd.robots import ik as _ik
from torchpwlfd.robots import ik_targets as _targets

__all__ = ["IKOptions", "IKSolver", "ArmInverseKinematics"]


@dataclass(frozen=True)
class IKOptions:
    """The settings of an :class:`IKSolver` (see :meth:`~torchpwlfd.robots.Arm.inverse_kinematics`
    for the stages they steer). Checked on construction.

    Attributes:
        position_tolerance: m, a pose counts as reachable below it (default 1 mm).
        orientation_tolerance: rad (default 0.01 rad).
        n_restarts: random restarts for the first pose.
        restart_iterations: most steps from each restart for the first pose.
        chunk_size: samples solved jointly per tracking chunk.
        tracking_iterations: steps per chunk in the tracking pass of :meth:`IKSolver.solve`.
        max_iterations: most steps of the refinement.
        damping: constant DLS damping (m^2).
        lm_damping: Levenberg-Marquardt damping factor: ``lm_damping * |e|^2`` is added.
        max_step: longest joint step per iteration (rad).
        null_space_gain: pull toward ``rest_posture`` per step in :meth:`IKSolver.solve`
            (redundant arms; 0 disables it).
        generator: random restarts, drawn from it (and advancing it) on every solve; None: a
            generator seeded with ``seed`` on every solve, so every solve is reproducible.
        seed: the restarts' seed where ``generator`` is None.
        track_iterations: most steps of one :meth:`IKSolver.track` call.
        track_null_space_gain: the null-space pull of :meth:`IKSolver.track`; default none, so a
            warm start that already meets its pose stays exactly where it is.

    Raises:
        ValueError: non-positive tolerances, negative ``n_restarts``, ``tracking_iterations`` or
            ``track_iterations``, ``restart_iterations``, ``max_iterations`` or ``chunk_size`` below 1.
    """

    position_tolerance: float = 1e-3
    orientation_tolerance: float = 1e-2
    n_restarts: int = 16
    restart_iterations: int = 20
    chunk_size: int = 10
    tracking_iterations: int = 2
    max_iterations: int = 50
    damping: float = 1e-6
    lm_damping: float = 0.1
    max_step: float = 0.5
    null_space_gain: float = 0.01
    generator: torch.Generator | None = None
    seed: int = 0
    track_iterations: int = 4
    track_null_space_gain: float = 0.0

    def __post_init__(self) -> None:
        if not (self.position_tolerance > 0 and self.orientation_tolerance > 0):
            raise ValueError("position_tolerance and orientation_tolerance must be positive")
        if self.n_restarts < 0 or self.tracking_iterations < 0:
            raise ValueError("n_restarts and tracking_iterations must be >= 0")
        if self.restart_iterations < 1 or self.max_iterations < 1 or self.chunk_size < 1:
            raise ValueError("restart_iterations, max_iterations and chunk_size must be >= 1")
        if self.track_iterations < 0:
            raise ValueError(f"track_iterations (track's iterations) must be >= 0, got {self.track_iterations}")

    @property
    def tolerance(self) -> tuple[float, float]:
        """``(position_tolerance, orientation_tolerance)``: m, rad."""
        return (self.position_tolerance, self.orientation_tolerance)


class IKSolver:
    """The inverse kinematics of one arm with fixed :class:`IKOptions`; build it once (e.g.
    ``arm.ik_solver(position_tolerance=1e-4)``) and reuse it.

    Holds no tensors of its own: the joint limits, rest posture and frames are read from the arm at
    every call, so ``arm.to(...)`` or an in-place change of its buffers applies to the next solve.

    Args:
        arm: the :class:`~torchpwlfd.robots.Arm` (or any object with its kinematics and limits).
        options: the settings; default :class:`IKOptions`'s defaults.
    """

    def __init__(self, arm: Any, options: IKOptions | None = None):
        if options is not None and not isinstance(options, IKOptions):
            raise TypeError(f"options must be an IKOptions, got {type(options).__name__}")
        self.arm = arm
        self.options = options if options is not None else IKOptions()

    def __repr__(self) -> str:
        return f"IKSolver(arm={type(self.arm).__name__}, options={self.options})"

    def replace(self, **changes: Any) -> "IKSolver":
        """A solver of the same arm with some options changed (:func:`dataclasses.replace`)."""
        return IKSolver(self.arm, dataclasses.replace(self.options, **changes))

    def step(self, like: torch.Tensor, null_space_gain: float | None = None) -> _ik.IKStep:
        """The settings of one step of the IK core in ``like``'s dtype and device (the arm's
        :meth:`~torchpwlfd.robots.Arm.ik_step`); ``null_space_gain`` default ``options.null_space_gain``."""
        o = self.options
        gain = o.null_space_gain if null_space_gain is None else null_space_gain
        return self.arm.ik_step(like, o.damping, o.lm_damping, o.max_step, gain, o.position_tolerance)

    def _generator(self) -> torch.Generator:
        if self.options.generator is not None:
            return self.options.generator
        return torch.Generator().manual_seed(self.options.seed)

    def _reference(self, q0: Any, batch: tuple[int, ...], like: torch.Tensor) -> torch.Tensor:
        arm = self.arm
        n, J = math.prod(batch), arm.n_joints
        if q0 is None:
            return arm.rest_posture.to(like).expand(n, J)
        q0 = as_float_tensor(q0, "q0", dtype=torch.float64, device=like.device)
        if tuple(q0.shape) == (J,):
            reference = q0.expand(n, J)
        elif tuple(q0.shape) == batch + (J,):
            reference = q0.reshape(n, J)
        else:
            raise ValueError(f"q0 must have shape ({J},) or (*B, {J}) = {batch + (J,)}, got {tuple(q0.shape)}")
        return torch.maximum(torch.minimum(reference, arm.joint_upper.to(like)), arm.joint_lower.to(like))

    def solve(
        self, position: Any, quaternion: Any = None, *, tool_axis: Any = None, axis_direction: Any = None,
        q0: Any = None, times: Any = None,
    ) -> _ik.IKResult:
        """Joint targets for tool-pose trajectories: :meth:`~torchpwlfd.robots.Arm.inverse_kinematics`
        (its docstring describes the stages, arguments and errors) with this solver's options.

        Returns:
            :class:`~torchpwlfd.robots.IKResult`, tensors in ``position``'s dtype and device.
        """
        arm, o = self.arm, self.options
        targets = _targets.resolve_targets(arm, position, quaternion, tool_axis, axis_direction, "inverse_kinematics")
        position = targets.position
        batch, T = tuple(position.shape[:-2]), position.shape[-2]
        n = math.prod(batch)
        target_p = position.reshape(n, T, 3)
        target_q = targets.orientation.reshape(n, T, targets.orientation.shape[-1])
        q_reference = self._reference(q0, batch, target_p)
        sample_lower, sample_upper = (v.to(target_p) for v in arm.sample_range())
        options = _ik.TrajectoryOptions(
            tolerance=o.tolerance, n_restarts=o.n_restarts, restart_iterations=o.restart_iterations,
            chunk_size=o.chunk_size, tracking_iterations=o.tracking_iterations, max_iterations=o.max_iterations,
            generator=self._generator(), sample_lower=sample_lower, sample_upper=sample_upper,
        )
        step = self.step(target_p)
        q, e = _ik.solve_trajectories(targets.objective, target_p, target_q, q_reference, step, options)
        return _targets.ik_result(arm, q, e, batch, T, times, options.tolerance, targets)

    def track(
        self, q: Any, position: Any, quaternion: Any = None, *, tool_axis: Any = None, axis_direction: Any = None,
        return_residual: bool = False,
    ) -> tuple[torch.Tensor, ...]:
        """A few warm-started steps from ``q``: :meth:`~torchpwlfd.robots.Arm.track` (its docstring
        describes the arguments, results and errors) with this solver's tolerances, damping,
        ``max_step``, ``track_iterations`` and ``track_null_space_gain``."""
        arm, o = self.arm, self.options
        q = arm.clamp(arm.check_joints(q).to(torch.float64))
        position = as_float_tensor(position, "position", device=q.device)
        if q.dim() != 2 or tuple(position.shape) != (q.shape[0], 3):
            raise ValueError(
                f"track: q (N, J) and position (N, 3) must agree, got {tuple(q.shape)}, {tuple(position.shape)}"
            )
        targets = _targets.resolve_targets(arm, position, quaternion, tool_axis, axis_direction, "track")
        position, orientation = targets.position, targets.orientation
        step = self.step(q, o.track_null_space_gain)
        converged = (0.1 * o.position_tolerance, 0.1 * o.orientation_tolerance)
        with torch.no_grad():
            q, e = _ik.solve(targets.objective, q, position, orientation, step, o.track_iterations, converged,
                             stall_iterations=None)
        free = targets.kind == _targets.POSITION  # the orientation is not constrained: NaN
        rotation_error = torch.full_like(e[:, 0], math.nan) if free else e[:, 3:].norm(dim=-1)
        if return_residual:
            return q, e[:, :3].norm(dim=-1), rotation_error, e
        return q, e[:, :3].norm(dim=-1), rotation_error


class ArmInverseKinematics:
    """The inverse-kinematics entry points of a serial arm (a mixin of :class:`~torchpwlfd.robots.Arm`):
    each builds an :class:`IKSolver` of its keywords; :meth:`ik_solver` builds one to keep."""

    joint_lower: torch.Tensor
    joint_upper: torch.Tensor
    rest_posture: torch.Tensor

    def ik_solver(self, options: IKOptions | None = None, **changes: Any) -> IKSolver:
        """An :class:`IKSolver` of this arm, configured once: ``options`` (default
        :class:`IKOptions`'s defaults) with the keywords ``changes`` replacing some of them
        (``arm.ik_solver(position_tolerance=1e-4, n_restarts=32)``).

        Raises:
            ValueError: bad settings (:class:`IKOptions`).
            TypeError: an unknown keyword, ``options`` not an :class:`IKOptions`.
        """
        if options is not None and not isinstance(options, IKOptions):
            raise TypeError(f"options must be an IKOptions, got {type(options).__name__}")
        if options is None:
            return IKSolver(self, IKOptions(**changes))
        return IKSolver(self, dataclasses.replace(options, **changes) if changes else options)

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
            ValueError: shapes that do not agree, too few joints for the objective, NaN, non-positive
                tolerances, negative ``iterations``.

        To track again and again with the same settings, build the solver once
        (:meth:`ik_solver` with ``track_iterations=`` and ``track_null_space_gain=``) and call its
        :meth:`IKSolver.track`: the same steps.
        """
        solver = self.ik_solver(
            position_tolerance=position_tolerance, orientation_tolerance=orientation_tolerance, damping=damping,
            lm_damping=lm_damping, max_step=max_step, track_iterations=iterations,
            track_null_space_gain=null_space_gain,
        )
        return solver.track(q, position, quaternion, tool_axis=tool_axis, axis_direction=axis_direction,
                            return_residual=return_residual)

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
        solver = self.ik_solver(
            position_tolerance=position_tolerance, orientation_tolerance=orientation_tolerance,
            n_restarts=n_restarts, restart_iterations=restart_iterations, chunk_size=chunk_size,
            tracking_iterations=tracking_iterations, max_iterations=max_iterations, damping=damping,
            lm_damping=lm_damping, max_step=max_step, null_space_gain=null_space_gain, generator=generator,
        )
        return solver.solve(position, quaternion, tool_axis=tool_axis, axis_direction=axis_direction, q0=q0,
                            times=times)
