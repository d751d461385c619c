"""Geometric metrics of adapted trajectories (the paper's Table I), measured from the path alone.

Every metric looks only at the sampled path `(*B, T, D)`, never at how a method encodes direction
(a derivative constraint, a frame, a weight distribution), so all methods are judged alike:

- Direction at an end is the *chord over a fixed fraction of the arc length*: from the first point
  to the point ``fraction`` of the total arc length along the path (start), or from the point
  ``1 - fraction`` of the way along to the last point (end). Sample the path on a dense grid first
  (the chord is taken on the polyline through the samples). ``fraction = 0.02`` by default.
- Start Cos ``= cos(v_s, v_o)`` between that start chord and the start frame's entry direction;
  End Cos likewise at the end with the end frame's exit direction (1 is best).
- End Dist ``= |xi_start - P_s| + |xi_end - P_e|`` in the units of the path (0 is best).
- Extent: the diagonal of the path's axis-aligned bounding box, the scale End Dist is read against.
"""

from __future__ import annotations

from typing import Any

import torch

from torchpwlfd._validation import as_float_tensor

__all__ = [
    "arc_length",
    "total_arc_length",
    "point_at_arc_length",
    "resample_by_arc_length",
    "start_direction",
    "end_direction",
    "cosine_similarity",
    "start_cos",
    "end_cos",
    "end_dist",
    "trajectory_extent",
]

DEFAULT_FRACTION = 0.02


def _as_path(trajectory: Any, name: str = "trajectory") -> torch.Tensor:
    path = as_float_tensor(trajectory, name)
    if path.dim() < 2:
        raise ValueError(f"{name} must have shape (*B, T, D), got {tuple(path.shape)}")
    if path.shape[-2] < 2:
        raise ValueError(f"{name} must have at least 2 points (T >= 2), got T = {path.shape[-2]}")
    if path.shape[-1] < 1:
        raise ValueError(f"{name} must have at least one dimension (D >= 1)")
    return path


def _check_fraction(fraction: float) -> float:
    if isinstance(fraction, bool) or not isinstance(fraction, (int, float)):
        raise TypeError(f"fraction must be a float, got {type(fraction).__name__}")
    if not 0.0 < float(fraction) <= 1.0:
        raise ValueError(f"fraction must lie in (0, 1], got {fraction}")
    return float(fraction)


def arc_length(trajectory: Any) -> torch.Tensor:
    """Cumulative arc length along a sampled path.

    Args:
        trajectory: `(*B, T, D)` points of the path, in order.

    Returns:
        `(*B, T)` arc length from the first point to each point (first entry 0), in the units of
        ``trajectory``.

    Raises:
        ValueError: fewer than 2 points, NaN/Inf, or a shape that is not `(*B, T, D)`.
    """
    path = _as_path(trajectory)
    steps = (path[..., 1:, :] - path[..., :-1, :]).norm(dim=-1)
    return torch.cat([torch.zeros_like(steps[..., :1]), torch.cumsum(steps, dim=-1)], dim=-1)


def total_arc_length(trajectory: Any) -> torch.Tensor:
    """Length `(*B,)` of the polyline through the points `(*B, T, D)`."""
    return arc_length(trajectory)[..., -1]


def point_at_arc_length(trajectory: Any, s: Any) -> torch.Tensor:
    """The point at arc length ``s`` along the polyline through the samples.

    Args:
        trajectory: `(*B, T, D)` points.
        s: `(*B,)` (or a float, broadcast) arc length from the first point, clamped to
            ``[0, total length]``.

    Returns:
        `(*B, D)` points, linearly interpolated on the segment that contains ``s``.
    """
    path = _as_path(trajectory)
    cumulative = arc_length(path)
    target = as_float_tensor(s, "s", dtype=path.dtype, device=path.device)
    if target.numel() == 1:
        target = target.reshape(())
    try:
        target = torch.broadcast_to(target, cumulative.shape[:-1])
    except RuntimeError:
        raise ValueError(
            f"s must broadcast to the batch shape {tuple(cumulative.shape[:-1])}, got {tuple(target.shape)}"
        ) from None
    target = torch.minimum(target.clamp(min=0.0), cumulative[..., -1])
    index = torch.searchsorted(cumulative.contiguous(), target.unsqueeze(-1).contiguous()).clamp(1, path.shape[-2] - 1)
    s0 = cumulative.gather(-1, index - 1)
    s1 = cumulative.gather(-1, index)
    length = s1 - s0
    # Zero-length segments (repeated samples) give the segment's end point.
    weight = torch.where(length > 0, (target.unsqueeze(-1) - s0) / torch.where(length > 0, length, 1.0), 1.0)
    gather = index.unsqueeze(-1).expand(*index.shape, path.shape[-1])
    p0 = path.gather(-2, gather - 1).squeeze(-2)
    p1 = path.gather(-2, gather).squeeze(-2)
    return p0 + weight * (p1 - p0)


def resample_by_arc_length(trajectory: Any, n_points: int) -> torch.Tensor:
    """Resample a path at ``n_points`` points equally spaced in arc length.

    Args:
        trajectory: `(*B, T, D)` points.
        n_points: number of output points (>= 2); the first and last input points are kept.

    Returns:
        `(*B, n_points, D)`.
    """
    if isinstance(n_points, bool) or not isinstance(n_points, int):
        raise TypeError(f"n_points must be an int, got {type(n_points).__name__}")
    if n_points < 2:
        raise ValueError(f"n_points must be >= 2, got {n_points}")
    path = _as_path(trajectory)
    total = total_arc_length(path)
    fractions = torch.linspace(0.0, 1.0, n_points, dtype=path.dtype, device=path.device)
    points = [point_at_arc_length(path, total * f) for f in fractions]
    return torch.stack(points, dim=-2)


def _require_length(total: torch.Tensor, name: str) -> None:
    if (total <= 0).any():
        raise ValueError(f"{name} has zero arc length: a point has no direction of travel")


def start_direction(trajectory: Any, fraction: float = DEFAULT_FRACTION) -> torch.Tensor:
    """Unit direction of travel at the start: the chord from the first point to the point
    ``fraction`` of the arc length along.

    Args:
        trajectory: `(*B, T, D)` points, sampled densely enough that the chord is resolved.
        fraction: share of the total arc length, in (0, 1]; default 0.02 (2 %).

    Returns:
        `(*B, D)` unit vectors.

    Raises:
        ValueError: a path of zero length, or ``fraction`` outside (0, 1].
    """
    fraction = _check_fraction(fraction)
    path = _as_path(trajectory)
    total = total_arc_length(path)
    _require_length(total, "trajectory")
    chord = point_at_arc_length(path, fraction * total) - path[..., 0, :]
    return chord / chord.norm(dim=-1, keepdim=True)


def end_direction(trajectory: Any, fraction: float = DEFAULT_FRACTION) -> torch.Tensor:
    """Unit direction of travel at the end: the chord from the point ``1 - fraction`` of the arc
    length along to the last point. Same arguments and result as :func:`start_direction`."""
    fraction = _check_fraction(fraction)
    path = _as_path(trajectory)
    total = total_arc_length(path)
    _require_length(total, "trajectory")
    chord = path[..., -1, :] - point_at_arc_length(path, (1.0 - fraction) * total)
    return chord / chord.norm(dim=-1, keepdim=True)


def cosine_similarity(u: Any, v: Any) -> torch.Tensor:
    """``<u, v> / (|u| |v|)`` `(*B,)` of vectors `(*B, D)` (broadcasting); zero vectors raise ValueError."""
    u = as_float_tensor(u, "u")
    v = as_float_tensor(v, "v", dtype=u.dtype, device=u.device)
    if u.dim() == 0 or v.dim() == 0 or u.shape[-1] != v.shape[-1]:
        raise ValueError(f"u and v must have the same last dimension, got {tuple(u.shape)} and {tuple(v.shape)}")
    nu, nv = u.norm(dim=-1), v.norm(dim=-1)
    if (nu == 0).any() or (nv == 0).any():
        raise ValueError("u and v must be non-zero vectors")
    return ((u * v).sum(-1) / (nu * nv)).clamp(-1.0, 1.0)


def start_cos(trajectory: Any, direction: Any, fraction: float = DEFAULT_FRACTION) -> torch.Tensor:
    """Start Cos `(*B,)`: cosine between :func:`start_direction` and the entry ``direction`` `(*B, D)`."""
    path = _as_path(trajectory)
    direction = as_float_tensor(direction, "direction", dtype=path.dtype, device=path.device)
    return cosine_similarity(start_direction(path, fraction), direction)


def end_cos(trajectory: Any, direction: Any, fraction: float = DEFAULT_FRACTION) -> torch.Tensor:
    """End Cos `(*B,)`: cosine between :func:`end_direction` and the exit ``direction`` `(*B, D)`."""
    path = _as_path(trajectory)
    direction = as_float_tensor(direction, "direction", dtype=path.dtype, device=path.device)
    return cosine_similarity(end_direction(path, fraction), direction)


def end_dist(trajectory: Any, start: Any, end: Any) -> torch.Tensor:
    """End Dist `(*B,)` ``= |xi_start - P_s| + |xi_end - P_e|``.

    Args:
        trajectory: `(*B, T, D)` points; ``xi_start``/``xi_end`` are its first and last points.
        start: `(*B, D)` the start frame's origin ``P_s``.
        end: `(*B, D)` the end frame's origin ``P_e``.

    Returns:
        `(*B,)` in the units of the trajectory.
    """
    path = _as_path(trajectory)
    start = as_float_tensor(start, "start", dtype=path.dtype, device=path.device)
    end = as_float_tensor(end, "end", dtype=path.dtype, device=path.device)
    for name, value in (("start", start), ("end", end)):
        if value.dim() == 0 or value.shape[-1] != path.shape[-1]:
            raise ValueError(f"{name} must have shape (*B, {path.shape[-1]}), got {tuple(value.shape)}")
    return (path[..., 0, :] - start).norm(dim=-1) + (path[..., -1, :] - end).norm(dim=-1)


def trajectory_extent(trajectory: Any) -> torch.Tensor:
    """Extent `(*B,)` of a path: the diagonal of its axis-aligned bounding box.

    Chosen over the largest pairwise distance ``d_max`` because it costs `O(T)` instead of
    `O(T^2)`; always ``d_max <= extent <= sqrt(D) * d_max``.
    """
    path = _as_path(trajectory)
    return (path.amax(dim=-2) - path.amin(dim=-2)).norm(dim=-1)
