"""The real-time loop: newest via-points in, next joint targets out, every control tick.

Each tick (:meth:`OnlineAdaptationLoop.step`) runs four stages:

1. **Read**: the via-points (detected in an image, or given) through the via-point filter
   (:mod:`.filter`), and the robot's measured pose and joints (:mod:`.inputs`).
2. **Adapt** (pathwise): the via-points still ahead plus an *anchor* at the current time, the
   measured pose when given (a pushed robot: the plan restarts from where it is), else the
   executed plan's pose there, so a re-plan never makes the targets jump; evaluated on a coarse
   horizon: now, the next control time, ``horizon_points`` samples to the end, every via time ahead.
3. **Solve**: IK of that horizon, warm-started from the previous tick's solution and refined by a
   few damped-least-squares steps inside the joint limits.
4. **Keep**: a plan not reached within the tolerances keeps the last safe plan (the failed attempt
   still warm-starts the next tick) and flags the tick (:class:`~.plan.PlanState`).

Stages 2 and 3 are the planner's (:mod:`.planners`), chosen from the primitive: for a
:class:`~torchpwlfd.JointMovementPrimitive`, IK of the via-poses alone, then adaptation in joint
space with the measured (or planned) joints as the anchor; no IK of the horizon.

Only the first segment of each plan is executed before the next tick re-plans, so the coarse far
horizon only serves warm starts and the feasibility check. A tick costs one kinematics pass with
Jacobian per DLS step and one without after the last (the next tick's anchor is read from its
residual), one pathwise adaptation and its evaluation on the horizon, and the marker detection;
the tick times (:mod:`torchpwlfd.benchmarks.online`) are in the README. Ten horizon samples and at
most four DLS steps suffice because each tick starts from the previous solution.
"""

from __future__ import annotations

import logging
import math
import time
from typing import Any

import torch

from torchpwlfd._threads import latency_path
from torchpwlfd.apps.online.clearance import ObstacleScene
from torchpwlfd.apps.online.filter import ViaPointFilter
from torchpwlfd.apps.online.ik import LoopIK
from torchpwlfd.apps.online.inputs import read_current_joints, read_current_pose
from torchpwlfd.apps.online.options import LoopOptions, LoopSetting, merge_options, resolve_times
from torchpwlfd.apps.online.plan import Plan, PlanState, horizon_times
from torchpwlfd.apps.online.planners import make_planner
from torchpwlfd.apps.online.results import Adapted, Blocked, LoopEvent, Solved, TickInputs, TickReport, TickResult

__all__ = ["OnlineAdaptationLoop"]

# the channel the loop has always logged on (before it moved here from torchpwlfd/online.py)
logger = logging.getLogger("torchpwlfd.online")


class OnlineAdaptationLoop:
    """Re-adapt a pose primitive to moving via-points and re-solve IK, once per control tick.

    Args:
        primitive: a fitted :class:`~torchpwlfd.PoseMovementPrimitive` (anything with
            ``adapt(PoseViaPoints) -> callable t -> (position (T, 3), quaternion (T, 4))``), or a
            fitted :class:`~torchpwlfd.JointMovementPrimitive` of ``robot``: then only the via-poses
            (and a measured anchor pose) are solved by IK and the plan is adapted in joint space,
            inside the joint limits, with no IK of the horizon.
        robot: a :class:`~torchpwlfd.robots.IIWA` (``forward_kinematics``, ``jacobian``,
            ``inverse_kinematics``, ``joint_lower``, ``joint_upper``). Poses are in the frame its
            IK takes (its world frame; the robot base frame for the default robot).
        via_times: `(M,)` times of the via-points the observations give, s; default the mapper's.
        detector: a :class:`~torchpwlfd.perception.MarkerDetector`, needed to pass images.
        mapper: a :class:`~torchpwlfd.perception.MarkerViaPointMapper`, needed to pass images.
        time_range: ``(t_start, t_end)`` of the trajectory, s; default the primitive's.
        obstacles: 3-D :mod:`torchpwlfd.obstacles` (robot frame), kept ``clearance`` away from
            the tool point over the remaining horizon; updated with ``step(obstacles=...)``.
        clearance: m.
        options: the settings (:class:`~torchpwlfd.apps.online.options.LoopOptions`).
        **settings: any :class:`LoopOptions` field by name (``control_period``, ``confirm_ticks``,
            ``position_tolerance``, ...), replacing its value in ``options``; each is also a
            read-only attribute of the loop.

    Raises:
        ValueError / TypeError: bad times, limits or tolerances, or no time range to be found.
    """

    control_period = LoopSetting()
    horizon_points = LoopSetting()
    max_position_jump = LoopSetting()
    max_rotation_jump = LoopSetting()
    confirm_ticks = LoopSetting()
    push_threshold = LoopSetting()
    ik_iterations = LoopSetting()
    position_tolerance = LoopSetting()
    orientation_tolerance = LoopSetting()
    damping = LoopSetting()
    lm_damping = LoopSetting()
    obstacle_grid_points = LoopSetting()

    def __init__(self, primitive: Any, robot: Any, via_times: Any = None, *, detector: Any = None, mapper: Any = None,
                 time_range: tuple[float, float] | None = None, obstacles: Any = None, clearance: float = 0.0,
                 options: LoopOptions | None = None, **settings: Any):
        self.primitive, self.robot, self.detector, self.mapper = primitive, robot, detector, mapper
        # the loop's own tensors live where the robot's do (float64: joint targets for a controller)
        self._f64 = dict(dtype=torch.float64, device=robot.joint_lower.device)
        self.via_times, self.t_start, self.t_end = resolve_times(primitive, via_times, mapper, time_range)
        self._options = merge_options(options, settings)
        self.scene = ObstacleScene(self._options.obstacle_grid_points)
        self.set_obstacles(obstacles, clearance)
        self.via_filter = ViaPointFilter(self.via_times, self._options, robot.joint_lower.device)
        self.ik = LoopIK(robot, self._options)
        # the strategy follows the primitive: a joint-space one is adapted in joint space
        self.planner = make_planner(primitive, robot, self.via_filter, self.scene, self.ik, self.t_end)
        self.reset()

    @property
    def options(self) -> LoopOptions:
        """The loop's settings (fixed at construction)."""
        return self._options

    def set_obstacles(self, obstacles: Any, clearance: float | None = None) -> None:
        """Replace the obstacles (a 3-D obstacle, a sequence of them, or None) and optionally the clearance (m)."""
        self.scene.set(obstacles, clearance)

    @property
    def obstacles(self) -> list:
        """The 3-D obstacles (float64) the tool point is kept clear of."""
        return self.scene.obstacles

    @property
    def clearance(self) -> float:
        """The clearance kept from the obstacles, m."""
        return self.scene.clearance

    @property
    def n_via_points(self) -> int:
        return int(self.via_times.numel())

    @property
    def via_position(self) -> torch.Tensor:
        """`(M, 3)` accepted via positions, m (NaN rows: never seen)."""
        return self.via_filter.position

    @property
    def via_quaternion(self) -> torch.Tensor:
        """`(M, 4)` accepted via orientations, xyzw (NaN rows: never seen)."""
        return self.via_filter.quaternion

    @property
    def _safe(self) -> Plan | None:
        """The plan being executed (``plan_state.safe``)."""
        return self.plan_state.safe

    def reset(self) -> None:
        """Forget every via-point and plan (the next tick cold-starts)."""
        self.via_filter.reset()
        self.plan_state = PlanState()
        self.planner.reset()

    def _planned_pose(self, t: float) -> tuple[torch.Tensor, torch.Tensor]:
        """The executed plan's tool pose `(3,)`, `(4,)` at ``t`` (:meth:`Plan.pose_at`)."""
        return self.plan_state.safe.pose_at(self.robot, t)

    @latency_path()  # a control tick: always one intra-op thread (see torchpwlfd.latency_single_thread)
    def step(self, t: float, via_points: Any = None, *, image: Any = None, current_pose: tuple[Any, Any] | None = None,
             current_joints: Any = None, obstacles: Any = None) -> TickResult:
        """One control tick.

        Args:
            t: the robot's current time along the trajectory, s.
            via_points: the newest observations, `(M,)` rows in ``via_times`` order: an object
                with ``position (M, 3)`` and ``quaternion (M, 4)`` (NaN rows = not seen) and
                optionally ``t (M,)`` and ``mask (M,)`` (a
                :class:`~torchpwlfd.perception.MarkerViaPoints` or a ``PoseViaPoints``);
                ``None``: nothing new this tick.
            image: a camera image to detect the markers in (needs ``detector`` and ``mapper``);
                used instead of ``via_points``.
            current_pose: the measured tool pose ``(position (3,) m, quaternion (4,) xyzw)``; it
                becomes the via-point at ``t`` (NaN: ignored and reported).
            current_joints: `(7,)` measured joints (rad): the IK's start at the current time
                (and the reference of the cold start); NaN: ignored and reported.
            obstacles: the obstacles' newest poses (as :meth:`set_obstacles`); ``None``: unchanged.

        Returns:
            :class:`TickResult` with the next joint targets and the tick's report.

        Raises:
            ValueError / TypeError: malformed inputs (not NaN: NaN is reported, never used).
        """
        tick_start = time.perf_counter()
        events: list[LoopEvent] = []
        inputs = self._read_inputs(t, via_points, image, current_pose, current_joints, obstacles, events)
        if inputs.t >= self.t_end and self.plan_state.safe is not None:
            events.append(LoopEvent("finished", None, "at or past the end: holding the final targets"))
            return self._hold(inputs, events, tick_start)

        t_now = min(max(inputs.t, self.t_start), self.t_end)
        t_next = min(t_now + self.options.control_period, self.t_end)
        anchor = self._anchor(t_now, inputs.anchor, events)
        adapted = self._adapt_stage(t_now, t_next, anchor)
        if isinstance(adapted, Blocked):
            return self._hold_for_obstacles(inputs, t_now, t_next, adapted.reason, events, tick_start)
        solved = self.planner.plan(t_now, anchor, inputs.joints, adapted, self.plan_state, events)
        reached = self.ik.within(solved.position_error, solved.orientation_error)
        self.plan_state.keep(t_now, inputs.joints, adapted.horizon, solved, reached, self.robot, events)
        return self._finish_tick(inputs, t_now, t_next, solved, reached, events, tick_start)

    # ------------------------------------------------------------------ the tick's stages
    def _read_inputs(self, t: Any, via_points: Any, image: Any, current_pose: Any, current_joints: Any,
                     obstacles: Any, events: list[LoopEvent]) -> TickInputs:
        """Validate ``t``, take the new obstacles, pass the via-points (detected in ``image`` when
        given) through the filter and read the measured pose and joints."""
        t = float(t)
        if not math.isfinite(t):
            raise ValueError(f"t must be a finite time, got {t}")
        if obstacles is not None:
            self.set_obstacles(obstacles)
        detection_s = 0.0
        if image is not None:
            if via_points is not None:
                raise ValueError("give image or via_points, not both")
            if self.detector is None or self.mapper is None:
                raise ValueError("image needs the loop's detector and mapper")
            start = time.perf_counter()
            via_points = self.mapper(self.detector(image))
            detection_s = time.perf_counter() - start
        if via_points is not None:
            self.via_filter.observe(via_points, events)
        anchor = read_current_pose(current_pose, events)
        joints = read_current_joints(current_joints, self.robot, events)
        return TickInputs(t, detection_s, anchor, joints)

    def _anchor(self, t_now: float, anchor: Any, events: list[LoopEvent]) -> Any:
        """The pose the plan restarts from at ``t_now``: the measured one (reported when it is
        pushed off the plan), else the executed plan's, else none (the first plan)."""
        if anchor is None and self.plan_state.safe is not None:
            anchor = self._planned_pose(t_now)
        elif anchor is not None and self.plan_state.safe is not None:
            planned = self._planned_pose(t_now)
            offset = float((anchor[0] - planned[0]).norm())
            if offset > self.options.push_threshold:
                events.append(LoopEvent("pushed", None, f"measured pose {offset:.3f} m off the plan: re-anchored"))
        return anchor

    def _adapt_stage(self, t_now: float, t_next: float, anchor: Any) -> Adapted | Blocked:
        """The horizon and the planner's adapted poses on it (none for a planner that adapts while
        solving); a fault of the adaptation is kept in the result (handled as a failed tick)."""
        start = time.perf_counter()
        horizon = horizon_times(self.via_times, t_now, t_next, self.t_end, self.options.horizon_points,
                                self.robot.joint_lower.device)
        position = quaternion = error = None
        try:
            poses = self.planner.adapt(t_now, anchor, horizon)
        except (RuntimeError, ValueError, ArithmeticError) as fault:  # handled as a failed tick
            poses, error = None, fault
        if isinstance(poses, Blocked):
            return poses
        if poses is not None:
            position, quaternion = poses
        return Adapted(horizon, position, quaternion, error, time.perf_counter() - start)

    def _finish_tick(self, inputs: TickInputs, t_now: float, t_next: float, solved: Solved, reached: bool,
                     events: list[LoopEvent], tick_start: float) -> TickResult:
        """The tick's report and log, and the safe plan's next targets (held when they collide)."""
        report = self._report(inputs, events, tick_start, adaptation_s=solved.adaptation_s, ik_s=solved.ik_s,
                              ik_ok=reached, max_position_error=float(solved.position_error.max()))
        for event in events:
            if event.kind in ("jump_rejected", "ik_failed", "nan_observation"):
                logger.info("t=%.3f s %s (via %s): %s", inputs.t, event.kind, event.via_index, event.message)
        if self.scene and not self.scene.clear(self._planned_pose(t_next)[0].unsqueeze(0)):
            return self._hold_for_obstacles(inputs, t_now, t_next, "the last safe plan's next target collides",
                                            events, tick_start)
        return self._result(self.plan_state.safe.joints_at(t_next), t_next, report)

    def _hold_for_obstacles(self, inputs: TickInputs, t_now: float, t_next: float, reason: str,
                            events: list[LoopEvent], tick_start: float) -> TickResult:
        """Stop at the planned pose of ``t_now`` (a constant plan to the end, so the next tick
        re-plans from there) and report why."""
        events.append(LoopEvent("obstacle_blocked", None, f"{reason}: holding the current pose"))
        logger.info("t=%.3f s obstacle_blocked: %s", inputs.t, reason)
        state = self.plan_state
        if state.safe is not None:
            q = state.safe.joints_at(torch.tensor([t_now], **self._f64))[0]
            p, quat = self._planned_pose(t_now)
            state.hold(Plan.constant(t_now, self.t_end, q, p, quat), t_now)
        elif state.attempt is None:
            raise ValueError(f"the first tick is blocked by an obstacle ({reason}) and there is no plan to hold")
        report = self._report(inputs, events, tick_start, adaptation_s=time.perf_counter() - tick_start, ik_s=0.0,
                              ik_ok=False)
        return self._result(state.safe.q[0].clone(), t_next, report)

    def _hold(self, inputs: TickInputs, events: list[LoopEvent], tick_start: float) -> TickResult:
        """Past the end: the safe plan's final targets."""
        report = self._report(inputs, events, tick_start, adaptation_s=0.0, ik_s=0.0, ik_ok=True)
        return self._result(self.plan_state.safe.q[-1].clone(), self.t_end, report)

    def _report(self, inputs: TickInputs, events: list[LoopEvent], tick_start: float, **fields: Any) -> TickReport:
        """The tick's report, timed up to now, with its ``fields`` (timings, ``ik_ok``, the error)."""
        return TickReport(t=inputs.t, detection_s=inputs.detection_s, total_s=time.perf_counter() - tick_start,
                          events=events, via_mask=self.via_filter.seen(), **fields)

    def _result(self, q_next: torch.Tensor, t_next: float, report: TickReport) -> TickResult:
        safe = self.plan_state.safe
        return TickResult(q_next=q_next, t_next=t_next, horizon_t=safe.t.clone(), horizon_q=safe.q.clone(),
                          horizon_position=safe.position.clone(), horizon_quaternion=safe.quaternion.clone(),
                          report=report)
