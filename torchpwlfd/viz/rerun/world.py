"""The state every entity writer of a :class:`~torchpwlfd.viz.rerun.Recording` shares, and the
primitive loggers they are built from.

:class:`World` owns the recording's stream handle, the ``world`` view's dimension and the extent
of the spatial data logged so far (which sizes radii and axes), the colours given to names, and
what has been logged (entity paths; plot, robot and scalar groups, which the blueprint lays out).
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from torchpwlfd.viz.rerun.common import AXIS_COLORS, DEFAULT_COLOR_INDEX, PALETTE, axes_vectors, check_name

__all__ = ["World", "check_options"]


def check_options(dim: int | None, dim_names: Sequence[str] | None, axis_length: float | None) -> tuple[str, ...] | None:
    """Checked ``dim``, ``dim_names`` (as a tuple) and ``axis_length`` of a Recording."""
    if dim not in (None, 2, 3):
        raise ValueError(f"dim must be 2, 3 or None, got {dim!r}")
    if dim_names is not None:
        dim_names = tuple(check_name(n, "dim_names entries") for n in dim_names)
        if len(set(dim_names)) != len(dim_names):
            raise ValueError(f"dim_names must be distinct, got {dim_names}")
    if axis_length is not None and not (np.isfinite(axis_length) and axis_length > 0):
        raise ValueError(f"axis_length must be a positive number, got {axis_length!r}")
    return dim_names


class World:
    """What a recording has logged so far, and how to log one more thing into it.

    Args:
        rr: the rerun module.
        stream: the ``rerun.RecordingStream`` written to.
        dim: dimension of the ``world`` view (2, 3, or ``None`` until the first spatial data).
        dim_names: names of the output dimensions (checked), or ``None``.
        axis_length: length of drawn orientation axes, or ``None`` for 8 % of the extent.
    """

    def __init__(self, rr: Any, stream: Any, *, dim: int | None, dim_names: tuple[str, ...] | None,
                 axis_length: float | None):
        self.rr = rr
        self.stream = stream
        self.dim = dim
        self.dim_names = dim_names
        self.axis_length = axis_length
        self.low: np.ndarray | None = None
        self.high: np.ndarray | None = None
        self.entities: set[str] = set()
        self.plot_dims: list[str] = []
        self.robot_groups: list[str] = []
        self.scalar_paths: list[str] = []
        self._color_names: dict[str, int] = {}
        self._world_logged = False

    # ------------------------------------------------------------------ names and colours
    def dim_name(self, d: int) -> str:
        """Name of output dimension ``d`` (registered for the blueprint's plots)."""
        name = self.dim_names[d] if self.dim_names is not None and d < len(self.dim_names) else f"dim_{d}"
        if name not in self.plot_dims:
            self.plot_dims.append(name)
        return name

    def base_color(self, name: str, color: Sequence[int] | None) -> tuple[int, ...]:
        """``color`` checked, else the colour of ``name`` (fixed for the session's names)."""
        if color is not None:
            color = tuple(int(c) for c in color)
            if len(color) not in (3, 4) or not all(0 <= c <= 255 for c in color):
                raise ValueError(f"color must be RGB or RGBA integers in 0..255, got {color}")
            return color
        if name in DEFAULT_COLOR_INDEX:
            return PALETTE[DEFAULT_COLOR_INDEX[name]]
        if name not in self._color_names:
            self._color_names[name] = (4 + len(self._color_names)) % len(PALETTE)
        return PALETTE[self._color_names[name]]

    def add_scalar_path(self, path: str) -> None:
        """Give ``path`` a time-series view in the blueprint (once)."""
        if path not in self.scalar_paths:
            self.scalar_paths.append(path)

    # ------------------------------------------------------------------ extent
    def spatial(self, y: np.ndarray, name: str, *, update_extent: bool = True) -> np.ndarray:
        """`(..., D)` -> `(..., 3)` world coordinates (z = 0 in 2-D); fixes ``dim`` on first use."""
        if y.shape[-1] < 2:
            raise ValueError(
                f"{name} has D = {y.shape[-1]}; the world view needs D >= 2 (1-D data: use the plots)"
            )
        if self.dim is None:
            self.dim = 2 if y.shape[-1] == 2 else 3
        planar = y[..., : min(self.dim, y.shape[-1])]
        out = np.concatenate([planar, np.zeros((*y.shape[:-1], 3 - planar.shape[-1]))], axis=-1)
        finite = out[np.isfinite(out).all(-1)]
        if update_extent and finite.size:
            low, high = finite.min(0), finite.max(0)
            self.low = low if self.low is None else np.minimum(self.low, low)
            self.high = high if self.high is None else np.maximum(self.high, high)
        if not self._world_logged:
            self.stream.log("world", self.rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
            self.entities.add("world")
            self._world_logged = True
        return out

    def extent(self) -> float:
        """Largest side of the box around the spatial data logged so far (0 before any)."""
        if self.low is None:
            return 0.0
        return float(np.max(self.high - self.low))

    def axes_len(self) -> float:
        """Length of drawn orientation axes."""
        if self.axis_length is not None:
            return self.axis_length
        extent = self.extent()
        return 0.08 * extent if extent > 0 else 0.1

    def radius(self, scale: float) -> float:
        """Radius of drawn lines and points, ``scale`` times the base radius."""
        extent = self.extent()
        return (0.004 * extent if extent > 0 else 0.005) * scale

    # ------------------------------------------------------------------ primitive loggers
    def log_world(self, entity: str, archetype: Any, step: int | None) -> None:
        """Log a spatial entity statically, or at tick ``step`` of the ``step`` timeline."""
        if step is None:
            self.stream.log(entity, archetype, static=True)
        else:
            self.stream.set_time("step", sequence=step)
            try:
                self.stream.log(entity, archetype)
            finally:
                self.stream.reset_time()
        self.entities.add(entity)

    def log_axes(self, entity: str, origins: np.ndarray, quaternion: np.ndarray, step: int | None) -> None:
        """Orientation axes `(K, 4)` xyzw at `(K, 3)` origins as three arrows each."""
        vectors = axes_vectors(quaternion, self.axes_len())
        self.log_world(entity, self.rr.Arrows3D(
            origins=np.repeat(origins, 3, axis=0), vectors=vectors.reshape(-1, 3),
            colors=np.tile(np.array(AXIS_COLORS), (origins.shape[0], 1)),
        ), step)

    def series(self, entity: str, times: np.ndarray, values: np.ndarray, *, color, label: str, width: float) -> None:
        """A time series on ``time``, drawn as a line."""
        rr = self.rr
        self.stream.send_columns(entity, indexes=[rr.TimeColumn("time", duration=times)],
                                 columns=rr.Scalars.columns(scalars=values))
        self.stream.log(entity, rr.SeriesLines(colors=[color], names=[label], widths=[width]), static=True)
        self.entities.add(entity)

    def series_points(self, entity: str, times: np.ndarray, values: np.ndarray, *, color, label: str) -> None:
        """A time series on ``time``, drawn as points."""
        rr = self.rr
        self.stream.send_columns(entity, indexes=[rr.TimeColumn("time", duration=times)],
                                 columns=rr.Scalars.columns(scalars=values))
        self.stream.log(entity, rr.SeriesPoints(colors=[color], names=[label], markers=["circle"],
                                                marker_sizes=[5.0]), static=True)
        self.entities.add(entity)
