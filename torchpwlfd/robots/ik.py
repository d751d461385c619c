"""The one inverse-kinematics core: batched, warm-started damped least squares inside the joint limits.

Every caller solves with :func:`solve` (the arm's :meth:`~torchpwlfd.robots.Arm.inverse_kinematics`,
its :meth:`~torchpwlfd.robots.Arm.track` used by the online loop, and the trajectory stages
below). One iteration is one pass of pytorch-kinematics' Jacobian, which returns the end-effector
pose with it, and one step

    dq = J_a^T (J_a J_a^T + mu I)^-1 e + k s (I - J_a^T (J_a J_a^T + mu I)^-1 J_a) (q_rest - q),
    mu = damping + lm_damping |e|^2,   s = min(1, |e| / null_space_scale)

with ``e = (p* - p, log(q* q^-1))`` the world pose residual and ``J_a`` the Jacobian whose columns
of joints sitting at a limit (and pushed past it) are zeroed: an active set, so the other joints
take over instead of the step stalling against a clamp. The same step solves the position alone
(``e = p* - p``) or the position and one tool axis (5 residuals): those residuals are defined in
:mod:`~torchpwlfd.robots.ik_targets`, the core only reads their width. The second term (arms with
more joints than residuals) pulls the self-motion toward a rest posture without moving the tool to first order; it
fades with the residual (``s``), because its second-order effect on the pose would otherwise keep
a converging solve from ever getting below the tolerance.

pytorch-kinematics' ``PseudoInverseIK`` (0.10, read from its source) batches random restarts of
many problems well, but is not used: it keeps, per problem, the first iterate inside the
tolerance (no refinement), clamps at the limits (which stalls when a joint sits there), and
iterates every problem and restart in lockstep for its whole iteration budget, so a batch of `B`
trajectories pays for the slowest restart of each step (the first poses of 32 iiwa trajectories
took 2.3x as long through it as through :func:`solve`, whose converged candidates drop out). The
restarts (:func:`initial_solutions`) therefore run through :func:`solve` too; pytorch-kinematics
provides the chain the kinematics are read from (:class:`~torchpwlfd.robots.arm.SerialKinematics`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
from dataclasses import dataclass
from typing import Any, Protocol

import pytorch_kinematics as pk  # the chain type only
import torch

from torchpwlfd._threads import elements, latency_path
from torchpwlfd._validation import as_float_tensor, check_times

__all__ = ["IKResult", "IKStep", "allocating_on", "dls_step", "solve", "initial_solutions", "solve_trajectories", "joint_velocity"]

logger = logging.getLogger(__name__)


def allocating_on(device: torch.device | str):
    """A context in which tensors created without ``device=`` land on ``device``: pytorch-kinematics
    allocates some intermediates on the default device. A no-op (no function-mode overhead on the
    hot path) where the default already is ``device``."""
    device = torch.device(device)
    if torch.get_default_device() == device:
        return contextlib.nullcontext()
    return device


class _Kinematics(Protocol):
    """What the solver needs of an arm (:class:`~torchpwlfd.robots.Arm` provides it)."""

    n_joints: int

    def pose_error(self, q: torch.Tensor, target_p: torch.Tensor, target_q: torch.Tensor, with_jacobian: bool = True): ...

    def flange_goal(self, target_p: torch.Tensor, target_q: torch.Tensor) -> torch.Tensor: ...

    def chain(self, dtype: torch.dtype, device: torch.device | str) -> pk.SerialChain: ...


@dataclass(frozen=True, eq=False)
class IKResult:
    """Joint targets for a pose trajectory and how well they reach it (`J` = the arm's joint count).

    Attributes:
        q: `(*B, T, J)` joint positions (rad, m for prismatic joints), always inside the URDF limits.
        position_error: `(*B, T)` distance (m) between the tool position reached by ``q`` (forward
            kinematics) and the requested one.
        orientation_error: `(*B, T)` geodesic angle (rad) between reached and requested orientation;
            for ``objective="position+axis"`` the angle between the tool axis and its target direction
            (the roll about it is free); NaN for ``objective="position"`` (not constrained).
        reachable: `(*B, T)` ``position_error <= position_tolerance`` and (unless the orientation is
            free) ``orientation_error <= orientation_tolerance``. Where False, ``q`` is the closest
            in-limit configuration found, *not* a solution: do not send it to a robot unflagged.
        max_joint_step: `(*B,)` largest change of any joint between consecutive samples; a
            branch switch (elbow flip) shows up here as a jump.
        position_tolerance: m, used for ``reachable``.
        orientation_tolerance: rad, used for ``reachable``.
        joint_velocity: `(*B, T - 1, J)` finite-difference joint velocities over each sample
            interval, or None when no ``times`` were given.
        velocity_limit: `(J,)` joint velocity limits.
        velocity_violations: `(*B, T - 1)` True where some joint exceeds its velocity limit on that
            interval, or None when no ``times`` were given.
        objective: what was solved: ``"pose"`` (position and orientation), ``"position"`` (position
            only) or ``"position+axis"`` (position and one tool axis), see :mod:`~torchpwlfd.robots.ik_targets`.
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
    objective: str = "pose"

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
        )
        if self.objective == "position":
            text += "orientation free"
        else:
            text += f"max_orientation_error={float(self.orientation_error.max()):.3g} rad"
            text += "" if self.objective == "pose" else f" ({self.objective})"
        if self.velocity_violations is not None:
            text += f", velocity_violations={int(self.velocity_violations.sum())}"
        return text + ")"


@dataclass(frozen=True)
class IKStep:
    """The limits and settings of one damped-least-squares step (see the module docstring).

    Attributes:
        lower, upper: `(J,)` joint limits.
        rest: `(J,)` rest posture of the null-space pull, or None for no pull.
        damping: constant damping (m^2).
        lm_damping: Levenberg-Marquardt factor on ``|e|^2``.
        max_step: longest joint step per iteration (rad); longer steps are shortened.
        null_space_gain: ``k``, the fraction of the distance to ``rest`` taken per step in the null space.
        null_space_scale: residual norm (m and rad together) above which the pull acts in full.
    """

    lower: torch.Tensor
    upper: torch.Tensor
    rest: torch.Tensor | None
    damping: float = 1e-6
    lm_damping: float = 0.1
    max_step: float = 0.5
    null_space_gain: float = 0.0
    null_space_scale: float = 1e-2


#: Most problems :func:`solve` iterates on at once (see there).
SOLVE_BLOCK = 1024


def dls_step(q: torch.Tensor, e: torch.Tensor, J: torch.Tensor, step: IKStep) -> torch.Tensor:
    """One step from ``q (N, J)`` with residual ``e (N, m)`` and Jacobian ``J (N, m, J)`` (module
    docstring; ``m`` = 6 for a full pose, 3 or 5 for the objectives of :mod:`~torchpwlfd.robots.ik_targets`).
    The null-space pull acts where the arm has more joints than residuals (``J > m``)."""
    lower, upper = step.lower, step.upper
    eye = torch.eye(e.shape[-1], dtype=q.dtype, device=q.device)
    mu = (step.damping + step.lm_damping * (e * e).sum(-1)).reshape(-1, 1, 1)
    pull = step.rest is not None and step.null_space_gain > 0 and q.shape[-1] > e.shape[-1]

    def direction(Jm: torch.Tensor) -> torch.Tensor:
        Jt = Jm.transpose(-1, -2)
        A = Jm @ Jt + mu * eye
        dq = (Jt @ torch.linalg.solve(A, e.unsqueeze(-1))).squeeze(-1)
        if pull:
            fade = (e.norm(dim=-1, keepdim=True) / step.null_space_scale).clamp(max=1.0)
            toward = (step.null_space_gain * fade * (step.rest - q)).unsqueeze(-1)
            dq = dq + (toward - Jt @ torch.linalg.solve(A, Jm @ toward)).squeeze(-1)
        return dq

    dq = direction(J)
    blocked = ((q <= lower) & (dq < 0)) | ((q >= upper) & (dq > 0))
    if bool(blocked.any()):
        dq = direction(J * (~blocked).unsqueeze(-2).to(J.dtype))
    # A step longer than max_step (near singularities, unreachable targets) is shortened.
    scale = (step.max_step / dq.abs().amax(-1, keepdim=True).clamp_min(1e-300)).clamp(max=1.0)
    return torch.maximum(torch.minimum(q + scale * dq, upper), lower)


@latency_path(lambda arm, q, *_, **__: 6 * elements(q))  # the Jacobians (N, 6, J)
def solve(
    arm: _Kinematics,
    q: torch.Tensor,
    target_p: torch.Tensor,
    target_q: torch.Tensor,
    step: IKStep,
    iterations: int,
    converged: tuple[float, float],
    stall_iterations: int | None = 3,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Warm-started DLS on every problem of ``q (N, J)`` independently.

    A problem is frozen (and no longer computed) once its residual is within ``converged`` (m, rad)
    or, with ``stall_iterations``, after that many iterations without a (relative 1e-9)
    improvement (an unreachable target). At most ``iterations`` steps.

    Problems are independent, so more than :data:`SOLVE_BLOCK` of them are solved block by block:
    the same answer, with the intermediates of an iteration (a few `(N, J, 3, 3)` stacks) of cache
    size rather than megabytes for the thousands of poses of a batched trajectory solve.

    Returns:
        ``q (N, J)`` and the residual ``e (N, m)`` at it (``m`` = 6 for a full pose).
    """
    if q.shape[0] > SOLVE_BLOCK:
        blocks = [
            solve(arm, q[i:i + SOLVE_BLOCK], target_p[i:i + SOLVE_BLOCK], target_q[i:i + SOLVE_BLOCK], step,
                  iterations, converged, stall_iterations)
            for i in range(0, q.shape[0], SOLVE_BLOCK)
        ]
        return torch.cat([b[0] for b in blocks]), torch.cat([b[1] for b in blocks])
    q = q.clone()
    e_out = None  # (N, m), set by the first iteration (every problem is active there)
    active = torch.arange(q.shape[0], device=q.device)
    best = torch.full((q.shape[0],), math.inf, dtype=q.dtype, device=q.device)
    no_progress = torch.zeros(q.shape[0], dtype=torch.long, device=q.device)
    everyone = True  # no problem frozen yet: no gathers (the common case of a warm-started tick)
    for iteration in range(iterations + 1):
        if active.numel() == 0:
            break
        qa = q if everyone else q[active]
        last = iteration == iterations
        if everyone:
            e, J = arm.pose_error(qa, target_p, target_q, with_jacobian=not last)
            e_out = e
        else:
            e, J = arm.pose_error(qa, target_p[active], target_q[active], with_jacobian=not last)
            e_out[active] = e
        if last:
            break
        pos, rot = e[:, :3].norm(dim=-1), e[:, 3:].norm(dim=-1)
        done = (pos <= converged[0]) & (rot <= converged[1])
        if stall_iterations is not None:
            err = pos + rot
            improved = err < best[active] * (1 - 1e-9)
            no_progress[active] = torch.where(improved, 0, no_progress[active] + 1)
            best[active] = torch.minimum(best[active], err)
            done = done | (no_progress[active] >= stall_iterations)
        keep = ~done
        if bool(keep.all()):
            moved = dls_step(qa, e, J, step)
            if everyone:
                q = moved
            else:
                q[active] = moved
            continue
        everyone = False
        if bool(keep.any()):
            moved = dls_step(qa[keep], e[keep], J[keep], step)
            q[active[keep]] = moved
        active = active[keep]
    if e_out is None:  # no problem at all: the residual's width from the arm
        e_out, _ = arm.pose_error(q, target_p, target_q, with_jacobian=False)
    return q, e_out


def initial_solutions(
    arm: _Kinematics,
    target_p: torch.Tensor,
    target_q: torch.Tensor,
    q_reference: torch.Tensor,
    n_restarts: int,
    generator: torch.Generator,
    tolerance: tuple[float, float],
    iterations: int,
    step: IKStep,
    sample_lower: torch.Tensor,
    sample_upper: torch.Tensor,
) -> torch.Tensor:
    """Solve isolated poses from ``q_reference (N, J)`` plus random restarts, all candidates of all
    problems in one :func:`solve` (each candidate frozen once within ``tolerance`` or stalled); pick
    per problem the converged candidate nearest ``q_reference`` (normalised by the joint ranges),
    else the one with the least residual.

    Restarts are drawn uniformly in ``[sample_lower, sample_upper]`` (the joint limits, or +-pi for
    unlimited joints), the same set for every problem, so a problem's answer does not depend on
    which other problems share the batch.
    """
    n, dof = target_p.shape[0], q_reference.shape[-1]
    random = torch.rand(n_restarts, dof, generator=generator, dtype=torch.float64, device=generator.device).to(target_p)
    random = sample_lower + (sample_upper - sample_lower) * random
    candidates = torch.cat([q_reference.unsqueeze(1), random.unsqueeze(0).expand(n, -1, -1)], dim=1)
    n_candidates = candidates.shape[1]
    q_all, e = solve(
        arm, candidates.reshape(-1, dof), target_p.repeat_interleave(n_candidates, 0),
        target_q.repeat_interleave(n_candidates, 0), step, iterations, tolerance,
    )
    q_all = q_all.reshape(n, n_candidates, dof)
    pos = e[:, :3].norm(dim=-1).reshape(n, n_candidates)
    rot = e[:, 3:].norm(dim=-1).reshape(n, n_candidates)
    ok = (pos <= tolerance[0]) & (rot <= tolerance[1])
    distance = (((q_all - q_reference.unsqueeze(1)) / (sample_upper - sample_lower)) ** 2).sum(-1)
    score = torch.where(ok, distance, math.inf + distance)
    choice = torch.where(ok.any(-1), score.argmin(-1), (pos + rot).argmin(-1))
    logger.debug("first pose: %d of %d problems converged", int(ok.any(-1).sum()), n)
    return q_all[torch.arange(n, device=q_all.device), choice]


@dataclass(frozen=True)
class TrajectoryOptions:
    """Settings of :func:`solve_trajectories` (see :meth:`~torchpwlfd.robots.Arm.inverse_kinematics`)."""

    tolerance: tuple[float, float]
    n_restarts: int
    restart_iterations: int
    chunk_size: int
    tracking_iterations: int
    max_iterations: int
    generator: torch.Generator
    sample_lower: torch.Tensor
    sample_upper: torch.Tensor

    @property
    def converged(self) -> tuple[float, float]:
        return (1e-3 * self.tolerance[0], 1e-3 * self.tolerance[1])


def _first_poses(arm, target_p, target_q, reference, step: IKStep, options: TrajectoryOptions) -> torch.Tensor:
    q = initial_solutions(
        arm, target_p, target_q, reference, options.n_restarts, options.generator, options.tolerance,
        options.restart_iterations, step, options.sample_lower, options.sample_upper,
    )
    return solve(arm, q, target_p, target_q, step, options.max_iterations, options.converged)[0]


def _track_chunks(arm, target_p, target_q, q_first, step: IKStep, options: TrajectoryOptions) -> torch.Tensor:
    """Walk the trajectories in chunks: every pose of a chunk starts from the last good solution,
    extrapolated at its joint velocity; returns ``q (n, T, J)``."""
    n, T = target_p.shape[:2]
    dof = q_first.shape[-1]
    rows = torch.arange(n, device=q_first.device)
    trajectory = [q_first.unsqueeze(1)]
    # The warm start is the last *good* solution (residual within 10x the tolerances), so a
    # stretch of unreachable poses does not drag the arm into a stretched, singular
    # configuration the poses after it cannot recover from.
    last, velocity = q_first, torch.zeros_like(q_first)
    last_index = q_first.new_zeros(n, 1, 1)
    good_p, good_r = 10 * options.tolerance[0], 10 * options.tolerance[1]
    for start in range(1, T, options.chunk_size):
        stop = min(start + options.chunk_size, T)
        k = stop - start
        index = torch.arange(start, stop, device=last.device, dtype=last.dtype).reshape(1, k, 1)
        guess = last.unsqueeze(1) + (index - last_index) * velocity.unsqueeze(1)
        guess = torch.maximum(torch.minimum(guess, step.upper), step.lower).reshape(n * k, dof)
        q, e = solve(
            arm, guess, target_p[:, start:stop].reshape(n * k, 3),
            target_q[:, start:stop].reshape(n * k, target_q.shape[-1]),
            step, options.tracking_iterations, options.converged, stall_iterations=None,
        )
        good = (e[:, :3].norm(dim=-1) <= good_p) & (e[:, 3:].norm(dim=-1) <= good_r)
        q, good = q.reshape(n, k, dof), good.reshape(n, k)
        trajectory.append(q)
        any_good = good.any(-1)
        newest = (k - 1) - good.flip(-1).to(torch.int64).argmax(-1)  # last good pose of the chunk
        new_last = q[rows, newest]
        new_index = (start + newest).to(last.dtype).reshape(n, 1, 1)
        new_velocity = (new_last - last) / (new_index - last_index).reshape(n, 1)
        velocity = torch.where(any_good.unsqueeze(-1), new_velocity, torch.zeros_like(velocity))
        last = torch.where(any_good.unsqueeze(-1), new_last, last)
        last_index = torch.where(any_good.reshape(n, 1, 1), new_index, last_index)
    return torch.cat(trajectory, dim=1)


def _out_of_tolerance(e: torch.Tensor, tol: tuple[float, float]) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Poses of ``e (n, T, m)`` out of tolerance `(n, T)`, and for each pose the index of the last
    pose at or before it within tolerance `(n, T)` (-1: none); ``None`` for it when all are within."""
    bad = (e[..., :3].norm(dim=-1) > tol[0]) | (e[..., 3:].norm(dim=-1) > tol[1])
    if not bool(bad.any()):
        return bad, None
    n, T = bad.shape
    index = torch.arange(T, device=e.device).expand(n, T)
    return bad, torch.where(~bad, index, -1).cummax(dim=-1).values


def _retry_unreachable(arm, q, e, target_p, target_q, q_reference, step: IKStep, options: TrajectoryOptions):
    """Re-solve poses still out of tolerance (``q (n, T, J)``, ``e (n, T, m)``) from random restarts,
    nearest the solution of the last reachable pose before each (so poses after a gap share one
    branch); a new solution replaces the old only where it is within tolerance."""
    n, T, dof = q.shape
    tol = options.tolerance
    bad, last_good = _out_of_tolerance(e, tol)
    if last_good is None:
        return q, e
    reference = torch.where(
        (last_good >= 0).unsqueeze(-1),
        q[torch.arange(n, device=q.device).unsqueeze(-1), last_good.clamp(min=0)],
        q_reference.unsqueeze(1).expand(n, T, dof),
    )
    which = bad.nonzero(as_tuple=True)
    q_new = _first_poses(arm, target_p[which], target_q[which], reference[which], step, options)
    e_new, _ = arm.pose_error(q_new, target_p[which], target_q[which], with_jacobian=False)
    fixed = (e_new[:, :3].norm(dim=-1) <= tol[0]) & (e_new[:, 3:].norm(dim=-1) <= tol[1])
    q, e = q.clone(), e.clone()
    rows, cols = which[0][fixed], which[1][fixed]
    q[rows, cols], e[rows, cols] = q_new[fixed], e_new[fixed]
    return q, e


class _ToleranceScaled:
    """An arm whose residual and Jacobian rows are divided by the tolerances (m for the position rows,
    rad for the orientation rows), so that one unit of residual is one tolerance in either."""

    def __init__(self, arm: _Kinematics, tolerance: tuple[float, float]):
        self.arm, self.n_joints, self.tolerance = arm, arm.n_joints, tolerance

    def pose_error(self, q: torch.Tensor, target_p: torch.Tensor, target_q: torch.Tensor, with_jacobian: bool = True):
        e, J = self.arm.pose_error(q, target_p, target_q, with_jacobian=with_jacobian)
        w = torch.cat([e.new_full((3,), 1 / self.tolerance[0]), e.new_full((e.shape[-1] - 3,), 1 / self.tolerance[1])])
        return e * w, (None if J is None else J * w.unsqueeze(-1))


def _levenberg_marquardt(
    arm: _Kinematics, q: torch.Tensor, target_p: torch.Tensor, target_q: torch.Tensor, step: IKStep, iterations: int,
) -> torch.Tensor:
    """Levenberg-Marquardt with step acceptance from ``q (N, J)``: per problem, a step is kept only
    where it lowers ``|e|^2``; the damping ``lam`` then shrinks (/3), else it grows (x4) and the
    step is retried from the same ``q``. Steps are clamped to the joint limits (projected LM), so
    ``|e|^2`` never increases. ``iterations`` steps. Returns ``q (N, J)``.

    Why beside :func:`dls_step`: its damping follows the residual only, which suits reachable
    targets; at a target just beyond reach the arm is stretched, the Jacobian is near singular in
    the one direction the residual cannot shrink in, and lightly damped Gauss-Newton steps
    overshoot back and forth across the singularity. Accepting only descending steps makes the
    damping as large as the curvature needs.
    """
    # Start close to Gauss-Newton (lam small against J J^T); the clamp only keeps lam positive
    # and finite, the acceptance test does the rest.
    lam = q.new_full((q.shape[0], 1, 1), 1e-2)
    e, J = arm.pose_error(q, target_p, target_q)
    eye = torch.eye(e.shape[-1], dtype=q.dtype, device=q.device)
    cost = (e * e).sum(-1)
    for _ in range(iterations):
        Jt = J.transpose(-1, -2)
        dq = (Jt @ torch.linalg.solve(J @ Jt + lam * eye, e.unsqueeze(-1))).squeeze(-1)
        q_try = torch.maximum(torch.minimum(q + dq, step.upper), step.lower)
        e_try, J_try = arm.pose_error(q_try, target_p, target_q)
        cost_try = (e_try * e_try).sum(-1)
        better = cost_try < cost
        q = torch.where(better.unsqueeze(-1), q_try, q)
        e = torch.where(better.unsqueeze(-1), e_try, e)
        J = torch.where(better.reshape(-1, 1, 1), J_try, J)
        cost = torch.where(better, cost_try, cost)
        lam = torch.where(better.reshape(-1, 1, 1), lam / 3, lam * 4).clamp(1e-12, 1e12)
    return q


def _retry_within_tolerance(arm, q, e, target_p, target_q, step: IKStep, options: TrajectoryOptions):
    """Re-solve poses still out of tolerance (``q (n, T, J)``, ``e (n, T, m)``) by
    :func:`_levenberg_marquardt` with the residual in units of the tolerances
    (:class:`_ToleranceScaled`); a new solution replaces the old only where it is within tolerance.

    Why: the other stages weigh 1 m like 1 rad. A pose just beyond the arm's exact reach then
    converges to the whole gap as position error with the orientation nearly exact, although
    tilting the tool by a fraction of ``orientation_tolerance`` would close the gap; measured in
    tolerances, the least-squares solution spreads the gap over both. Each pose starts from the
    solution of the last pose before it that was within tolerance (continuity along the
    trajectory) and from its own current solution; the first that ends within tolerance is kept.
    """
    n, T, dof = q.shape
    tol = options.tolerance
    bad, last_good = _out_of_tolerance(e, tol)
    if last_good is None:
        return q, e
    rows, cols = bad.nonzero(as_tuple=True)
    starts = torch.cat([q[rows, last_good[rows, cols].clamp(min=0)], q[rows, cols]])
    p2, q2 = target_p[rows, cols].repeat(2, 1), target_q[rows, cols].repeat(2, 1)
    q_new = _levenberg_marquardt(_ToleranceScaled(arm, tol), starts, p2, q2, step, options.max_iterations)
    e_new, _ = arm.pose_error(q_new, p2, q2, with_jacobian=False)
    within = ((e_new[:, :3].norm(dim=-1) <= tol[0]) & (e_new[:, 3:].norm(dim=-1) <= tol[1])).reshape(2, -1)
    pick = torch.where(within[0], 0, 1)  # the continuation start where both are within
    k = torch.arange(rows.numel(), device=q.device)
    q_new, e_new = q_new.reshape(2, -1, dof)[pick, k], e_new.reshape(2, -1, e_new.shape[-1])[pick, k]
    fixed = within.any(0)
    q, e = q.clone(), e.clone()
    q[rows[fixed], cols[fixed]], e[rows[fixed], cols[fixed]] = q_new[fixed], e_new[fixed]
    return q, e


@latency_path(lambda arm, target_p, *_, **__: 14 * elements(target_p))  # Jacobians (n, T, 6, J), J ~ 7
def solve_trajectories(
    arm: _Kinematics,
    target_p: torch.Tensor,
    target_q: torch.Tensor,
    q_reference: torch.Tensor,
    step: IKStep,
    options: TrajectoryOptions,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The stages of :meth:`~torchpwlfd.robots.Arm.inverse_kinematics` on ``target_p (n, T, 3)``,
    ``target_q (n, T, K)`` (``K`` = 4, a quaternion, for the arm's full pose; what ``arm``'s
    ``pose_error`` reads, see :mod:`~torchpwlfd.robots.ik_targets`) from ``q_reference (n, J)``;
    returns ``q (n, T, J)``, ``e (n, T, m)``."""
    n, T = target_p.shape[:2]
    # The null-space pull acts only while tracking, where every pose takes the same few steps from
    # its predecessor; in the solves to convergence the pull would differ with each pose's
    # iteration count and make neighbouring solutions jump.
    exact = dataclasses.replace(step, null_space_gain=0.0)
    with torch.no_grad():
        q_first = _first_poses(arm, target_p[:, 0], target_q[:, 0], q_reference, exact, options)
        q = _track_chunks(arm, target_p, target_q, q_first, step, options)
        dof = q.shape[-1]
        q, e = solve(
            arm, q.reshape(n * T, dof), target_p.reshape(n * T, 3), target_q.reshape(n * T, target_q.shape[-1]),
            exact, options.max_iterations, options.converged,
        )
        q, e = _retry_unreachable(
            arm, q.reshape(n, T, dof), e.reshape(n, T, e.shape[-1]), target_p, target_q, q_reference, exact, options
        )
        return _retry_within_tolerance(arm, q, e, target_p, target_q, exact, options)


def joint_velocity(q: torch.Tensor, times: Any, batch: tuple[int, ...], T: int, limit: torch.Tensor):
    """Finite-difference joint velocities of ``q (*B, T, J)`` at ``times`` `(T,)` or `(*B, T)` and
    where they exceed ``limit (J,)``: `(*B, T - 1, J)`, `(*B, T - 1)` bool."""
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
