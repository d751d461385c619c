"""What the online loop hands out (:class:`TickResult`, :class:`TickReport`, :class:`LoopEvent`) and
the typed results its stages pass each other inside a tick."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch

from torchpwlfd.apps.online.interpolation import interpolate_joints

__all__ = ["EVENT_KINDS", "LoopEvent", "TickReport", "TickResult", "TickInputs", "Adapted", "Blocked",
           "Solution", "Solved"]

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


# ---------------------------------------------------------------------- between the tick's stages
@dataclass(frozen=True, eq=False)
class TickInputs:
    """The read stage's result: the tick's time (s), the detection's wall time (s), the measured
    tool pose ``(position (3,), unit quaternion (4,))`` and joints `(J,)` (``None``: not given or
    NaN)."""

    t: float
    detection_s: float
    anchor: tuple[torch.Tensor, torch.Tensor] | None
    joints: torch.Tensor | None


@dataclass(frozen=True)
class Blocked:
    """No plan keeps the clearance from the obstacles; ``reason`` says why."""

    reason: str


@dataclass(frozen=True, eq=False)
class Adapted:
    """The adapt stage's result: the horizon `(K,)` s and, for a pose primitive, the adapted poses
    on it `(K, 3)`, `(K, 4)` (``None`` for a joint-space primitive, which plans while solving, or
    after a fault); ``error``: the adaptation's fault (handled as a failed tick); its wall time, s."""

    horizon: torch.Tensor
    position: torch.Tensor | None
    quaternion: torch.Tensor | None
    error: Exception | None
    adaptation_s: float


@dataclass(frozen=True, eq=False)
class Solution:
    """A planner's joints on the horizon `(K, J)` with their position (m) and orientation (rad)
    errors `(K,)`; the poses `(K, 3)`, `(K, 4)` where the planner computed them; the IK core's
    final residual `(K, 6)` where it tracked the horizon; the adaptation's wall time (s) where the
    planner adapted while solving."""

    q: torch.Tensor
    position_error: torch.Tensor
    orientation_error: torch.Tensor
    position: torch.Tensor | None = None
    quaternion: torch.Tensor | None = None
    residual: torch.Tensor | None = None
    adaptation_s: float | None = None


@dataclass(frozen=True, eq=False)
class Solved:
    """The solve stage's result: finite joints inside the limits `(K, J)`, their planned poses, the
    pose errors `(K,)`, the wall times (s), ``fault`` (the report's suffix, ``""`` without one) and
    the tracked residual `(K, 6)` (``None`` unless the IK core tracked the horizon without fault)."""

    q: torch.Tensor
    position: torch.Tensor
    quaternion: torch.Tensor
    position_error: torch.Tensor
    orientation_error: torch.Tensor
    adaptation_s: float
    ik_s: float
    fault: str
    residual: torch.Tensor | None
