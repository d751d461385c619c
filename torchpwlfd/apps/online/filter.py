"""The via-point filter: the newest observation of each via-point, read (NaN and masked rows are
missing), then taken, kept or rejected as a jump until it is confirmed at its new place."""

from __future__ import annotations

from typing import Any

import torch

from torchpwlfd._validation import as_float_tensor
from torchpwlfd.apps.online.options import LoopOptions
from torchpwlfd.apps.online.results import LoopEvent
from torchpwlfd.orientation import geodesic_distance

__all__ = ["ViaPointFilter"]


class ViaPointFilter:
    """The accepted via poses of the loop, one per via time, NaN while never seen.

    Per via-point, the newest observation replaces the last accepted value unless it is missing or
    holds NaN (the last value is kept), or it moved by more than ``max_position_jump`` /
    ``max_rotation_jump`` since the last accepted value (rejected and reported; accepted only if it
    stays at its new place, consistently, for ``confirm_ticks`` ticks).

    Args:
        via_times: `(M,)` via times, s (float64).
        options: the loop's settings (the jump limits and ``confirm_ticks``).
        device: where the accepted poses live.

    Attributes:
        position: `(M, 3)` accepted via positions, m (NaN rows: never seen).
        quaternion: `(M, 4)` accepted via orientations, xyzw.
    """

    def __init__(self, via_times: torch.Tensor, options: LoopOptions, device: torch.device):
        self.via_times = via_times
        self.options = options
        self._f64 = dict(dtype=torch.float64, device=device)
        self.reset()

    @property
    def n(self) -> int:
        return int(self.via_times.numel())

    def reset(self) -> None:
        """Forget every via-point."""
        m, nan = self.n, float("nan")
        self.position = torch.full((m, 3), nan, **self._f64)
        self.quaternion = torch.full((m, 4), nan, **self._f64)
        self._candidate_position = torch.full((m, 3), nan, **self._f64)
        self._candidate_quaternion = torch.full((m, 4), nan, **self._f64)
        self._candidate_count = [0] * m

    def seen(self) -> torch.Tensor:
        """`(M,)` bool: the via-points with an accepted value."""
        return ~torch.isnan(self.position).any(-1)

    def ahead(self, t_now: float, min_gap: float, t_end: float) -> torch.Tensor:
        """`(M,)` bool: the seen via-points more than ``min_gap`` s after ``t_now``, up to ``t_end``."""
        return self.seen() & (self.via_times > t_now + min_gap) & (self.via_times <= t_end)

    def observe(self, via_points: Any, events: list[LoopEvent]) -> None:
        """Read the newest observations and update the accepted via-points, reporting in ``events``."""
        position, quaternion = self.read(via_points, events)
        self.update(position, quaternion, events)

    def read(self, via_points: Any, events: list[LoopEvent]) -> tuple[torch.Tensor, torch.Tensor]:
        """`(M, 3)`, `(M, 4)` observed via poses, NaN rows where missing (NaN, partly NaN or masked)."""
        m = self.n
        read = dict(dtype=torch.float64, allow_nan=True)
        position = as_float_tensor(via_points.position, "via_points.position", **read)
        quaternion = as_float_tensor(via_points.quaternion, "via_points.quaternion", **read)
        if position.shape != (m, 3) or quaternion.shape != (m, 4):
            raise ValueError(
                f"via_points must hold position (M, 3) and quaternion (M, 4) with M = {m}, "
                f"got {tuple(position.shape)} and {tuple(quaternion.shape)}"
            )
        t = getattr(via_points, "t", None)
        if t is not None:
            t = as_float_tensor(t, "via_points.t", dtype=torch.float64).reshape(-1)
            if t.shape != self.via_times.shape or not torch.allclose(t, self.via_times):
                raise ValueError(f"via_points.t {t.tolist()} differs from the loop's via_times "
                                 f"{self.via_times.tolist()}")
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

    def update(self, position: torch.Tensor, quaternion: torch.Tensor, events: list[LoopEvent]) -> None:
        """Take, keep or reject each observed via pose (NaN rows: missing)."""
        limits = self.options
        for i in range(self.n):
            p, q = position[i], quaternion[i]
            if torch.isnan(p).any():
                known = not torch.isnan(self.position[i]).any()
                events.append(LoopEvent("missing", i, "last value kept" if known else "never seen: left free"))
                continue
            if torch.isnan(self.position[i]).any():
                self.position[i], self.quaternion[i] = p, q
                continue
            if float((q * self.quaternion[i]).sum()) < 0:
                q = -q
            jump = float((p - self.position[i]).norm())
            turn = float(geodesic_distance(q, self.quaternion[i]))
            if jump <= limits.max_position_jump and turn <= limits.max_rotation_jump:
                self.position[i], self.quaternion[i] = p, q
                self._candidate_count[i] = 0
                continue
            events.append(LoopEvent("jump_rejected", i, f"moved {jump:.3f} m / {turn:.3f} rad in one tick"))
            if limits.confirm_ticks is not None:
                self._confirm(i, p, q, events)

    def _confirm(self, i: int, p: torch.Tensor, q: torch.Tensor, events: list[LoopEvent]) -> None:
        """Count a rejected observation of via-point ``i`` towards confirming its new place."""
        limits = self.options
        consistent = self._candidate_count[i] > 0 and (
            float((p - self._candidate_position[i]).norm()) <= limits.max_position_jump
            and float(geodesic_distance(q, self._candidate_quaternion[i])) <= limits.max_rotation_jump
        )
        self._candidate_count[i] = self._candidate_count[i] + 1 if consistent else 1
        self._candidate_position[i], self._candidate_quaternion[i] = p, q
        if self._candidate_count[i] >= limits.confirm_ticks:
            self.position[i], self.quaternion[i] = p, q
            self._candidate_count[i] = 0
            events.append(LoopEvent("jump_accepted", i, f"new place confirmed over {limits.confirm_ticks} ticks"))
