"""Resampling of demonstrations onto new time stamps: linear for positions, geodesic for orientations."""

from __future__ import annotations

from typing import Any

import torch

from torchpwlfd._validation import as_float_tensor, check_times
from torchpwlfd.data.demonstration import Demonstration, PoseDemonstration

__all__ = ["resample", "resample_pose"]


def _check_new_times(t_new: Any, t: torch.Tensor, name: str = "t_new") -> torch.Tensor:
    t_new = as_float_tensor(t_new, name, dtype=t.dtype, device=t.device)
    check_times(t_new, name)
    if bool(t_new[0] < t[0]) or bool(t_new[-1] > t[-1]):
        raise ValueError(
            f"{name} must lie within the demonstration's time range [{float(t[0])}, {float(t[-1])}] s, "
            f"got [{float(t_new[0])}, {float(t_new[-1])}] s (no extrapolation)"
        )
    return t_new


def _intervals(t: torch.Tensor, t_new: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Left neighbour index `(T,)` and weight `(T,)` in [0, 1] of each new time in ``t``."""
    if t.shape[0] == 1:
        return torch.zeros_like(t_new, dtype=torch.long), torch.zeros_like(t_new)
    index = (torch.searchsorted(t, t_new, right=True) - 1).clamp(0, t.shape[0] - 2)
    weight = (t_new - t[index]) / (t[index + 1] - t[index])
    return index, weight.clamp(0, 1)


def _interpolate(y: torch.Tensor, index: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    if y.shape[0] == 1:
        return y[index]
    w = weight.unsqueeze(-1)
    # (1 - w) a + w b returns a and b exactly at w = 0 and w = 1 (a + w (b - a) would not).
    return (1 - w) * y[index] + w * y[index + 1]


def resample(demo: Demonstration, t_new: Any) -> Demonstration:
    """Resample a demonstration at new times by linear interpolation.

    ``y(t) = (1 - w) y_j + w y_{j+1}``, ``w = (t - t_j) / (t_{j+1} - t_j)`` for ``t_j <= t <= t_{j+1}``;
    at an original sample time the original sample is returned exactly.

    Args:
        demo: the demonstration, ``t (N,)`` s, ``y (N, D)``.
        t_new: `(T,)` new times in seconds, strictly increasing, within ``[t_0, t_{N-1}]``.

    Returns:
        A new :class:`Demonstration` with ``t (T,)`` and ``y (T, D)`` in ``demo``'s dtype and device.

    Raises:
        TypeError: ``demo`` is not a :class:`Demonstration`, ``t_new`` is not numeric.
        ValueError: ``t_new`` is not 1-D, not strictly increasing, not finite, or leaves the
            demonstration's time range.
    """
    if not isinstance(demo, Demonstration):
        raise TypeError(f"demo must be a Demonstration, got {type(demo).__name__}")
    t_new = _check_new_times(t_new, demo.t)
    index, weight = _intervals(demo.t, t_new)
    return Demonstration(t_new, _interpolate(demo.y, index, weight), names=demo.names)


def resample_pose(demo: PoseDemonstration, t_new: Any) -> PoseDemonstration:
    """Resample a pose demonstration: positions linearly, orientations by slerp.

    Between neighbours ``q_j, q_{j+1}`` (sign-continuous, so the short arc is taken)
    ``q(t) = q_j exp(w log(q_j^-1 q_{j+1}))`` with the same ``w`` as :func:`resample`; the result
    is renormalised to unit length.

    Args:
        demo: the pose demonstration.
        t_new: `(T,)` new times in seconds, strictly increasing, within the demonstration's range.

    Returns:
        A new :class:`PoseDemonstration`: ``t (T,)``, ``position (T, 3)`` m, ``quaternion (T, 4)``
        unit xyzw.

    Raises:
        TypeError: ``demo`` is not a :class:`PoseDemonstration`.
        ValueError: bad ``t_new`` (as in :func:`resample`).
    """
    from torchpwlfd.orientation import compose_rotation_vector, relative_rotation_vector

    if not isinstance(demo, PoseDemonstration):
        raise TypeError(f"demo must be a PoseDemonstration, got {type(demo).__name__}")
    t_new = _check_new_times(t_new, demo.t)
    index, weight = _intervals(demo.t, t_new)
    position = _interpolate(demo.position, index, weight)
    q = demo.quaternion
    if q.shape[0] == 1:
        quaternion = q[index]
    else:
        step = relative_rotation_vector(q[index], q[index + 1])
        quaternion = compose_rotation_vector(q[index], weight.unsqueeze(-1) * step)
        quaternion = quaternion / quaternion.norm(dim=-1, keepdim=True)
    return PoseDemonstration(t_new, position, quaternion)
