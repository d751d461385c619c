"""The loop's plan state: the plan being executed (the last safe one), the latest attempt (the
next tick's warm start) and when it was made; the horizon a plan is solved on."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from torchpwlfd.apps.online.interpolation import interpolate_joints
from torchpwlfd.apps.online.results import LoopEvent, Solved
from torchpwlfd.orientation import quaternion_exp, quaternion_inverse, quaternion_multiply

__all__ = ["Plan", "PlanState", "horizon_times"]


def horizon_times(via_times: torch.Tensor, t_now: float, t_next: float, t_end: float, points: int,
                  device: torch.device) -> torch.Tensor:
    """The knots `(K,)` s (float64 on ``device``) a plan is solved on: ``t_now``, ``t_next``,
    ``points`` samples from ``t_next`` to ``t_end`` and every via time `(M,)` ahead, sorted, none
    within 1 us of another."""
    f64 = dict(dtype=torch.float64, device=device)
    ahead = via_times[(via_times > t_next) & (via_times < t_end)]
    grid = torch.linspace(t_next, t_end, points, **f64)
    knots = torch.cat([torch.tensor([t_now, t_next], **f64), grid, ahead])
    knots = torch.unique(knots)  # sorted
    # Knots closer than a microsecond would make interpolation weights blow up.
    keep = torch.cat([torch.ones(1, dtype=torch.bool, device=knots.device), knots[1:] - knots[:-1] > 1e-6])
    return knots[keep]


@dataclass(frozen=True, eq=False)
class Plan:
    """Knot times `(K,)`, joints `(K, 7)` and planned tool poses `(K, 3)`, `(K, 4)` of one plan, and
    where the IK core tracked it, its final pose residual `(K, 6)` (planned - reached position, world
    rotation vector ``log(q_planned q_reached^-1)``): the reached poses without another FK pass."""

    t: torch.Tensor
    q: torch.Tensor
    position: torch.Tensor
    quaternion: torch.Tensor
    residual: torch.Tensor | None = None

    @classmethod
    def constant(cls, t_now: float, t_end: float, q: torch.Tensor, position: torch.Tensor,
                 quaternion: torch.Tensor) -> Plan:
        """Holding joints `(J,)` at the pose `(3,)`, `(4,)` from ``t_now`` to ``t_end`` (at least 1 ms)."""
        knots = torch.tensor([t_now, max(t_end, t_now + 1e-3)], dtype=torch.float64, device=q.device)
        return cls(knots, q.expand(2, -1).clone(), position.expand(2, -1).clone(), quaternion.expand(2, -1).clone())

    def joints_at(self, t: torch.Tensor) -> torch.Tensor:
        """The plan's joints `(..., J)` at times ``t`` `(...)` s (held at both ends)."""
        return interpolate_joints(self.t, self.q, t)

    def pose_at(self, robot: Any, t: float) -> tuple[torch.Tensor, torch.Tensor]:
        """The plan's tool pose `(3,)`, `(4,)` at ``t``: forward kinematics of its interpolated
        joints. At a knot of a tracked plan (each tick starts at the last one's next control time,
        a knot) that is the pose the IK core reached there, read from its residual."""
        now = torch.tensor([t], dtype=torch.float64, device=self.t.device)
        if self.residual is not None:
            k = min(int(torch.searchsorted(self.t, now)), self.t.numel() - 1)
            # a nanosecond off the knot moves the joints by ~1e-9 rad: the knot's pose it is
            if abs(float(self.t[k]) - t) <= 1e-9:
                e = self.residual[k]
                # e = (p* - p, log(q* q^-1)): p = p* - e_p, q = exp(e_r)^-1 q*
                turn = quaternion_inverse(quaternion_exp(e[3:]))
                return self.position[k] - e[:3], quaternion_multiply(turn, self.quaternion[k])
        position, quaternion = robot.forward_kinematics(self.joints_at(now))
        return position[0], quaternion[0]


@dataclass
class PlanState:
    """What the loop remembers between ticks.

    Attributes:
        safe: the plan being executed (the last one reached), ``None`` before the first.
        attempt: ``(t (K,), q (K, J))`` of the latest plan tried, reached or not: the next tick's
            warm start; ``None`` before the first (the next tick cold-starts).
        made_at: the trajectory time (s) the latest attempt was made at.
    """

    safe: Plan | None = None
    attempt: tuple[torch.Tensor, torch.Tensor] | None = None
    made_at: float | None = None

    def attempt_at(self, t: torch.Tensor) -> torch.Tensor:
        """The latest attempt's joints `(..., J)` at times ``t`` `(...)` s."""
        return interpolate_joints(*self.attempt, t)

    def tried(self, t_now: float, horizon: torch.Tensor, q: torch.Tensor) -> None:
        """Record the attempt made at ``t_now`` (its joints warm-start the next tick)."""
        self.attempt, self.made_at = (horizon, q), t_now

    def hold(self, plan: Plan, t_now: float) -> None:
        """Execute (and warm-start from) ``plan``, a hold made at ``t_now``."""
        self.safe = plan
        self.tried(t_now, plan.t, plan.q)

    def retried_from_failure(self) -> bool:
        """Whether the latest attempt is not the executed plan (it failed)."""
        return self.attempt[1] is not self.safe.q

    def keep(self, t_now: float, joints: torch.Tensor | None, horizon: torch.Tensor, solved: Solved, reached: bool,
             robot: Any, events: list[LoopEvent]) -> None:
        """After a solve at ``t_now``: the next warm start and the safe plan: this one when
        ``reached``, else the last safe plan (the first time: the held current joints `(J,)`,
        else the closest in-limit solution), reporting a failure in ``events``."""
        fault = solved.fault
        if not (fault and self.attempt is None):  # a cold start that faulted is retried next tick
            self.tried(t_now, horizon, solved.q)
        plan = Plan(horizon, solved.q, solved.position, solved.quaternion, None if fault else solved.residual)
        if reached:
            self.safe = plan
        elif self.safe is None and joints is not None:
            events.append(LoopEvent("ik_failed", None, f"first plan not reached{fault}: holding the current joints"))
            held_p, held_q = robot.forward_kinematics(joints.unsqueeze(0))
            now = torch.tensor([t_now], dtype=torch.float64, device=horizon.device)
            self.safe = Plan(now, joints.unsqueeze(0), held_p, held_q)
        elif self.safe is None:
            events.append(LoopEvent("ik_failed", None,
                                    f"first plan not reached{fault} and no current joints: closest in-limit solution"))
            self.safe = plan
        else:
            worst = float(solved.position_error.max())
            events.append(LoopEvent("ik_failed", None,
                                    f"horizon not reached (position error {worst:.4f} m){fault}: last safe plan kept"))
