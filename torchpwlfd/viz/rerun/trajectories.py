"""Entity writer for paths over time: demonstrations, the learned mean and its band, trajectories
(prior, adapted sets, simulated) and sample paths (``world/{name}``, ``plots/{dim}/...``)."""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from torchpwlfd.viz._arrays import numpy_of
from torchpwlfd.viz.rerun.common import (
    AXIS_COLORS, DEMO_COLOR, PALETTE, axes_vectors, check_name, check_step, grid_times, set_color, set_suffixes,
)
from torchpwlfd.viz.rerun.world import World

__all__ = ["TrajectoryWriter"]


class TrajectoryWriter:
    """Logs paths into a :class:`~torchpwlfd.viz.rerun.world.World`: a strip (+ axes) in ``world``,
    a marker (+ frame) on ``time`` and a series per output dimension."""

    def __init__(self, world: World):
        self.world = world

    def log_demonstrations(
        self,
        demonstrations: Any,
        *,
        name: str = "demos",
        axes_every: int | None = None,
    ) -> None:
        """Log demonstrations: a line strip each in ``world`` and their dimensions as series.

        Args:
            demonstrations: a :class:`~torchpwlfd.Demonstration` / ``PoseDemonstration`` or a
                sequence of them (anything with ``.t`` `(N,)` s and ``.y`` `(N, D)` or
                ``.position`` `(N, 3)` plus optional ``.quaternion`` `(N, 4)` xyzw), or
                ``(t, y)`` pairs. Lengths may differ.
            name: group name: ``world/{name}/k``, ``plots/{dim}/{name}/k``.
            axes_every: draw orientation axes every this many samples of a pose demonstration;
                ``None`` about 10 along each, 0 none.

        Raises:
            ValueError: a demonstration with bad times or shapes.
        """
        check_name(name)
        if hasattr(demonstrations, "t") or (isinstance(demonstrations, tuple) and len(demonstrations) == 2
                                             and not hasattr(demonstrations[0], "t")):
            demonstrations = [demonstrations]
        demonstrations = list(demonstrations)
        if not demonstrations:
            raise ValueError("demonstrations must hold at least one demonstration")
        for k, demo in enumerate(demonstrations):
            if hasattr(demo, "t"):
                t = demo.t
                y = demo.position if hasattr(demo, "position") else demo.y
                quaternion = getattr(demo, "quaternion", None)
            else:
                t, y = demo
                quaternion = None
            y = numpy_of(y, f"demonstrations[{k}]")
            if y.ndim == 1:
                y = y[:, None]
            if y.ndim != 2:
                raise ValueError(f"demonstrations[{k}] must have shape (N, D), got {y.shape}")
            times = grid_times(t, f"demonstrations[{k}].t", y.shape[0])
            self.log_path(
                f"{name}/{k}", times, y, quaternion, color=DEMO_COLOR, step=None, axes_every=axes_every,
                marker=True, time_series=True, radius_scale=0.6,
            )

    def log_prediction(
        self,
        t: Any,
        mean: Any,
        var: Any = None,
        *,
        name: str | None = None,
        n_std: float = 2.0,
        color: Sequence[int] | None = None,
    ) -> None:
        """Log a learned mean and its variance band as time series per output dimension.

        Rerun has no filled band: the band is two thin lines, ``mean +/- n_std * sqrt(var)``.
        The mean path in space is :meth:`log_trajectory` (e.g. ``log_trajectory("prior", t, mean)``).

        Args:
            t: `(T,)` grid times, seconds.
            mean: `(T, D)` (or `(T,)`) predictive mean.
            var: `(T, D)` (or `(T,)`) predictive variance, >= 0; ``None`` logs the mean only.
            name: ``None`` logs ``plots/{dim}/mean|upper|lower``; a name logs
                ``plots/{dim}/{name}/mean|upper|lower`` (e.g. a posterior after adaptation).
            n_std: half-width of the band in standard deviations.
            color: RGB(A) 0-255 of the mean line (default blue); the band is a lighter shade.

        Raises:
            ValueError: shapes that do not agree, negative variance, bad times.
        """
        if name is not None:
            check_name(name)
        mean = numpy_of(mean, "mean")
        if mean.ndim == 1:
            mean = mean[:, None]
        if mean.ndim != 2:
            raise ValueError(f"mean must have shape (T, D), got {mean.shape}")
        times = grid_times(t, "t", mean.shape[0])
        std = None if var is None else _standard_deviation(var, mean.shape)
        if not (np.isfinite(n_std) and n_std > 0):
            raise ValueError(f"n_std must be a positive number, got {n_std!r}")
        base = tuple(color) if color is not None else PALETTE[0]
        light = tuple(int(c + 0.5 * (255 - c)) for c in base[:3])
        prefix = "" if name is None else f"{name}/"
        label = "mean" if name is None else f"{name} mean"
        for d in range(mean.shape[1]):
            root = f"plots/{self.world.dim_name(d)}/{prefix}"
            self.world.series(root + "mean", times, mean[:, d], color=base, label=label, width=2.0)
            if std is not None:
                self.world.series(root + "upper", times, mean[:, d] + n_std * std[:, d], color=light,
                                  label=f"{label} + {n_std:g} std", width=1.0)
                self.world.series(root + "lower", times, mean[:, d] - n_std * std[:, d], color=light,
                                  label=f"{label} - {n_std:g} std", width=1.0)

    def log_trajectory(
        self,
        name: str,
        t: Any,
        position: Any,
        quaternion: Any = None,
        *,
        step: int | None = None,
        axes_every: int | None = None,
        color: Sequence[int] | None = None,
        time_series: bool = True,
        marker: bool = True,
    ) -> None:
        """Log a trajectory or a batch of them (prior, adapted sets, sample paths ...).

        Args:
            name: group name: ``world/{name}[/b]``, ``plots/{dim}/{name}[/b]``.
            t: `(T,)` grid times, seconds.
            position: `(*B, T, D)`; every leading set (flattened, C order) gets its own strip.
                `D = 1` logs the time series only; `D > dim` is cut to the first ``dim`` in ``world``.
            quaternion: `(*B, T, 4)` unit quaternions, xyzw, or ``None``.
            step: log the strips at this tick of the ``step`` timeline instead of statically; then
                no markers or time series are logged.
            axes_every: static orientation axes every this many samples; ``None`` about 10 along
                the path, 0 none.
            color: RGB(A) 0-255 for every set (default: a colour per name, cycling over sets).
            time_series: also log each output dimension under ``plots/{dim}/{name}[/b]``.
            marker: also log the moving marker (and frame) on ``time``.

        Raises:
            ValueError: shapes that do not agree, bad times, non-unit quaternions.
        """
        check_name(name)
        step = check_step(step)
        y = numpy_of(position, "position")
        if y.ndim == 1:
            y = y[:, None]
        batch_shape, n_times, d = y.shape[:-2], y.shape[-2], y.shape[-1]
        times = grid_times(t, "t", n_times)
        q = None
        if quaternion is not None:
            q = numpy_of(quaternion, "quaternion")
            if q.shape != (*batch_shape, n_times, 4):
                raise ValueError(f"quaternion must have shape {(*batch_shape, n_times, 4)} (xyzw), got {q.shape}")
            q = q.reshape(-1, n_times, 4)
        base = self.world.base_color(name, color)
        flat = y.reshape(-1, n_times, d)
        for b, suffix in enumerate(set_suffixes(tuple(batch_shape))):
            self.log_path(
                f"{name}{suffix}", times, flat[b], None if q is None else q[b],
                color=set_color(base, b, batched=len(batch_shape) > 0 and color is None), step=step,
                axes_every=axes_every, marker=marker, time_series=time_series, radius_scale=1.0,
            )

    def log_samples(self, t: Any, paths: Any, *, name: str = "samples", step: int | None = None) -> None:
        """Log sample paths `(S, *B, T, D)` as faint strips and series (no markers, no axes).

        Args:
            t: `(T,)` grid times, seconds.
            paths: `(S, *B, T, D)` sample paths; flattened over ``S`` and ``B`` (C order) into
                ``world/{name}/k``.
            name: group name.
            step: as in :meth:`log_trajectory`.
        """
        paths = numpy_of(paths, "paths")
        if paths.ndim < 3:
            raise ValueError(f"paths must have shape (S, *B, T, D), got {paths.shape}")
        base = self.world.base_color(name, None)
        self.log_trajectory(name, t, paths, step=step, axes_every=0, color=(*base[:3], 90),
                            time_series=True, marker=False)

    def log_path(
        self,
        entity: str,
        times: np.ndarray,
        y: np.ndarray,
        quaternion: Any,
        *,
        color,
        step: int | None,
        axes_every: int | None,
        marker: bool,
        time_series: bool,
        radius_scale: float,
    ) -> None:
        """One path `(T, D)`: strip (+ axes) in ``world``, marker/frame on ``time``, series per dim."""
        world = self.world
        n_times, d = y.shape
        q = None
        if quaternion is not None:
            q = numpy_of(quaternion, "quaternion")
            if q.shape != (n_times, 4):
                raise ValueError(f"quaternion must have shape {(n_times, 4)} (xyzw), got {q.shape}")
        if d >= 2:
            spatial = world.spatial(y, entity)
            world.log_world(f"world/{entity}", world.rr.LineStrips3D(
                [spatial], colors=[color], radii=[world.radius(radius_scale)]), step)
            if q is not None:
                every = max(1, n_times // 10) if axes_every is None else int(axes_every)
                if every < 0:
                    raise ValueError(f"axes_every must be >= 0, got {axes_every}")
                if every > 0:
                    world.log_axes(f"world/{entity}/axes", spatial[::every], q[::every], step)
            if marker and step is None:
                self._log_marker(f"world/{entity}", times, spatial, q, color=color, radius_scale=radius_scale)
        if time_series and step is None:
            for i in range(d):
                world.series(f"plots/{world.dim_name(i)}/{entity}", times, y[:, i], color=color,
                             label=entity, width=1.0 if color == DEMO_COLOR else 1.5)

    def _log_marker(self, entity: str, times: np.ndarray, spatial: np.ndarray, q: np.ndarray | None, *,
                    color, radius_scale: float) -> None:
        """The path's position (``entity/marker``) and orientation axes (``entity/frame``) on ``time``."""
        world, rr = self.world, self.world.rr
        n_times = spatial.shape[0]
        time_column = [rr.TimeColumn("time", duration=times)]
        world.stream.send_columns(entity + "/marker", indexes=time_column, columns=rr.Points3D.columns(
            positions=spatial, colors=np.tile(np.array(color), (n_times, 1)),
            radii=np.full(n_times, world.radius(2.5 * radius_scale)),
        ))
        world.entities.add(entity + "/marker")
        if q is not None:
            vectors = axes_vectors(q, world.axes_len())
            world.stream.send_columns(entity + "/frame", indexes=time_column, columns=rr.Arrows3D.columns(
                origins=np.repeat(spatial, 3, axis=0), vectors=vectors.reshape(-1, 3),
                colors=np.tile(np.array(AXIS_COLORS), (n_times, 1)),
            ).partition([3] * n_times))
            world.entities.add(entity + "/frame")


def _standard_deviation(var: Any, shape: tuple[int, ...]) -> np.ndarray:
    """``sqrt(var)`` of a checked variance of ``shape`` (rounding below zero clipped)."""
    var = numpy_of(var, "var")
    if var.ndim == 1:
        var = var[:, None]
    if var.shape != shape:
        raise ValueError(f"var must have the shape of mean {shape}, got {var.shape}")
    scale = max(1.0, float(np.abs(var).max()))
    if (var < -1e-9 * scale).any():
        raise ValueError("var must be non-negative (a variance)")
    return np.sqrt(np.clip(var, 0.0, None))
