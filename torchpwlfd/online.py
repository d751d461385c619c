"""The real-time loop: newest via-points in, next joint targets out, every control tick.

Each tick (:meth:`OnlineAdaptationLoop.step`):

1. **Via-points**: from an image (ArUco detection + :class:`~torchpwlfd.perception.MarkerViaPointMapper`)
   or given directly. Per via-point, the newest observation replaces the last accepted value
   unless it is missing or holds NaN (the last value is kept), or it moved by more than
   ``max_position_jump`` / ``max_rotation_jump`` since the last accepted value (rejected and
   reported; accepted only if it stays at its new place, consistently, for ``confirm_ticks``
   ticks). A via-point never seen is left free.
2. **Adaptation** (pathwise, ``primitive.adapt``): the via-points still ahead plus an *anchor* at
   the current time, the robot's measured pose when given (the "robot was pushed" case: the plan
   restarts from where the robot is), else the previous plan's pose there, so a re-plan never
   makes the targets jump. The adapted poses are evaluated on a coarse horizon: the current
   time, the next control time, ``horizon_points`` samples up to the end and every via time ahead.
3. **Inverse kinematics** of that horizon, warm-started from the previous tick's solution
   (linearly interpolated in time) and refined by a few damped-least-squares steps clamped to
   the joint limits. If a horizon pose is not reached within the tolerances, the last safe plan
   is kept (the failed attempt still warm-starts the next tick) and the tick is flagged.

A :class:`~torchpwlfd.JointMovementPrimitive` swaps steps 2 and 3: IK of the via-poses alone
(warm-started from their last solutions), then adaptation in joint space with the measured (or
planned) joints as the anchor, evaluated on the same horizon; no IK of the horizon.

Targets are always inside the joint limits. Only the first segment of each plan is executed
before the next tick re-plans, so the coarse far horizon only serves warm starts and the
feasibility check; the executed path is solved exactly at every tick and every via time.

A tick costs one kinematics pass with Jacobian per DLS step and one without after the last (the
next tick's anchor is read from that pass's residual), one pathwise adaptation and its evaluation
on the horizon, and the marker detection; the tick times the benchmark measures
(:mod:`torchpwlfd.benchmarks.online`) are in the README. Ten horizon samples and at most four DLS
steps suffice because each tick starts from the previous solution.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any

import torch

from torchpwlfd._threads import latency_path
from torchpwlfd._validation import as_float_tensor, check_last_dim
from torchpwlfd.orientation import geodesic_distance, quaternion_exp, quaternion_inverse, quaternion_multiply

__all__ = ["OnlineAdaptationLoop", "TickResult", "TickReport", "LoopEvent", "interpolate_joints"]

logger = logging.getLogger(__name__)

EVENT_KINDS = (
    "cold_start",
    "missing",
    "nan_observation",
    "jump_rejected",
    "jump_accepted",
    "pushed",
    "ik_failed",
    "finished",
    "obstacle_blocked",
)


@dataclass(frozen=True)
class LoopEvent:
    """Something the loop did not take at face value.

    Kinds (``EVENT_KINDS``):

    - ``"cold_start"``: first plan, solved by the robot's full IK (with restarts).
    - ``"missing"``: a via-point not observed this tick; its last accepted value is kept (or it
      stays free if it was never seen).
    - ``"nan_observation"``: an observation, the current pose or the current joints held NaN;
      not used.
    - ``"jump_rejected"``: a via-point moved more than the limits in one tick; not used.
    - ``"jump_accepted"``: a rejected jump stayed consistent for ``confirm_ticks`` ticks; used.
    - ``"pushed"``: the measured pose is more than ``push_threshold`` off the plan; re-anchored.
    - ``"ik_failed"``: some horizon pose was not reached; the last safe plan is kept.
    - ``"finished"``: the current time is at or past the end; the final targets are held.
    - ``"obstacle_blocked"``: no plan keeps the clearance from the obstacles (one reaches a
      via-point or the current pose, or none is found in the iteration budget), or the last safe
      plan's next target would collide: the robot holds its current planned pose.

    Attributes:
        kind: one of ``EVENT_KINDS``.
        via_index: the via-point concerned, or ``None``.
        message: a human-readable detail.
    """

    kind: str
    via_index: int | None = None
    message: str = ""


@dataclass(frozen=True)
class TickReport:
    """Timing and events of one tick.

    Attributes:
        t: the tick's trajectory time, s.
        detection_s: wall time of marker detection and mapping (0 without an image), s.
        adaptation_s: wall time of the pathwise adaptation and its evaluation on the horizon, s.
        ik_s: wall time of the inverse kinematics of the horizon, s.
        total_s: wall time of the whole tick, s.
        events: what was rejected, kept or flagged.
        ik_ok: the new plan was reached within the tolerances and is the one executed.
        via_mask: `(M,)` bool, via-points with an accepted value (the others are free).
        max_position_error: largest IK position error over the new horizon, m.
    """

    t: float
    detection_s: float
    adaptation_s: float
    ik_s: float
    total_s: float
    events: list[LoopEvent] = field(default_factory=list)
    ik_ok: bool = True
    via_mask: torch.Tensor | None = None
    max_position_error: float = 0.0

    def has(self, kind: str) -> bool:
        """Whether an event of ``kind`` happened this tick."""
        return any(event.kind == kind for event in self.events)


@dataclass(frozen=True, eq=False)
class TickResult:
    """What a tick hands to the robot: the next joint targets and the plan they come from.

    Attributes:
        q_next: `(7,)` joint targets at ``t_next`` (rad), inside the joint limits.
        t_next: the next control time, s.
        horizon_t: `(K,)` knot times of the executed plan, from the current time to the end, s.
        horizon_q: `(K, 7)` joint positions at the knots (rad).
        horizon_position: `(K, 3)` planned tool positions at the knots, m.
        horizon_quaternion: `(K, 4)` planned tool orientations at the knots, xyzw.
        report: :class:`TickReport`.
    """

    q_next: torch.Tensor
    t_next: float
    horizon_t: torch.Tensor
    horizon_q: torch.Tensor
    horizon_position: torch.Tensor
    horizon_quaternion: torch.Tensor
    report: TickReport

    def joint_targets(self, t: Any) -> torch.Tensor:
        """Joint targets `(..., 7)` at times ``t`` `(...)` s, interpolated linearly between knots."""
        return interpolate_joints(self.horizon_t, self.horizon_q, t)


@dataclass(frozen=True, eq=False)
class _Plan:
    """Knot times `(K,)`, joints `(K, 7)` and planned tool poses `(K, 3)`, `(K, 4)` of one plan, and
    where the IK core tracked it, its final pose residual `(K, 6)` (planned - reached position, world
    rotation vector ``log(q_planned q_reached^-1)``): the reached poses without another FK pass."""

    t: torch.Tensor
    q: torch.Tensor
    position: torch.Tensor
    quaternion: torch.Tensor
    residual: torch.Tensor | None = None


def _primitive_time_range(primitive: Any) -> tuple[float, float] | None:
    """The primitive's demonstrated time range, if it exposes one (pose, joint or position)."""
    for owner in (primitive, getattr(primitive, "gp", None)):
        value = getattr(owner, "time_range", None) if owner is not None else None
        if value is not None:
            return float(value[0]), float(value[1])
    return None


def interpolate_joints(knots_t: torch.Tensor, knots_q: torch.Tensor, t: Any) -> torch.Tensor:
    """Piecewise-linear interpolation of ``knots_q (K, J)`` at ``knots_t (K,)``, held at both ends.

    Args:
        knots_t: `(K,)` increasing times, s.
        knots_q: `(K, J)` values at the knots.
        t: `(...)` query times, s.

    Returns:
        `(..., J)` interpolated values (a new tensor).
    """
    t = as_float_tensor(t, "t", dtype=knots_q.dtype)
    if knots_t.numel() == 1:
        return knots_q[0].expand(*t.shape, knots_q.shape[-1]).clone()
    tc = t.clamp(float(knots_t[0]), float(knots_t[-1]))
    upper = torch.searchsorted(knots_t, tc.reshape(-1).contiguous(), right=False).clamp(1, knots_t.numel() - 1)
    lower = upper - 1
    t0, t1 = knots_t[lower], knots_t[upper]
    weight = ((tc.reshape(-1) - t0) / (t1 - t0)).unsqueeze(-1)
    values = knots_q[lower] + weight * (knots_q[upper] - knots_q[lower])
    return values.reshape(*t.shape, knots_q.shape[-1])


def _check_settings(*, damping, lm_damping, control_period, max_position_jump, max_rotation_jump, push_threshold,
                    position_tolerance, orientation_tolerance, horizon_points, ik_iterations, confirm_ticks) -> None:
    """Raise ValueError for a loop setting out of its range."""
    for name, value in (("damping", damping), ("lm_damping", lm_damping)):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
            raise ValueError(f"{name} must be a finite non-negative number, got {value!r}")
    for name, value in (
        ("control_period", control_period),
        ("max_position_jump", max_position_jump),
        ("max_rotation_jump", max_rotation_jump),
        ("push_threshold", push_threshold),
        ("position_tolerance", position_tolerance),
        ("orientation_tolerance", orientation_tolerance),
    ):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a positive number, got {value!r}")
    for name, value in (("horizon_points", horizon_points), ("ik_iterations", ik_iterations)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be a positive int, got {value!r}")
    if confirm_ticks is not None and (isinstance(confirm_ticks, bool) or not isinstance(confirm_ticks, int) or confirm_ticks < 1):
        raise ValueError(f"confirm_ticks must be a positive int or None, got {confirm_ticks!r}")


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
        control_period: time between ticks, s (the next targets are for ``t + control_period``).
        horizon_points: coarse samples of the remaining horizon solved by IK each tick.
        max_position_jump: largest accepted change of a via position between ticks, m.
        max_rotation_jump: largest accepted change of a via orientation between ticks, rad.
        confirm_ticks: a rejected jump is accepted after this many consecutive consistent
            observations at the new place; ``None``: never.
        push_threshold: a measured pose this far from the plan (m) is reported as a push.
        ik_iterations: most damped-least-squares steps per tick.
        position_tolerance: IK position tolerance, m.
        orientation_tolerance: IK orientation tolerance, rad.
        damping: DLS damping (m^2); ``lm_damping * |e|^2`` is added (Levenberg-Marquardt).
        obstacles: 3-D :mod:`torchpwlfd.obstacles` (robot frame), kept ``clearance`` away from
            the tool point over the remaining horizon; updated with ``step(obstacles=...)``.
        clearance: m.
        obstacle_grid_points: points of the remaining horizon the clearance is checked on.

    Raises:
        ValueError / TypeError: bad times, limits or tolerances, or no time range to be found.
    """

    def __init__(
        self,
        primitive: Any,
        robot: Any,
        via_times: Any = None,
        *,
        detector: Any = None,
        mapper: Any = None,
        time_range: tuple[float, float] | None = None,
        control_period: float = 1 / 30,
        horizon_points: int = 10,
        max_position_jump: float = 0.1,
        max_rotation_jump: float = 0.5,
        confirm_ticks: int | None = 15,
        push_threshold: float = 0.01,
        ik_iterations: int = 4,
        position_tolerance: float = 2e-3,
        orientation_tolerance: float = 2e-2,
        damping: float = 1e-6,
        lm_damping: float = 0.1,
        obstacles: Any = None,
        clearance: float = 0.0,
        obstacle_grid_points: int = 200,
    ):
        self.primitive = primitive
        self.robot = robot
        # the loop's own tensors live where the robot's do (float64: joint targets for a controller)
        self._f64 = dict(dtype=torch.float64, device=robot.joint_lower.device)
        self.detector = detector
        self.mapper = mapper
        self._set_times(primitive, via_times, mapper, time_range)
        _check_settings(damping=damping, lm_damping=lm_damping, control_period=control_period,
                        max_position_jump=max_position_jump, max_rotation_jump=max_rotation_jump,
                        push_threshold=push_threshold, position_tolerance=position_tolerance,
                        orientation_tolerance=orientation_tolerance, horizon_points=horizon_points,
                        ik_iterations=ik_iterations, confirm_ticks=confirm_ticks)
        self.control_period = float(control_period)
        self.horizon_points = horizon_points
        self.max_position_jump = float(max_position_jump)
        self.max_rotation_jump = float(max_rotation_jump)
        self.confirm_ticks = confirm_ticks
        self.push_threshold = float(push_threshold)
        self.ik_iterations = ik_iterations
        self.position_tolerance = float(position_tolerance)
        self.orientation_tolerance = float(orientation_tolerance)
        self.damping = float(damping)
        self.lm_damping = float(lm_damping)
        from torchpwlfd.joint import JointMovementPrimitive

        # a joint-space primitive is adapted in joint space: IK of the via-poses only (_adapt_joints)
        self._joint_space = isinstance(primitive, JointMovementPrimitive)
        if isinstance(obstacle_grid_points, bool) or not isinstance(obstacle_grid_points, int) or obstacle_grid_points < 3:
            raise ValueError(f"obstacle_grid_points must be an int >= 3, got {obstacle_grid_points!r}")
        self.obstacle_grid_points = obstacle_grid_points
        self.obstacles: list = []
        self.set_obstacles(obstacles, clearance)
        self.reset()

    def _set_times(self, primitive: Any, via_times: Any, mapper: Any, time_range: tuple[float, float] | None) -> None:
        """The via times and the time range, checked against each other and the primitive's range."""
        if via_times is None:
            if mapper is None:
                raise ValueError("via_times must be given when no mapper is")
            via_times = mapper.t
        self.via_times = as_float_tensor(via_times, "via_times", dtype=torch.float64).reshape(-1).clone()
        if time_range is None:
            time_range = getattr(primitive, "time_range", None)
            if time_range is None and hasattr(primitive, "gp"):
                time_range = primitive.gp.time_range
            if time_range is None:
                raise ValueError("time_range must be given: the primitive does not expose one")
        self.t_start, self.t_end = (float(v) for v in time_range)
        if not self.t_end > self.t_start:
            raise ValueError(f"time_range must be increasing, got {time_range}")
        own = _primitive_time_range(primitive)
        if own is not None and (self.t_start < own[0] or self.t_end > own[1]):
            # the loop adapts at every tick's time: beyond the primitive's range every
            # adaptation would raise mid-run
            raise ValueError(f"time_range [{self.t_start:.6g}, {self.t_end:.6g}] s extends beyond the primitive's "
                             f"demonstrated range [{own[0]:.6g}, {own[1]:.6g}] s")
        if bool(((self.via_times < self.t_start) | (self.via_times > self.t_end)).any()):
            raise ValueError(f"via_times {self.via_times.tolist()} must lie in the time range [{self.t_start}, {self.t_end}] s")
        if self.via_times.numel() > 1 and float(torch.diff(self.via_times.sort().values).min()) <= 1e-6:
            # two markers at one time would make every adaptation with different poses fail
            raise ValueError(f"via_times must be distinct (more than 1 us apart), got {self.via_times.tolist()}")

    def set_obstacles(self, obstacles: Any, clearance: float | None = None) -> None:
        """Replace the obstacles (a 3-D obstacle, a sequence of them, or None) and optionally the clearance (m)."""
        from torchpwlfd.obstacles import Obstacle

        if clearance is not None:
            if isinstance(clearance, bool) or not isinstance(clearance, (int, float)) or not math.isfinite(clearance) or clearance < 0:
                raise ValueError(f"clearance must be a finite non-negative number (m), got {clearance!r}")
            self.clearance = float(clearance)
        items = [] if obstacles is None else [obstacles] if isinstance(obstacles, Obstacle) else list(obstacles)
        for i, item in enumerate(items):
            if not isinstance(item, Obstacle) or item.dim != 3 or len(item.batch_shape):
                raise ValueError(f"obstacles[{i}] must be one 3-D Sphere, Box or Capsule, got {item!r}")
        self.obstacles = [o.to(dtype=torch.float64) for o in items]

    # ------------------------------------------------------------------ state
    @property
    def n_via_points(self) -> int:
        return int(self.via_times.numel())

    def reset(self) -> None:
        """Forget every via-point and plan (the next tick cold-starts)."""
        m = self.n_via_points
        nan = float("nan")
        self.via_position = torch.full((m, 3), nan, **self._f64)
        self.via_quaternion = torch.full((m, 4), nan, **self._f64)
        self._candidate_position = torch.full((m, 3), nan, **self._f64)
        self._candidate_quaternion = torch.full((m, 4), nan, **self._f64)
        self._candidate_count = [0] * m
        self._safe: _Plan | None = None  # the plan being executed
        self._tracked_residual: torch.Tensor | None = None  # of the horizon the IK core last tracked
        self._warm: tuple[torch.Tensor, torch.Tensor] | None = None  # (t, q) of the latest IK attempt
        self._via_joints = torch.full((m, self.robot.n_joints), nan, **self._f64)  # joint-space path

    # ------------------------------------------------------------------ via-points
    def _read_observation(self, via_points: Any, events: list[LoopEvent]) -> tuple[torch.Tensor, torch.Tensor]:
        """`(M, 3)`, `(M, 4)` observed via poses, NaN rows where missing."""
        m = self.n_via_points
        position = as_float_tensor(via_points.position, "via_points.position", dtype=torch.float64, allow_nan=True)
        quaternion = as_float_tensor(via_points.quaternion, "via_points.quaternion", dtype=torch.float64, allow_nan=True)
        if position.shape != (m, 3) or quaternion.shape != (m, 4):
            raise ValueError(
                f"via_points must hold position (M, 3) and quaternion (M, 4) with M = {m}, "
                f"got {tuple(position.shape)} and {tuple(quaternion.shape)}"
            )
        t = getattr(via_points, "t", None)
        if t is not None:
            t = as_float_tensor(t, "via_points.t", dtype=torch.float64).reshape(-1)
            if t.shape != self.via_times.shape or not torch.allclose(t, self.via_times):
                raise ValueError(f"via_points.t {t.tolist()} differs from the loop's via_times {self.via_times.tolist()}")
        mask = getattr(via_points, "mask", None)
        position, quaternion = position.clone(), quaternion.clone()
        partial = (torch.isnan(position).any(-1) | torch.isnan(quaternion).any(-1)) & ~(
            torch.isnan(position).all(-1) & torch.isnan(quaternion).all(-1)
        )
        for i in torch.nonzero(partial).reshape(-1).tolist():
            events.append(LoopEvent("nan_observation", i, "observation holds NaN: not used"))
        unseen = torch.isnan(position).any(-1) | torch.isnan(quaternion).any(-1)
        if mask is not None:
            unseen = unseen | ~torch.as_tensor(mask, dtype=torch.bool, device=unseen.device).reshape(-1)
        norm = quaternion.norm(dim=-1, keepdim=True)
        quaternion = quaternion / torch.where(unseen.unsqueeze(-1), torch.ones_like(norm), norm)
        position[unseen] = float("nan")
        quaternion[unseen] = float("nan")
        return position, quaternion

    def _update_via_points(self, position: torch.Tensor, quaternion: torch.Tensor, events: list[LoopEvent]) -> None:
        for i in range(self.n_via_points):
            p, q = position[i], quaternion[i]
            if torch.isnan(p).any():
                known = not torch.isnan(self.via_position[i]).any()
                events.append(LoopEvent("missing", i, "last value kept" if known else "never seen: left free"))
                continue
            if torch.isnan(self.via_position[i]).any():
                self.via_position[i], self.via_quaternion[i] = p, q
                continue
            if float((q * self.via_quaternion[i]).sum()) < 0:
                q = -q
            jump = float((p - self.via_position[i]).norm())
            turn = float(geodesic_distance(q, self.via_quaternion[i]))
            if jump <= self.max_position_jump and turn <= self.max_rotation_jump:
                self.via_position[i], self.via_quaternion[i] = p, q
                self._candidate_count[i] = 0
                continue
            events.append(LoopEvent("jump_rejected", i, f"moved {jump:.3f} m / {turn:.3f} rad in one tick"))
            if self.confirm_ticks is None:
                continue
            consistent = self._candidate_count[i] > 0 and (
                float((p - self._candidate_position[i]).norm()) <= self.max_position_jump
                and float(geodesic_distance(q, self._candidate_quaternion[i])) <= self.max_rotation_jump
            )
            self._candidate_count[i] = self._candidate_count[i] + 1 if consistent else 1
            self._candidate_position[i], self._candidate_quaternion[i] = p, q
            if self._candidate_count[i] >= self.confirm_ticks:
                self.via_position[i], self.via_quaternion[i] = p, q
                self._candidate_count[i] = 0
                events.append(LoopEvent("jump_accepted", i, f"new place confirmed over {self.confirm_ticks} ticks"))

    # ------------------------------------------------------------------ the tick
    @latency_path()  # a control tick: always one intra-op thread (see torchpwlfd.latency_single_thread)
    def step(
        self,
        t: float,
        via_points: Any = None,
        *,
        image: Any = None,
        current_pose: tuple[Any, Any] | None = None,
        current_joints: Any = None,
        obstacles: Any = None,
    ) -> TickResult:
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
        t, detection_s, anchor, joints = self._read_inputs(
            t, via_points, image, current_pose, current_joints, obstacles, events)
        if t >= self.t_end and self._safe is not None:
            events.append(LoopEvent("finished", None, "at or past the end: holding the final targets"))
            return self._hold(t, events, detection_s, tick_start)

        t_now = min(max(t, self.t_start), self.t_end)
        t_next = min(t_now + self.control_period, self.t_end)
        anchor = self._anchor(t_now, anchor, events)
        horizon, position, quaternion, adapt_error, adaptation_s = self._adapt_stage(t_now, t_next, anchor)
        if position is None and not self._joint_space and adapt_error is None:
            # no plan keeps the clearance: quaternion holds the reason
            return self._hold_for_obstacles(t, t_now, t_next, quaternion, events, detection_s, tick_start)

        q, position, quaternion, position_error, orientation_error, adaptation_s, ik_s, fault = self._ik_stage(
            t_now, anchor, joints, horizon, position, quaternion, adapt_error, adaptation_s, events)
        reached = self._within(position_error, orientation_error)
        self._keep_plan(t_now, joints, horizon, q, position, quaternion, position_error, reached, fault, events)
        return self._finish_tick(t, t_now, t_next, events, detection_s, adaptation_s, ik_s, reached, position_error,
                                 tick_start)

    # ------------------------------------------------------------------ the tick's stages
    def _read_inputs(self, t, via_points, image, current_pose, current_joints, obstacles, events):
        """Validate ``t``, take the new obstacles, read the via-points (detected in ``image`` when
        given) and the measured pose and joints; returns ``(t, detection_s, anchor, joints)``."""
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
            position, quaternion = self._read_observation(via_points, events)
            self._update_via_points(position, quaternion, events)

        anchor = self._read_current_pose(current_pose, events)
        joints = self._read_current_joints(current_joints, events)
        return t, detection_s, anchor, joints

    def _anchor(self, t_now: float, anchor, events: list[LoopEvent]):
        """The pose the plan restarts from at ``t_now``: the measured one (reported when it is
        pushed off the plan), else the executed plan's, else none (the first plan)."""
        if anchor is None and self._safe is not None:
            anchor = self._planned_pose(t_now)
        elif anchor is not None and self._safe is not None:
            planned = self._planned_pose(t_now)
            offset = float((anchor[0] - planned[0]).norm())
            if offset > self.push_threshold:
                events.append(LoopEvent("pushed", None, f"measured pose {offset:.3f} m off the plan: re-anchored"))
        return anchor

    def _adapt_stage(self, t_now: float, t_next: float, anchor):
        """The horizon and, for a pose primitive, its adapted poses (a joint-space primitive plans
        them in :meth:`_ik_stage`). Returns ``(horizon, position, quaternion, adapt_error,
        adaptation_s)``: ``adapt_error`` is the adaptation's fault (handled as a failed tick);
        ``position`` ``None`` without a fault means no plan keeps the clearance (``quaternion``
        then holds the reason)."""
        start = time.perf_counter()
        horizon = self._horizon_times(t_now, t_next)
        position = quaternion = None  # a joint-space primitive plans them in the IK stage
        adapt_error: Exception | None = None
        if not self._joint_space:
            try:
                position, quaternion = self._adapt(t_now, anchor, horizon)
            except (RuntimeError, ValueError, ArithmeticError) as error:  # handled as a failed tick
                adapt_error = error
        return horizon, position, quaternion, adapt_error, time.perf_counter() - start

    def _ik_stage(self, t_now, anchor, joints, horizon, position, quaternion, adapt_error, adaptation_s, events):
        """Joints on the horizon (the joint-space plan, or the IK of the adapted poses), with any
        fault (``adapt_error`` included) and non-finite value replaced by the fallback (the last
        attempt, else the middle of the limits) and clamped to the limits.

        Returns ``(q, position, quaternion, position_error, orientation_error, adaptation_s, ik_s,
        fault)``; ``fault`` is the report's suffix, ``""`` without one.
        """
        start = time.perf_counter()

        def fallback() -> torch.Tensor:  # only computed on a fault: most ticks never need it
            if self._warm is not None:
                return interpolate_joints(*self._warm, horizon)
            lower, upper = self.robot.joint_lower.to(torch.float64), self.robot.joint_upper.to(torch.float64)
            return (0.5 * (lower + upper)).expand(horizon.numel(), -1)

        fault = ""
        self._tracked_residual = None  # set by _pose_ik when the IK core tracked the horizon
        try:
            if adapt_error is not None:
                raise adapt_error
            if self._joint_space:
                if self._warm is None:
                    events.append(LoopEvent("cold_start", None, "first plan: full inverse kinematics of the via-poses"))
                q, position, quaternion, position_error, orientation_error, adaptation_s = self._adapt_joints(
                    t_now, anchor, joints, horizon)
            else:
                q, position_error, orientation_error = self._pose_ik(horizon, position, quaternion, joints, events)
        except (RuntimeError, ValueError, ArithmeticError) as error:
            # A fault in the adaptation (via-points it cannot meet) or inside the IK (a NaN
            # Jacobian, a singular solve, NaN poses) must not stop the loop: the tick counts as not
            # reached and the last safe plan is kept.
            stage = "adaptation" if error is adapt_error else "IK"
            fault = f" ({stage} raised {type(error).__name__}: {error})"
            q = fallback()
            position_error = orientation_error = torch.full((horizon.numel(),), math.inf, **self._f64)
        if position is None:  # the joint-space plan failed: the fallback's poses
            position, quaternion = self.robot.forward_kinematics(q)
        # Non-finite joints are never planned, warm-started from or commanded.
        finite = torch.isfinite(q).all(-1) & torch.isfinite(position_error) & torch.isfinite(orientation_error)
        if not bool(finite.all()):
            fault = fault or " (IK returned non-finite values)"
            self._tracked_residual = None
            q = torch.where(finite.unsqueeze(-1), q, fallback().to(q))
            position_error = torch.where(finite, position_error, torch.full_like(position_error, math.inf))
        q = torch.maximum(torch.minimum(q, self.robot.joint_upper.to(q)), self.robot.joint_lower.to(q))
        ik_s = time.perf_counter() - start - (adaptation_s if self._joint_space else 0.0)
        return q, position, quaternion, position_error, orientation_error, adaptation_s, ik_s, fault

    def _pose_ik(self, horizon, position, quaternion, joints, events):
        """IK of the adapted poses: the full IK the first time, else tracking from the last attempt
        (and, when that attempt failed too, also from the executed plan, keeping the closer)."""
        if self._warm is None:
            events.append(LoopEvent("cold_start", None, "first plan: full inverse kinematics"))
            result = self.robot.inverse_kinematics(position, quaternion, q0=joints)
            return result.q, result.position_error, result.orientation_error
        q_init = interpolate_joints(*self._warm, horizon)
        if joints is not None:
            q_init[0] = joints
        q, position_error, orientation_error, residual = self._track(q_init, position, quaternion)
        if self._warm[1] is not self._safe.q and not self._within(position_error, orientation_error):
            # The last attempt failed too, so its joints may sit in a stretched or flipped
            # configuration (a via that was out of reach and came back): also try from the
            # executed plan and keep whichever gets closer.
            q_safe = interpolate_joints(self._safe.t, self._safe.q, horizon)
            if joints is not None:
                q_safe[0] = joints
            retry = self._track(q_safe, position, quaternion)
            if self._badness(*retry[1:3]) < self._badness(position_error, orientation_error):
                q, position_error, orientation_error, residual = retry
        self._tracked_residual = residual
        return q, position_error, orientation_error

    def _keep_plan(self, t_now, joints, horizon, q, position, quaternion, position_error, reached, fault, events):
        """The next warm start and the safe plan: this one when reached, else the last safe plan
        (the first time: the held current joints, else the closest in-limit solution)."""
        if not (fault and self._warm is None):  # a cold start that faulted is retried next tick
            self._warm = (horizon, q)
        plan = _Plan(horizon, q, position, quaternion, None if fault else self._tracked_residual)
        if reached:
            self._safe = plan
        elif self._safe is None and joints is not None:
            events.append(LoopEvent("ik_failed", None, f"first plan not reached{fault}: holding the current joints"))
            held_p, held_q = self.robot.forward_kinematics(joints.unsqueeze(0))
            self._safe = _Plan(torch.tensor([t_now], **self._f64), joints.unsqueeze(0), held_p, held_q)
        elif self._safe is None:
            events.append(LoopEvent("ik_failed", None, f"first plan not reached{fault} and no current joints: closest in-limit solution"))
            self._safe = plan
        else:
            worst = float(position_error.max())
            events.append(LoopEvent("ik_failed", None, f"horizon not reached (position error {worst:.4f} m){fault}: last safe plan kept"))

    def _finish_tick(self, t, t_now, t_next, events, detection_s, adaptation_s, ik_s, reached, position_error,
                     tick_start) -> TickResult:
        """The tick's report and log, and the safe plan's next targets (held when they collide)."""
        report = TickReport(
            t=t,
            detection_s=detection_s,
            adaptation_s=adaptation_s,
            ik_s=ik_s,
            total_s=time.perf_counter() - tick_start,
            events=events,
            ik_ok=reached,
            via_mask=~torch.isnan(self.via_position).any(-1),
            max_position_error=float(position_error.max()),
        )
        for event in events:
            if event.kind in ("jump_rejected", "ik_failed", "nan_observation"):
                logger.info("t=%.3f s %s (via %s): %s", t, event.kind, event.via_index, event.message)
        if self.obstacles and not self._clear(self._planned_pose(t_next)[0].unsqueeze(0)):
            return self._hold_for_obstacles(t, t_now, t_next, "the last safe plan's next target collides", events,
                                            detection_s, tick_start)
        return self._result(interpolate_joints(self._safe.t, self._safe.q, t_next), t_next, report)

    def _clear(self, position: torch.Tensor) -> bool:
        """Whether tool positions `(K, 3)` keep the clearance from every obstacle."""
        from torchpwlfd.obstacles import signed_distances

        phi, _ = signed_distances(self.obstacles, position.to(torch.float64))
        return bool((phi >= self.clearance).all())

    def _hold_for_obstacles(self, t, t_now, t_next, reason, events, detection_s, tick_start) -> TickResult:
        """Stop at the planned pose of ``t_now`` (a constant plan to the end, so the next tick
        re-plans from there) and report why."""
        events.append(LoopEvent("obstacle_blocked", None, f"{reason}: holding the current pose"))
        logger.info("t=%.3f s obstacle_blocked: %s", t, reason)
        if self._safe is not None:
            q = interpolate_joints(self._safe.t, self._safe.q, torch.tensor([t_now], **self._f64))[0]
            p, quat = self._planned_pose(t_now)
            knots = torch.tensor([t_now, max(self.t_end, t_now + 1e-3)], **self._f64)
            self._safe = _Plan(knots, q.expand(2, -1).clone(), p.expand(2, -1).clone(), quat.expand(2, -1).clone())
            self._warm = (self._safe.t, self._safe.q)
        elif self._warm is None:
            raise ValueError(f"the first tick is blocked by an obstacle ({reason}) and there is no plan to hold")
        report = TickReport(t=t, detection_s=detection_s, adaptation_s=time.perf_counter() - tick_start, ik_s=0.0,
                            total_s=time.perf_counter() - tick_start, events=events, ik_ok=False,
                            via_mask=~torch.isnan(self.via_position).any(-1))
        return self._result(self._safe.q[0].clone(), t_next, report)

    def _within(self, position_error: torch.Tensor, orientation_error: torch.Tensor) -> bool:
        return bool(((position_error <= self.position_tolerance) & (orientation_error <= self.orientation_tolerance)).all())

    def _badness(self, position_error: torch.Tensor, orientation_error: torch.Tensor) -> float:
        """Worst pose error over the horizon in units of the tolerances."""
        return float(torch.maximum(position_error / self.position_tolerance, orientation_error / self.orientation_tolerance).max())

    def _result(self, q_next: torch.Tensor, t_next: float, report: TickReport) -> TickResult:
        safe = self._safe
        return TickResult(
            q_next=q_next,
            t_next=t_next,
            horizon_t=safe.t.clone(),
            horizon_q=safe.q.clone(),
            horizon_position=safe.position.clone(),
            horizon_quaternion=safe.quaternion.clone(),
            report=report,
        )

    # ------------------------------------------------------------------ pieces of the tick
    def _read_current_pose(self, current_pose: Any, events: list[LoopEvent]):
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

    def _read_current_joints(self, current_joints: Any, events: list[LoopEvent]):
        if current_joints is None:
            return None
        q = as_float_tensor(current_joints, "current_joints", dtype=torch.float64, allow_nan=True).reshape(-1)
        check_last_dim(q, "current_joints", self.robot.n_joints)
        if torch.isnan(q).any():
            events.append(LoopEvent("nan_observation", None, "current joints hold NaN: not used"))
            return None
        lower, upper = self.robot.joint_lower.to(q), self.robot.joint_upper.to(q)
        return torch.maximum(torch.minimum(q, upper), lower)

    def _planned_pose(self, t: float) -> tuple[torch.Tensor, torch.Tensor]:
        """The executed plan's pose at ``t``: forward kinematics of its interpolated joints. At a
        knot of a tracked plan (each tick starts at the last one's next control time, a knot) that
        is the pose the IK core reached there, read from its residual."""
        safe = self._safe
        if safe.residual is not None:
            k = min(int(torch.searchsorted(safe.t, torch.tensor([t], **self._f64))), safe.t.numel() - 1)
            # a nanosecond off the knot moves the joints by ~1e-9 rad: the knot's pose it is
            if abs(float(safe.t[k]) - t) <= 1e-9:
                e = safe.residual[k]
                # e = (p* - p, log(q* q^-1)): p = p* - e_p, q = exp(e_r)^-1 q*
                turn = quaternion_inverse(quaternion_exp(e[3:]))
                return safe.position[k] - e[:3], quaternion_multiply(turn, safe.quaternion[k])
        q = interpolate_joints(safe.t, safe.q, torch.tensor([t], **self._f64))
        position, quaternion = self.robot.forward_kinematics(q)
        return position[0], quaternion[0]

    def _horizon_times(self, t_now: float, t_next: float) -> torch.Tensor:
        ahead = self.via_times[(self.via_times > t_next) & (self.via_times < self.t_end)]
        grid = torch.linspace(t_next, self.t_end, self.horizon_points, **self._f64)
        knots = torch.cat([torch.tensor([t_now, t_next], **self._f64), grid, ahead])
        knots = torch.unique(knots)  # sorted
        # Knots closer than a microsecond would make interpolation weights blow up.
        keep = torch.cat([torch.ones(1, dtype=torch.bool, device=knots.device), knots[1:] - knots[:-1] > 1e-6])
        return knots[keep]

    def _adapt(self, t_now: float, anchor, horizon: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Adapted poses on ``horizon``: the via-points ahead (with a value) plus the anchor at ``t_now``."""
        from torchpwlfd.pose import PoseViaPoints

        min_gap = 0.5 * self.control_period
        seen = ~torch.isnan(self.via_position).any(-1)
        ahead = seen & (self.via_times > t_now + min_gap) & (self.via_times <= self.t_end)
        t_v = [self.via_times[ahead]]
        p_v = [self.via_position[ahead]]
        q_v = [self.via_quaternion[ahead]]
        if anchor is not None:
            t_v.insert(0, torch.tensor([t_now], **self._f64))
            p_v.insert(0, anchor[0].reshape(1, 3))
            q_v.insert(0, anchor[1].reshape(1, 4))
        t_v, p_v, q_v = torch.cat(t_v), torch.cat(p_v), torch.cat(q_v)
        if self.obstacles:
            return self._adapt_around_obstacles(t_now, t_v, p_v, q_v, horizon)
        if t_v.numel() == 0:
            return self.primitive.predict(horizon)
        adapted = self.primitive.adapt(PoseViaPoints(t=t_v, position=p_v, quaternion=q_v))
        return adapted(horizon)

    def _adapt_joints(self, t_now: float, anchor, joints: torch.Tensor | None, horizon: torch.Tensor):
        """The joint-space primitive's plan on ``horizon``: no IK of the horizon.

        The via-poses ahead (and the anchor pose, unless the measured joints are given) become
        joint via-points by IK: warm-started from their solution of the last tick (the anchor:
        from the executed plan's joints, which already solve a planned anchor), else, the first
        time, the robot's full IK seeded from the learned mean there. Then one joint-space
        adaptation, inside the joint limits by construction, evaluated on the horizon.

        Returns the joints `(K, J)`, their poses `(K, 3)`, `(K, 4)`, the IK errors of the via-poses
        placed on the knot at or after each via time `(K,)` (m, rad; 0 elsewhere) and the
        adaptation's wall time (s; the rest of the call is IK).
        """
        from torchpwlfd.viapoints import ViaPoints

        primitive, robot = self.primitive, self.robot
        now = torch.tensor([t_now], **self._f64)
        t_solve, q_via, position_error, orientation_error = self._via_pose_joints(t_now, now, anchor, joints)
        t_ik = t_solve

        start = time.perf_counter()
        if joints is not None:
            t_solve, q_via = torch.cat([now, t_solve]), torch.cat([joints.reshape(1, -1), q_via])
        if not self._within(position_error, orientation_error):
            # a via-pose out of reach fails the tick; adapting to its closest joints would only bend
            # the attempt (the next tick's warm start) toward a pose the robot cannot take
            q = interpolate_joints(*self._warm, horizon) if self._warm is not None else primitive.predict_derivative(horizon, 0)
        elif t_solve.numel() == 0:
            q = primitive.predict_derivative(horizon, 0)  # the learned mean, without its variance
        else:
            # order 0 is the value itself, evaluated without entering the model's cache of grids: a
            # new horizon every tick would evict the grid the joint limits are checked on
            q = primitive.adapt(ViaPoints(t=t_solve, y=q_via)).derivative(horizon, 0)
        adaptation_s = time.perf_counter() - start
        position, quaternion = robot.forward_kinematics(q)
        knots = torch.searchsorted(horizon, t_ik).clamp(max=horizon.numel() - 1)
        zeros = torch.zeros(horizon.shape, **self._f64)
        position_error = zeros.scatter_reduce(0, knots, position_error, "amax")
        orientation_error = zeros.scatter_reduce(0, knots, orientation_error, "amax")
        return q, position, quaternion, position_error, orientation_error, adaptation_s

    def _via_pose_joints(self, t_now: float, now: torch.Tensor, anchor, joints: torch.Tensor | None):
        """IK of the via-poses ahead (and of the anchor pose at ``now`` `(1,)`, unless ``joints``
        are given), as :meth:`_adapt_joints` describes; keeps the via-points' solutions for the
        next tick. Returns their times `(V,)`, joints `(V, J)` and position and orientation errors
        `(V,)`."""
        primitive, robot = self.primitive, self.robot
        seen = ~torch.isnan(self.via_position).any(-1)
        ahead = torch.nonzero(seen & (self.via_times > t_now + 0.5 * self.control_period)
                              & (self.via_times <= self.t_end)).reshape(-1)
        t_solve, p_solve, q_solve = self.via_times[ahead], self.via_position[ahead], self.via_quaternion[ahead]
        warm = self._via_joints[ahead]
        with_anchor = joints is None and anchor is not None
        if with_anchor:
            # the latest attempt's joints there: a plan already through the anchor, or the last try at a push
            planned = interpolate_joints(*self._warm, now) if self._warm is not None else \
                torch.full((1, robot.n_joints), math.nan, **self._f64)
            t_solve, warm = torch.cat([now, t_solve]), torch.cat([planned, warm])
            p_solve, q_solve = torch.cat([anchor[0].reshape(1, 3), p_solve]), torch.cat([anchor[1].reshape(1, 4), q_solve])
        q_via = warm.clone()
        position_error = torch.zeros(t_solve.shape, **self._f64)
        orientation_error = torch.zeros(t_solve.shape, **self._f64)
        cold = torch.isnan(warm).any(-1)
        if bool(cold.any()):
            result = robot.inverse_kinematics(p_solve[cold].unsqueeze(1), q_solve[cold].unsqueeze(1),
                                              q0=primitive.predict_derivative(t_solve[cold], 0))
            q_via[cold] = result.q[:, 0]
            position_error[cold], orientation_error[cold] = result.position_error[:, 0], result.orientation_error[:, 0]
        if bool((~cold).any()):
            q_via[~cold], position_error[~cold], orientation_error[~cold], _ = self._track(
                warm[~cold], p_solve[~cold], q_solve[~cold])
        self._via_joints[ahead] = q_via[1:] if with_anchor else q_via  # the next tick's warm start
        return t_solve, q_via, position_error, orientation_error

    def _adapt_around_obstacles(self, t_now, t_v, p_v, q_v, horizon):
        """:func:`torchpwlfd.obstacles.adapt_pose` with the clearance checked on the remaining
        horizon (and its knots); ``(None, reason)`` when no clear plan is found."""
        from torchpwlfd.obstacles import adapt_pose
        from torchpwlfd.pose import PoseViaPoints

        # from the next control time on: the robot is at the anchor now, wherever the obstacle is
        ahead = horizon[horizon > t_now + 0.5 * self.control_period]
        t_next = float(ahead[0]) if ahead.numel() else self.t_end
        grid = torch.unique(torch.cat([torch.linspace(t_next, self.t_end, self.obstacle_grid_points, **self._f64),
                                       ahead]))
        if t_v.numel() == 0:
            position, quaternion = self.primitive.predict(horizon)
            clear = self._clear(self.primitive.predict(grid)[0])
            return (position, quaternion) if clear else (None, "the learned motion collides and nothing anchors it")
        try:
            # an escape from an approaching obstacle may need a sharp turn: no smoothness bound here
            # (the IK and the joint limits bound what the robot is asked to do)
            result = adapt_pose(self.primitive, PoseViaPoints(t=t_v, position=p_v, quaternion=q_v), self.obstacles,
                                self.clearance, t=grid, on_failure="flag", check_vias=False,
                                max_acceleration_ratio=math.inf)
        except ValueError as error:
            return None, str(error)
        if not result.report.all_solved:
            return None, f"no clear plan ({result.report.summary()})"
        return result(horizon)

    def _track(
        self, q: torch.Tensor, target_p: torch.Tensor, target_q: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Warm-started steps of the robot's IK core on all horizon poses at once, inside the limits
        (:meth:`~torchpwlfd.robots.Arm.track`: at most ``ik_iterations`` steps from the previous
        tick's solution, each pose stopping within 0.1x the tolerances).

        Returns the joints, the final position (m) and orientation (rad) errors `(K,)` and the
        residual `(K, 6)` they are the norms of.
        """
        return self.robot.track(
            q,
            target_p,
            target_q,
            iterations=self.ik_iterations,
            position_tolerance=self.position_tolerance,
            orientation_tolerance=self.orientation_tolerance,
            damping=self.damping,
            lm_damping=self.lm_damping,
            return_residual=True,
        )

    def _hold(self, t: float, events: list[LoopEvent], detection_s: float, tick_start: float) -> TickResult:
        report = TickReport(
            t=t, detection_s=detection_s, adaptation_s=0.0, ik_s=0.0, total_s=time.perf_counter() - tick_start,
            events=events, ik_ok=True, via_mask=~torch.isnan(self.via_position).any(-1),
        )
        return self._result(self._safe.q[-1].clone(), self.t_end, report)
