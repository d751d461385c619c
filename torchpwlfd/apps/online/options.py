"""The online loop's settings, grouped and checked once, and its time range."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any

import torch

from torchpwlfd._validation import as_float_tensor

__all__ = ["LoopOptions", "LoopSetting", "merge_options", "resolve_times"]

_POSITIVE = ("control_period", "max_position_jump", "max_rotation_jump", "push_threshold", "position_tolerance",
             "orientation_tolerance")


@dataclass(frozen=True)
class LoopOptions:
    """Settings of :class:`~torchpwlfd.online.OnlineAdaptationLoop` (each also one of its keyword
    arguments, with the same name and default).

    Attributes:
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
        lm_damping: see ``damping``.
        obstacle_grid_points: points of the remaining horizon the clearance is checked on.

    Raises:
        ValueError: a setting out of its range.
    """

    control_period: float = 1 / 30
    horizon_points: int = 10
    max_position_jump: float = 0.1
    max_rotation_jump: float = 0.5
    confirm_ticks: int | None = 15
    push_threshold: float = 0.01
    ik_iterations: int = 4
    position_tolerance: float = 2e-3
    orientation_tolerance: float = 2e-2
    damping: float = 1e-6
    lm_damping: float = 0.1
    obstacle_grid_points: int = 200

    def __post_init__(self) -> None:
        self._check()
        for name in _POSITIVE + ("damping", "lm_damping"):
            object.__setattr__(self, name, float(getattr(self, name)))  # validated numbers, stored as floats

    def _check(self) -> None:
        """Raise ValueError for a setting out of its range."""
        for name in ("damping", "lm_damping"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite non-negative number, got {value!r}")
        for name in _POSITIVE:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value!r}")
        for name in ("horizon_points", "ik_iterations"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        confirm = self.confirm_ticks
        if confirm is not None and (isinstance(confirm, bool) or not isinstance(confirm, int) or confirm < 1):
            raise ValueError(f"confirm_ticks must be a positive int or None, got {confirm!r}")
        grid = self.obstacle_grid_points
        if isinstance(grid, bool) or not isinstance(grid, int) or grid < 3:
            raise ValueError(f"obstacle_grid_points must be an int >= 3, got {grid!r}")

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """The settings' names."""
        return tuple(f.name for f in fields(cls))


class LoopSetting:
    """A read-only loop attribute: the :class:`LoopOptions` field of the same name."""

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    def __get__(self, loop: Any, owner: type | None = None) -> Any:
        return self if loop is None else getattr(loop.options, self.name)

    def __set__(self, loop: Any, value: Any) -> None:
        raise AttributeError(f"{self.name} is fixed at construction: pass it to OnlineAdaptationLoop (or LoopOptions)")


def merge_options(options: LoopOptions | None, settings: dict[str, Any]) -> LoopOptions:
    """``options`` (default :class:`LoopOptions`) with the keyword ``settings`` replaced."""
    unknown = sorted(set(settings) - set(LoopOptions.names()))
    if unknown:
        raise TypeError(f"OnlineAdaptationLoop got unexpected keyword arguments {unknown}")
    if options is None:
        return LoopOptions(**settings)
    if not isinstance(options, LoopOptions):
        raise TypeError(f"options must be a LoopOptions, got {type(options).__name__}")
    return replace(options, **settings)


def _primitive_time_range(primitive: Any) -> tuple[float, float] | None:
    """The primitive's demonstrated time range, if it exposes one (pose, joint or position)."""
    for owner in (primitive, getattr(primitive, "gp", None)):
        value = getattr(owner, "time_range", None) if owner is not None else None
        if value is not None:
            return float(value[0]), float(value[1])
    return None


def resolve_times(primitive: Any, via_times: Any, mapper: Any,
                  time_range: tuple[float, float] | None) -> tuple[torch.Tensor, float, float]:
    """The via times `(M,)` s (default the mapper's) and the time range ``(t_start, t_end)`` s
    (default the primitive's), checked against each other and the primitive's range.

    Raises:
        ValueError: no via times or time range to be found, a decreasing range, via times
            outside it or not distinct, or a range beyond the primitive's.
    """
    if via_times is None:
        if mapper is None:
            raise ValueError("via_times must be given when no mapper is")
        via_times = mapper.t
    via_times = as_float_tensor(via_times, "via_times", dtype=torch.float64).reshape(-1).clone()
    if time_range is None:
        time_range = getattr(primitive, "time_range", None)
        if time_range is None and hasattr(primitive, "gp"):
            time_range = primitive.gp.time_range
        if time_range is None:
            raise ValueError("time_range must be given: the primitive does not expose one")
    t_start, t_end = (float(v) for v in time_range)
    if not t_end > t_start:
        raise ValueError(f"time_range must be increasing, got {time_range}")
    own = _primitive_time_range(primitive)
    if own is not None and (t_start < own[0] or t_end > own[1]):
        # the loop adapts at every tick's time: beyond the primitive's range every
        # adaptation would raise mid-run
        raise ValueError(f"time_range [{t_start:.6g}, {t_end:.6g}] s extends beyond the primitive's "
                         f"demonstrated range [{own[0]:.6g}, {own[1]:.6g}] s")
    if bool(((via_times < t_start) | (via_times > t_end)).any()):
        raise ValueError(f"via_times {via_times.tolist()} must lie in the time range [{t_start}, {t_end}] s")
    if via_times.numel() > 1 and float(torch.diff(via_times.sort().values).min()) <= 1e-6:
        # two markers at one time would make every adaptation with different poses fail
        raise ValueError(f"via_times must be distinct (more than 1 us apart), got {via_times.tolist()}")
    return via_times, t_start, t_end
