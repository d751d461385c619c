"""Entity writer for via-points: points labelled with their times, their orientation axes and
direction arrows in ``world/via/{name}``, and markers on the plots (``plots/{dim}/via/{name}``)."""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from torchpwlfd.viz._arrays import numpy_of
from torchpwlfd.viz.rerun.common import check_name, check_step, set_color, set_suffixes
from torchpwlfd.viz.rerun.world import World

__all__ = ["ViaPointWriter"]


class ViaPointWriter:
    """Logs via-point sets into a :class:`~torchpwlfd.viz.rerun.world.World`."""

    def __init__(self, world: World):
        self.world = world

    def log_via_points(
        self,
        t: Any,
        position: Any = None,
        quaternion: Any = None,
        *,
        direction: Any = None,
        name: str = "new",
        step: int | None = None,
        color: Sequence[int] | None = None,
    ) -> None:
        """Log via-points: points (with axes / directions) in ``world`` and markers on the plots.

        Args:
            t: `(M,)` or `(*B, M)` via-point times, seconds; or a ``ViaPoints`` (its ``y`` and
                ``direction`` are used) or ``PoseViaPoints`` (``position``, ``quaternion``) object,
                with ``position`` etc. left ``None``.
            position: `(M, D)` or `(*B, M, D)` values; NaN = free coordinate. A via-point with a
                NaN spatial coordinate is not drawn in ``world``; NaN values are left off the plots.
            quaternion: `(*B, M, 4)` unit quaternions, xyzw (NaN rows: none), or ``None``.
            direction: `(*B, M, D)` direction of travel (drawn as an arrow; NaN rows: none).
            name: set name, e.g. ``"prior"`` or ``"new"``: ``world/via/{name}[/b]``.
            step: log at this tick of the ``step`` timeline (online loop) instead of statically;
                then no plot markers are logged.
            color: RGB(A) 0-255 of the points (default: blue for ``prior``, red for ``new``).

        Raises:
            ValueError: shapes that do not agree, Inf values, non-unit quaternions.
        """
        check_name(name)
        step = check_step(step)
        t, position, quaternion, direction = _unpack(t, position, quaternion, direction)
        y, times, q, v = _checked_arrays(t, position, quaternion, direction)
        batch_shape, m, d = y.shape[:-2], y.shape[-2], y.shape[-1]
        base = self.world.base_color(name, color)
        flat_y, flat_t = y.reshape(-1, m, d), times.reshape(-1, m)
        flat_q = None if q is None else q.reshape(-1, m, 4)
        flat_v = None if v is None else v.reshape(-1, m, d)
        for b, suffix in enumerate(set_suffixes(tuple(batch_shape))):
            set_rgb = set_color(base, b, batched=len(batch_shape) > 0 and color is None)
            if d >= 2:
                self._log_set_world(f"world/via/{name}{suffix}", flat_t[b], flat_y[b],
                                    None if flat_q is None else flat_q[b], None if flat_v is None else flat_v[b],
                                    color=set_rgb, step=step)
            if step is None:
                self._log_set_plots(f"via/{name}{suffix}", flat_t[b], flat_y[b], color=set_rgb, label=f"via {name}")

    def _log_set_world(self, entity: str, times: np.ndarray, y: np.ndarray, q: np.ndarray | None,
                       v: np.ndarray | None, *, color, step: int | None) -> None:
        """One set `(M, D)` in ``world``: labelled points, their axes and their direction arrows."""
        world, rr = self.world, self.world.rr
        spatial = world.spatial(y, "position")
        keep = np.isfinite(spatial).all(-1)
        world.log_world(entity, rr.Points3D(
            spatial[keep], colors=[color], radii=[world.radius(1.8)],
            labels=[f"t={tt:.3g} s" for tt in times[keep]],
        ), step)
        if q is not None:
            has_q = keep & np.isfinite(q).all(-1)
            world.log_axes(entity + "/axes", spatial[has_q], q[has_q], step)
        if v is not None:
            dirs = world.spatial(v, "direction", update_extent=False)
            has_v = keep & np.isfinite(dirs).all(-1)
            norm = np.linalg.norm(dirs[has_v], axis=-1, keepdims=True)
            world.log_world(entity + "/direction", rr.Arrows3D(
                origins=spatial[has_v], vectors=dirs[has_v] / np.where(norm > 0, norm, 1) * world.axes_len() * 1.5,
                colors=[color],
            ), step)

    def _log_set_plots(self, entity: str, times: np.ndarray, y: np.ndarray, *, color, label: str) -> None:
        """One set's finite values per dimension as points on ``plots/{dim}/{entity}``, in time order."""
        order = np.argsort(times, kind="stable")
        for i in range(y.shape[-1]):
            values = y[order, i]
            finite = np.isfinite(values)
            if finite.any():
                self.world.series_points(f"plots/{self.world.dim_name(i)}/{entity}",
                                         times[order][finite], values[finite], color=color, label=label)


def _unpack(t: Any, position: Any, quaternion: Any, direction: Any) -> tuple[Any, Any, Any, Any]:
    """``t, position, quaternion, direction``, read off a ``ViaPoints`` / ``PoseViaPoints`` passed as ``t``."""
    if position is None and hasattr(t, "t"):
        vias = t
        t = vias.t
        if hasattr(vias, "position"):
            position = vias.position
            quaternion = getattr(vias, "quaternion", None) if quaternion is None else quaternion
        else:
            position = vias.y
            direction = getattr(vias, "direction", None) if direction is None else direction
    if position is None:
        raise ValueError("position must be given (or pass a ViaPoints / PoseViaPoints as t)")
    return t, position, quaternion, direction


def _checked_arrays(
    t: Any, position: Any, quaternion: Any, direction: Any
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Values `(*B, M, D)`, times broadcast to `(*B, M)`, quaternions `(*B, M, 4)` and directions (or None)."""
    y = numpy_of(position, "position", allow_nan=True)
    if y.ndim == 1:
        y = y[:, None]
    batch_shape, m = y.shape[:-2], y.shape[-2]
    times = numpy_of(t, "t")
    if times.ndim == 0:
        times = times.reshape(1)
    if times.shape[-1] != m:
        raise ValueError(f"t has {times.shape[-1]} via-point times but position has M = {m}")
    try:
        times = np.broadcast_to(times, (*batch_shape, m))
    except ValueError:
        raise ValueError(f"t with shape {times.shape} does not broadcast to (*B, M) = {(*batch_shape, m)}") from None
    q = None
    if quaternion is not None:
        q = numpy_of(quaternion, "quaternion", allow_nan=True)
        if q.shape != (*batch_shape, m, 4):
            raise ValueError(f"quaternion must have shape {(*batch_shape, m, 4)} (xyzw), got {q.shape}")
    v = None
    if direction is not None:
        v = numpy_of(direction, "direction", allow_nan=True)
        if v.shape != y.shape:
            raise ValueError(f"direction must have the shape of position {y.shape}, got {v.shape}")
    return y, times, q, v
