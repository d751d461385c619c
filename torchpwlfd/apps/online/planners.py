"""Planner strategies of the online loop, one per kind of primitive, chosen at construction.

- :class:`PosePlanner` (a pose primitive): adapt the poses (around the obstacles when there are
  any), then IK of the whole horizon, warm-started from the last attempt.
- :class:`JointPlanner` (a :class:`~torchpwlfd.JointMovementPrimitive`): IK of the via-poses alone
  (warm-started from their last solutions), then one adaptation in joint space, inside the joint
  limits by construction; no IK of the horizon.
"""

from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from typing import Any

import torch

from torchpwlfd.apps.online.clearance import ObstacleScene
from torchpwlfd.apps.online.filter import ViaPointFilter
from torchpwlfd.apps.online.ik import LoopIK
from torchpwlfd.apps.online.plan import PlanState
from torchpwlfd.apps.online.results import Adapted, Blocked, LoopEvent, Solution, Solved

__all__ = ["Planner", "PosePlanner", "JointPlanner", "make_planner"]

Pose = tuple[torch.Tensor, torch.Tensor]


class Planner(ABC):
    """How a tick turns the accepted via-points into joints on the horizon.

    Args:
        primitive: the fitted primitive.
        robot: the arm.
        vias: the loop's via-point filter (read, never updated here).
        scene: the loop's obstacles.
        ik: the loop's IK.
        t_end: the end of the trajectory, s.
    """

    #: whether :meth:`solve` adapts too (its wall time is then the adaptation's, not the IK's)
    adapts_while_solving = False

    def __init__(self, primitive: Any, robot: Any, vias: ViaPointFilter, scene: ObstacleScene, ik: LoopIK,
                 t_end: float):
        self.primitive, self.robot, self.vias, self.scene, self.ik = primitive, robot, vias, scene, ik
        self.t_end = t_end
        self._f64 = dict(dtype=torch.float64, device=robot.joint_lower.device)

    @property
    def min_gap(self) -> float:
        """Via-points closer than this after the current time (s) are behind: half a control period."""
        return 0.5 * self.ik.options.control_period

    def reset(self) -> None:
        """Forget what the planner kept between ticks."""

    @abstractmethod
    def adapt(self, t_now: float, anchor: Pose | None, horizon: torch.Tensor) -> Pose | Blocked | None:
        """The adapted tool poses on ``horizon`` `(K,)`: `(K, 3)`, `(K, 4)`; :class:`Blocked` when
        no plan keeps the clearance; ``None`` when the planner adapts in :meth:`solve`."""

    def plan(self, t_now: float, anchor: Pose | None, joints: torch.Tensor | None, adapted: Adapted,
             state: PlanState, events: list[LoopEvent]) -> Solved:
        """The solve stage: :meth:`solve`, with any fault (``adapted.error`` included) and
        non-finite value replaced by the fallback (the last attempt, else the middle of the
        limits), the joints clamped to the limits and the stage timed."""
        start = time.perf_counter()
        horizon, position, quaternion = adapted.horizon, adapted.position, adapted.quaternion
        adaptation_s, residual, fault = adapted.adaptation_s, None, ""
        try:
            if adapted.error is not None:
                raise adapted.error
            solution = self.solve(t_now, anchor, joints, adapted, state, events)
            q, position_error, orientation_error = solution.q, solution.position_error, solution.orientation_error
            residual = solution.residual
            if solution.position is not None:
                position, quaternion = solution.position, solution.quaternion
            if solution.adaptation_s is not None:
                adaptation_s = solution.adaptation_s
        except (RuntimeError, ValueError, ArithmeticError) as error:
            # A fault in the adaptation (via-points it cannot meet) or inside the IK (a NaN
            # Jacobian, a singular solve, NaN poses) must not stop the loop: the tick counts as not
            # reached and the last safe plan is kept.
            stage = "adaptation" if error is adapted.error else "IK"
            fault = f" ({stage} raised {type(error).__name__}: {error})"
            q = self._fallback(horizon, state)
            position_error = orientation_error = torch.full((horizon.numel(),), math.inf, **self._f64)
        if position is None:  # the joint-space plan failed: the fallback's poses
            position, quaternion = self.robot.forward_kinematics(q)
        # Non-finite joints are never planned, warm-started from or commanded.
        finite = torch.isfinite(q).all(-1) & torch.isfinite(position_error) & torch.isfinite(orientation_error)
        if not bool(finite.all()):
            fault, residual = fault or " (IK returned non-finite values)", None
            q = torch.where(finite.unsqueeze(-1), q, self._fallback(horizon, state).to(q))
            position_error = torch.where(finite, position_error, torch.full_like(position_error, math.inf))
        q = torch.maximum(torch.minimum(q, self.robot.joint_upper.to(q)), self.robot.joint_lower.to(q))
        ik_s = time.perf_counter() - start - (adaptation_s if self.adapts_while_solving else 0.0)
        return Solved(q, position, quaternion, position_error, orientation_error, adaptation_s, ik_s, fault, residual)

    def _fallback(self, horizon: torch.Tensor, state: PlanState) -> torch.Tensor:
        """Joints `(K, J)` on ``horizon`` after a fault: the last attempt's, else the middle of the limits."""
        if state.attempt is not None:
            return state.attempt_at(horizon)
        lower, upper = self.robot.joint_lower.to(torch.float64), self.robot.joint_upper.to(torch.float64)
        return (0.5 * (lower + upper)).expand(horizon.numel(), -1)

    @abstractmethod
    def solve(self, t_now: float, anchor: Pose | None, joints: torch.Tensor | None, adapted: Adapted,
              state: PlanState, events: list[LoopEvent]) -> Solution:
        """The joints on ``adapted.horizon`` and their pose errors (may raise: a failed tick)."""


class PosePlanner(Planner):
    """Adapt the tool poses, then IK of the horizon (see the module)."""

    def adapt(self, t_now: float, anchor: Pose | None, horizon: torch.Tensor) -> Pose | Blocked:
        """Adapted poses on ``horizon``: the via-points ahead (with a value) plus the anchor at ``t_now``."""
        from torchpwlfd.pose import PoseViaPoints

        vias = self.vias
        ahead = vias.ahead(t_now, self.min_gap, self.t_end)
        t_v, p_v, q_v = [vias.via_times[ahead]], [vias.position[ahead]], [vias.quaternion[ahead]]
        if anchor is not None:
            t_v.insert(0, torch.tensor([t_now], **self._f64))
            p_v.insert(0, anchor[0].reshape(1, 3))
            q_v.insert(0, anchor[1].reshape(1, 4))
        t_v, p_v, q_v = torch.cat(t_v), torch.cat(p_v), torch.cat(q_v)
        if self.scene:
            return self.scene.adapt(self.primitive, (t_v, p_v, q_v), horizon, t_now, self.min_gap, self.t_end)
        if t_v.numel() == 0:
            return self.primitive.predict(horizon)
        adapted = self.primitive.adapt(PoseViaPoints(t=t_v, position=p_v, quaternion=q_v))
        return adapted(horizon)

    def solve(self, t_now: float, anchor: Pose | None, joints: torch.Tensor | None, adapted: Adapted,
              state: PlanState, events: list[LoopEvent]) -> Solution:
        """IK of the adapted poses: the full IK the first time, else tracking from the last attempt
        (and, when that attempt failed too, also from the executed plan, keeping the closer)."""
        horizon, position, quaternion = adapted.horizon, adapted.position, adapted.quaternion
        if state.attempt is None:
            events.append(LoopEvent("cold_start", None, "first plan: full inverse kinematics"))
            result = self.ik.solve(position, quaternion, q0=joints)
            return Solution(result.q, result.position_error, result.orientation_error)
        q_init = state.attempt_at(horizon)
        if joints is not None:
            q_init[0] = joints
        q, position_error, orientation_error, residual = self.ik.track(q_init, position, quaternion)
        if state.retried_from_failure() and not self.ik.within(position_error, orientation_error):
            # The last attempt failed too, so its joints may sit in a stretched or flipped
            # configuration (a via that was out of reach and came back): also try from the
            # executed plan and keep whichever gets closer.
            q_safe = state.safe.joints_at(horizon)
            if joints is not None:
                q_safe[0] = joints
            retry = self.ik.track(q_safe, position, quaternion)
            if self.ik.badness(*retry[1:3]) < self.ik.badness(position_error, orientation_error):
                q, position_error, orientation_error, residual = retry
        return Solution(q, position_error, orientation_error, residual=residual)


class JointPlanner(Planner):
    """IK of the via-poses, then adaptation in joint space (see the module)."""

    adapts_while_solving = True

    def reset(self) -> None:
        """Forget the via-poses' joint solutions (the next tick solves them cold)."""
        self._via_joints = torch.full((self.vias.n, self.robot.n_joints), math.nan, **self._f64)

    def adapt(self, t_now: float, anchor: Pose | None, horizon: torch.Tensor) -> None:
        """Nothing: the plan is adapted in joint space in :meth:`solve`."""
        return None

    def solve(self, t_now: float, anchor: Pose | None, joints: torch.Tensor | None, adapted: Adapted,
              state: PlanState, events: list[LoopEvent]) -> Solution:
        """The joint-space primitive's plan on the horizon: no IK of the horizon.

        The via-poses ahead (and the anchor pose, unless the measured joints are given) become
        joint via-points by IK (:meth:`_via_pose_joints`). Then one joint-space adaptation, inside
        the joint limits by construction, evaluated on the horizon. The IK errors of the via-poses
        are placed on the knot at or after each via time (0 elsewhere).
        """
        from torchpwlfd.viapoints import ViaPoints

        if state.attempt is None:
            events.append(LoopEvent("cold_start", None, "first plan: full inverse kinematics of the via-poses"))
        primitive, horizon = self.primitive, adapted.horizon
        now = torch.tensor([t_now], **self._f64)
        t_solve, q_via, position_error, orientation_error = self._via_pose_joints(t_now, now, anchor, joints, state)
        t_ik = t_solve

        start = time.perf_counter()
        if joints is not None:
            t_solve, q_via = torch.cat([now, t_solve]), torch.cat([joints.reshape(1, -1), q_via])
        if not self.ik.within(position_error, orientation_error):
            # a via-pose out of reach fails the tick; adapting to its closest joints would only bend
            # the attempt (the next tick's warm start) toward a pose the robot cannot take
            q = state.attempt_at(horizon) if state.attempt is not None else primitive.predict_derivative(horizon, 0)
        elif t_solve.numel() == 0:
            q = primitive.predict_derivative(horizon, 0)  # the learned mean, without its variance
        else:
            # order 0 is the value itself, evaluated without entering the model's cache of grids: a
            # new horizon every tick would evict the grid the joint limits are checked on
            q = primitive.adapt(ViaPoints(t=t_solve, y=q_via)).derivative(horizon, 0)
        adaptation_s = time.perf_counter() - start
        position, quaternion = self.robot.forward_kinematics(q)
        knots = torch.searchsorted(horizon, t_ik).clamp(max=horizon.numel() - 1)
        zeros = torch.zeros(horizon.shape, **self._f64)
        position_error = zeros.scatter_reduce(0, knots, position_error, "amax")
        orientation_error = zeros.scatter_reduce(0, knots, orientation_error, "amax")
        return Solution(q, position_error, orientation_error, position, quaternion, adaptation_s=adaptation_s)

    def _via_pose_joints(self, t_now: float, now: torch.Tensor, anchor: Pose | None, joints: torch.Tensor | None,
                         state: PlanState) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """IK of the via-poses ahead (and of the anchor pose at ``now`` `(1,)`, unless ``joints``
        are given): warm-started from their solution of the last tick (the anchor: from the latest
        attempt's joints, which already solve a planned anchor), else, the first time, the robot's
        full IK seeded from the learned mean there; keeps the via-points' solutions for the next
        tick. Returns their times `(V,)`, joints `(V, J)` and position and orientation errors `(V,)`."""
        vias = self.vias
        ahead = torch.nonzero(vias.ahead(t_now, self.min_gap, self.t_end)).reshape(-1)
        t_solve, p_solve, q_solve = vias.via_times[ahead], vias.position[ahead], vias.quaternion[ahead]
        warm = self._via_joints[ahead]
        with_anchor = joints is None and anchor is not None
        if with_anchor:
            # the latest attempt's joints there: a plan already through the anchor, or the last try at a push
            planned = state.attempt_at(now) if state.attempt is not None else \
                torch.full((1, self.robot.n_joints), math.nan, **self._f64)
            t_solve, warm = torch.cat([now, t_solve]), torch.cat([planned, warm])
            p_solve = torch.cat([anchor[0].reshape(1, 3), p_solve])
            q_solve = torch.cat([anchor[1].reshape(1, 4), q_solve])
        q_via = warm.clone()
        position_error = torch.zeros(t_solve.shape, **self._f64)
        orientation_error = torch.zeros(t_solve.shape, **self._f64)
        cold = torch.isnan(warm).any(-1)
        if bool(cold.any()):
            result = self.ik.solve(p_solve[cold].unsqueeze(1), q_solve[cold].unsqueeze(1),
                                   q0=self.primitive.predict_derivative(t_solve[cold], 0))
            q_via[cold] = result.q[:, 0]
            position_error[cold], orientation_error[cold] = result.position_error[:, 0], result.orientation_error[:, 0]
        if bool((~cold).any()):
            q_via[~cold], position_error[~cold], orientation_error[~cold], _ = self.ik.track(
                warm[~cold], p_solve[~cold], q_solve[~cold])
        self._via_joints[ahead] = q_via[1:] if with_anchor else q_via  # the next tick's warm start
        return t_solve, q_via, position_error, orientation_error


def make_planner(primitive: Any, robot: Any, vias: ViaPointFilter, scene: ObstacleScene, ik: LoopIK,
                 t_end: float) -> Planner:
    """The planner for ``primitive``: a :class:`JointPlanner` for a joint-space primitive, else a
    :class:`PosePlanner`."""
    from torchpwlfd.joint import JointMovementPrimitive

    kind = JointPlanner if isinstance(primitive, JointMovementPrimitive) else PosePlanner
    return kind(primitive, robot, vias, scene, ik, t_end)
