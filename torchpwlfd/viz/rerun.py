"""Rerun logging of a learning-from-demonstration session: data, model, adaptation, robot.

One :class:`Recording` wraps its own ``rerun.RecordingStream`` (never the global default stream)
and logs everything on a ``time`` timeline in seconds; online-loop ticks go on a ``step``
sequence timeline. Nothing is sent anywhere unless asked: data is buffered in memory until
:meth:`Recording.save` writes a ``.rrd`` file; a viewer is started only by ``spawn=True`` /
:meth:`Recording.spawn`, a server only by ``serve=True`` / :meth:`Recording.serve`.

Entity layout (``[/b]`` is the flat index of a batched set, in C order, absent for unbatched
input; ``{dim}`` is the output dimension's name, ``dim_0``, ``dim_1``, ... unless ``dim_names`` is
given)::

    world                              view coordinates (3-D: right-handed, z up)
    world/demos/k                      demonstration k: line strip (static)
    world/demos/k/marker               its sample at each time (one row per sample time)
    world/demos/k/axes                 orientation axes along it (pose demonstrations, static)
    world/{name}[/b]                   a trajectory (prior, adapted, samples, simulated...): strip
    world/{name}[/b]/marker            its position at each grid time
    world/{name}[/b]/frame             its orientation axes at each grid time (if quaternions)
    world/{name}[/b]/axes              orientation axes every few samples along it (static)
    world/{name}[/b]/clearance         the path in segments coloured by its clearance (log_clearance)
    world/obstacles/k                  obstacle k (its batch entries as instances): solid shapes
    world/obstacles/k/clearance        the points within the clearance of it: a wireframe shell
    world/via/{name}[/b]               via-points of a set (labelled with their times)
    world/via/{name}[/b]/axes          their orientation axes (if quaternions)
    world/via/{name}[/b]/direction     their prescribed direction of travel (if directions)
    plots/{dim}/mean                   learned mean, one row per grid time
    plots/{dim}/upper, plots/{dim}/lower   mean +/- n_std standard deviations (default 2)
    plots/{dim}/demos/k                demonstration k, dimension {dim}
    plots/{dim}/{name}[/b]             a trajectory's dimension {dim}
    plots/{dim}/via/{name}[/b]         via-point values of dimension {dim} at the via-point times
    robot/{name}[/b]/joint_j           joint j (1..7 for the iiwa) in radians, one row per time
    clearance/{name}[/b]               a path's smallest signed distance to any obstacle per time
    clearance/required                 the clearance asked for, on the same times
    <path>                             anything logged with :meth:`Recording.log_scalars`

Everything is drawn with 3-D archetypes in one 3-D view; 2-D data lies on the z = 0 plane and a
2-D recording's view looks at it from above with y up (a Rerun 2-D view would draw y down and
flip the shapes). Axes are three arrows, x red, y green, z blue: the columns of the rotation matrix
of the unit quaternion (**xyzw**).

Static versus ``step``: without ``step`` the spatial entities (strips, via-points) are *static*
(shown at every time) and the time series and markers are logged on ``time``; with ``step=k``
the strips and via-points are logged at tick ``k`` of the ``step`` timeline instead (and no time
series, which would pile up on ``time``), so scrubbing ``step`` replays the online loop. Keep an
entity either static or stepped: in Rerun a static row hides every temporal row of the same
component.

Needs ``rerun-sdk >= 0.23`` (``set_time``, ``Scalars``, ``TimeColumn``); tested with 0.41. Reading a
file back (:func:`read_rrd`) uses ``rerun.chunk.RrdReader`` (0.41).
"""

from __future__ import annotations

import logging
import re
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from torchpwlfd._validation import as_float_tensor, check_times, check_unit_quaternion

__all__ = ["Recording", "EntityIndex", "read_rrd", "axes_vectors"]

logger = logging.getLogger(__name__)

_NAME = re.compile(r"^[A-Za-z0-9_.\-]+$")

# tab10, the matplotlib default cycle, so figures and recordings use the same colours.
_PALETTE = (
    (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
    (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207),
)
_DEMO_COLOR = (150, 150, 150)
_AXIS_COLORS = ((230, 40, 40), (40, 200, 40), (40, 90, 230))
_DEFAULT_COLOR_INDEX = {"prior": 0, "mean": 0, "adapted": 1, "samples": 1, "simulated": 2, "new": 3}


def _rerun():
    """Import rerun lazily and check that its API is the one this module is written against."""
    try:
        import rerun as rr
    except ImportError as error:  # pragma: no cover - depends on the environment
        raise ImportError(
            "torchpwlfd.viz.rerun needs rerun-sdk; install it with pip install 'torchpwlfd[viz]'"
        ) from error
    if not (hasattr(rr, "TimeColumn") and hasattr(rr, "Scalars") and hasattr(rr.RecordingStream, "set_time")):
        raise ImportError(
            f"torchpwlfd.viz.rerun needs rerun-sdk >= 0.23 (found {getattr(rr, '__version__', '?')}); "
            "pip install 'rerun-sdk>=0.23,<0.42'"
        )
    return rr


def _numpy(value: Any, name: str, *, allow_nan: bool = False) -> np.ndarray:
    """Tensor or array-like -> float64 numpy array, with the library's checks."""
    array = as_float_tensor(value, name, allow_nan=allow_nan).detach().cpu().to(torch.float64).numpy()
    if array.ndim == 1 and array.shape[0] == 1 and np.ndim(value) == 0:
        # np.ascontiguousarray (inside as_float_tensor) turns a bare number into shape (1,)
        array = array.reshape(())
    return array


def _check_name(name: str, what: str = "name", *, allow_slash: bool = False) -> str:
    if not isinstance(name, str):
        raise TypeError(f"{what} must be a str, got {type(name).__name__}")
    parts = name.split("/") if allow_slash else [name]
    if not name or not all(_NAME.match(p) for p in parts):
        raise ValueError(
            f"{what} must be made of letters, digits, '_', '-' or '.'"
            + (" (parts separated by '/')" if allow_slash else "")
            + f", got {name!r}"
        )
    return name


def _grid_times(t: Any, name: str, length: int | None = None) -> np.ndarray:
    t_tensor = as_float_tensor(t, name)
    if t_tensor.dim() == 0:
        t_tensor = t_tensor.reshape(1)
    check_times(t_tensor, name)
    if length is not None and t_tensor.shape[0] != length:
        raise ValueError(f"{name} has {t_tensor.shape[0]} times but the values have T = {length}")
    return t_tensor.detach().cpu().to(torch.float64).numpy()


def _set_suffixes(batch_shape: tuple[int, ...]) -> list[str]:
    """Entity-path suffixes of the sets of a batch: ``[""]`` unbatched, ``["/0", "/1", ...]`` batched."""
    if len(batch_shape) == 0:
        return [""]
    return [f"/{b}" for b in range(int(np.prod(batch_shape)))]


def _set_color(base: tuple[int, ...], index: int, *, batched: bool) -> tuple[int, ...]:
    """Colour of set ``index`` of a batch: the palette cycled from ``base``, so sets differ."""
    if not batched or base not in _PALETTE:
        return base
    return _PALETTE[(_PALETTE.index(base) + index) % len(_PALETTE)]


def _clearance_colors(distance: np.ndarray, clearance: float) -> np.ndarray:
    """`(K, 3)` uint8: red below ``clearance``, orange at it to green at three times it."""
    red, orange, green = np.array([214, 39, 40]), np.array([255, 127, 14]), np.array([44, 160, 44])
    scale = clearance if clearance > 0 else max(float(np.abs(distance[np.isfinite(distance)]).max(initial=0.0)), 1e-12)
    mix = np.clip((distance - clearance) / (2 * scale), 0.0, 1.0)[:, None]
    colors = orange * (1 - mix) + green * mix
    return np.where((distance < clearance)[:, None], red, colors).round().astype(np.uint8)


def axes_vectors(quaternion: Any, length: float) -> np.ndarray:
    """Orientation axes of unit quaternions as arrow vectors.

    Args:
        quaternion: `(..., 4)` unit quaternions, xyzw.
        length: arrow length (units of the positions).

    Returns:
        `(..., 3, 3)` numpy array: row ``k`` is axis ``k`` (x, y, z) scaled to ``length``, i.e.
        column ``k`` of the rotation matrix.
    """
    from torchpwlfd.orientation import quaternion_to_matrix

    q = check_unit_quaternion(as_float_tensor(quaternion, "quaternion").to(torch.float64), "quaternion")
    rotation = quaternion_to_matrix(q).detach().cpu().numpy()
    return np.swapaxes(rotation, -1, -2) * float(length)


@dataclass(frozen=True)
class EntityIndex:
    """What a ``.rrd`` file holds for one entity (see :func:`read_rrd`).

    Attributes:
        path: entity path without the leading ``/`` (as logged, e.g. ``world/demos/0``).
        static: whether it has static data.
        times: timeline name -> sorted unique times: seconds (float) for duration timelines
            such as ``time``, integers for sequences such as ``step``.
        rows: timeline name -> number of temporal rows on that timeline (duplicates counted).
        components: component columns present, e.g. ``("LineStrips3D:strips",)``.
    """

    path: str
    static: bool
    times: dict[str, np.ndarray] = field(default_factory=dict)
    rows: dict[str, int] = field(default_factory=dict)
    components: tuple[str, ...] = ()

    def n_times(self, timeline: str = "time") -> int:
        """Number of distinct time points on ``timeline`` (0 if the entity is not on it)."""
        return int(self.times[timeline].shape[0]) if timeline in self.times else 0


def read_rrd(path: str | Path) -> dict[str, EntityIndex]:
    """Index a ``.rrd`` file with Rerun's own reader: which entities, which time points.

    Args:
        path: a file written by :meth:`Recording.save` (or any Rerun recording).

    Returns:
        Entity path (no leading ``/``) -> :class:`EntityIndex`, for the first recording store of
        the file; Rerun's internal entities (``__properties`` ...) are left out.

    Raises:
        FileNotFoundError: ``path`` does not exist.
        ImportError: the installed rerun-sdk has no ``rerun.chunk.RrdReader``.
    """
    import pyarrow as pa

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"path {str(path)!r} is not a file")
    _rerun()
    try:
        from rerun.chunk import RrdReader
    except ImportError as error:  # pragma: no cover - depends on the environment
        raise ImportError("read_rrd needs rerun-sdk with rerun.chunk.RrdReader (0.41)") from error

    static: dict[str, bool] = {}
    times: dict[str, dict[str, list[np.ndarray]]] = {}
    components: dict[str, set[str]] = {}
    for chunk in RrdReader(path).stream():
        entity = chunk.entity_path.lstrip("/")
        if entity.startswith("__"):
            continue
        batch = chunk.to_record_batch()
        static[entity] = static.get(entity, False) or bool(chunk.is_static)
        entity_times = times.setdefault(entity, {})
        entity_components = components.setdefault(entity, set())
        for index, column_field in enumerate(batch.schema):
            kind = (column_field.metadata or {}).get(b"rerun:kind", b"").decode()
            if kind == "data":
                entity_components.add(column_field.name)
            elif kind == "index":
                column = batch.column(index)
                if pa.types.is_duration(column.type) or pa.types.is_timestamp(column.type):
                    values = column.cast(pa.int64()).to_numpy(zero_copy_only=False) / 1e9
                else:
                    values = column.to_numpy(zero_copy_only=False).astype(np.int64)
                entity_times.setdefault(column_field.name, []).append(values)
    return {
        entity: EntityIndex(
            path=entity,
            static=static[entity],
            times={name: np.unique(np.concatenate(parts)) for name, parts in times[entity].items()},
            rows={name: int(sum(p.shape[0] for p in parts)) for name, parts in times[entity].items()},
            components=tuple(sorted(components[entity])),
        )
        for entity in sorted(static)
    }


class Recording:
    """A Rerun recording of a torchpwlfd session, with a ready-made layout and blueprint.

    Example::

        rec = tp.viz.rerun.Recording("torchpwlfd-demo")
        rec.log_demonstrations(demos)
        rec.log_prediction(t, mean, var)
        rec.log_via_points(t_v, position, quaternion, name="new")
        rec.log_trajectory("adapted", t, pos, quat)
        rec.log_joint_targets(t, ik.q)
        rec.log_simulated(t, sim_pos)
        rec.save("demo.rrd")

    Args:
        application_id: Rerun application id (the viewer groups recordings and blueprints by it).
        path: write to this ``.rrd`` file from the start (needed to save *and* watch live with
            ``spawn``/``serve``); otherwise data is buffered until :meth:`save`.
        dim: spatial dimension of the ``world`` view, 2 or 3; ``None`` takes it from the first
            spatial data logged (2 for `D = 2`, else 3). Positions with more coordinates are cut
            to the first ``dim``; 2-D positions lie on the z = 0 plane. A 2-D view looks from +z.
        dim_names: names of the output dimensions for the ``plots/{dim}`` entities (default
            ``dim_0``, ``dim_1``, ...).
        axis_length: length of drawn orientation axes (units of the positions); default 8 % of the
            largest extent of the spatial data logged so far.
        recording_id: Rerun recording id; default a fresh random one per :class:`Recording`.
        spawn: start a Rerun viewer and stream to it (explicit opt-in; needs a display).
        serve: serve the data over gRPC for a viewer to connect to (explicit opt-in).

    Raises:
        ImportError: rerun-sdk is missing or older than 0.23.
        ValueError: ``dim`` not 2 or 3, bad ``dim_names`` or ``axis_length``.
    """

    def __init__(
        self,
        application_id: str = "torchpwlfd",
        *,
        path: str | Path | None = None,
        dim: int | None = None,
        dim_names: Sequence[str] | None = None,
        axis_length: float | None = None,
        recording_id: str | None = None,
        spawn: bool = False,
        serve: bool = False,
    ):
        rr = _rerun()
        if dim not in (None, 2, 3):
            raise ValueError(f"dim must be 2, 3 or None, got {dim!r}")
        if dim_names is not None:
            dim_names = tuple(_check_name(n, "dim_names entries") for n in dim_names)
            if len(set(dim_names)) != len(dim_names):
                raise ValueError(f"dim_names must be distinct, got {dim_names}")
        if axis_length is not None and not (np.isfinite(axis_length) and axis_length > 0):
            raise ValueError(f"axis_length must be a positive number, got {axis_length!r}")
        self.application_id = str(application_id)
        self.stream = rr.RecordingStream(
            self.application_id, recording_id=recording_id if recording_id is not None else uuid.uuid4()
        )
        self._dim = dim
        self._dim_names = dim_names
        self._axis_length = axis_length
        self._low: np.ndarray | None = None
        self._high: np.ndarray | None = None
        self._entities: set[str] = set()
        self._plot_dims: list[str] = []
        self._robot_groups: list[str] = []
        self._scalar_paths: list[str] = []
        self._color_names: dict[str, int] = {}
        self._world_logged = False
        self._path = Path(path) if path is not None else None
        self.server_uri: str | None = None
        self._spawned = False

        if self._path is not None:
            self._path.parent.mkdir(parents=True, exist_ok=True)
        if self._path is not None and (spawn or serve):
            sinks = [rr.FileSink(str(self._path))]
            if spawn:
                rr.spawn(connect=False, recording=self.stream)
                sinks.append(rr.GrpcSink())
            if serve:
                sinks.append(rr.GrpcServerSink())
            self.stream.set_sinks(*sinks)
        elif self._path is not None:
            self.stream.save(str(self._path))
        elif spawn:
            self.spawn()
        elif serve:
            self.serve()

    # ------------------------------------------------------------------ public properties
    @property
    def dim(self) -> int | None:
        """Spatial dimension of the ``world`` view (2 or 3), ``None`` until known."""
        return self._dim

    @property
    def entity_paths(self) -> list[str]:
        """Sorted paths of every entity logged so far (no leading ``/``)."""
        return sorted(self._entities)

    # ------------------------------------------------------------------ logging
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
        _check_name(name)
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
            y = _numpy(y, f"demonstrations[{k}]")
            if y.ndim == 1:
                y = y[:, None]
            if y.ndim != 2:
                raise ValueError(f"demonstrations[{k}] must have shape (N, D), got {y.shape}")
            times = _grid_times(t, f"demonstrations[{k}].t", y.shape[0])
            entity = f"{name}/{k}"
            self._log_path(
                entity, times, y, quaternion, color=_DEMO_COLOR, step=None, axes_every=axes_every,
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
        rr = _rerun()
        if name is not None:
            _check_name(name)
        mean = _numpy(mean, "mean")
        if mean.ndim == 1:
            mean = mean[:, None]
        if mean.ndim != 2:
            raise ValueError(f"mean must have shape (T, D), got {mean.shape}")
        times = _grid_times(t, "t", mean.shape[0])
        if var is not None:
            var = _numpy(var, "var")
            if var.ndim == 1:
                var = var[:, None]
            if var.shape != mean.shape:
                raise ValueError(f"var must have the shape of mean {mean.shape}, got {var.shape}")
            scale = max(1.0, float(np.abs(var).max()))
            if (var < -1e-9 * scale).any():
                raise ValueError("var must be non-negative (a variance)")
            std = np.sqrt(np.clip(var, 0.0, None))
        if not (np.isfinite(n_std) and n_std > 0):
            raise ValueError(f"n_std must be a positive number, got {n_std!r}")
        base = tuple(color) if color is not None else _PALETTE[0]
        light = tuple(int(c + 0.5 * (255 - c)) for c in base[:3])
        prefix = "" if name is None else f"{name}/"
        label = "mean" if name is None else f"{name} mean"
        for d in range(mean.shape[1]):
            root = f"plots/{self._dim_name(d)}/{prefix}"
            self._series(rr, root + "mean", times, mean[:, d], color=base, label=label, width=2.0)
            if var is not None:
                self._series(rr, root + "upper", times, mean[:, d] + n_std * std[:, d], color=light,
                             label=f"{label} + {n_std:g} std", width=1.0)
                self._series(rr, root + "lower", times, mean[:, d] - n_std * std[:, d], color=light,
                             label=f"{label} - {n_std:g} std", width=1.0)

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
        rr = _rerun()
        _check_name(name)
        step = self._check_step(step)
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
        y = _numpy(position, "position", allow_nan=True)
        if y.ndim == 1:
            y = y[:, None]
        batch_shape, m, d = y.shape[:-2], y.shape[-2], y.shape[-1]
        times = _numpy(t, "t")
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
            q = _numpy(quaternion, "quaternion", allow_nan=True)
            if q.shape != (*batch_shape, m, 4):
                raise ValueError(f"quaternion must have shape {(*batch_shape, m, 4)} (xyzw), got {q.shape}")
        v = None
        if direction is not None:
            v = _numpy(direction, "direction", allow_nan=True)
            if v.shape != y.shape:
                raise ValueError(f"direction must have the shape of position {y.shape}, got {v.shape}")

        base = self._base_color(name, color)
        flat_y = y.reshape(-1, m, d)
        flat_t = times.reshape(-1, m)
        flat_q = None if q is None else q.reshape(-1, m, 4)
        flat_v = None if v is None else v.reshape(-1, m, d)
        for b, suffix in enumerate(_set_suffixes(tuple(batch_shape))):
            entity = f"world/via/{name}{suffix}"
            set_color = _set_color(base, b, batched=len(batch_shape) > 0 and color is None)
            spatial = self._spatial(flat_y[b], "position") if d >= 2 else None
            if spatial is not None:
                keep = np.isfinite(spatial).all(-1)
                self._log_world(rr, entity, rr.Points3D(
                    spatial[keep], colors=[set_color], radii=[self._radius(1.8)],
                    labels=[f"t={tt:.3g} s" for tt in flat_t[b][keep]],
                ), step)
                if flat_q is not None:
                    has_q = keep & np.isfinite(flat_q[b]).all(-1)
                    self._log_axes(rr, entity + "/axes", spatial[has_q], flat_q[b][has_q], step)
                if flat_v is not None:
                    dirs = self._spatial(flat_v[b], "direction", update_extent=False)
                    has_v = keep & np.isfinite(dirs).all(-1)
                    norm = np.linalg.norm(dirs[has_v], axis=-1, keepdims=True)
                    self._log_world(rr, entity + "/direction", rr.Arrows3D(
                        origins=spatial[has_v], vectors=dirs[has_v] / np.where(norm > 0, norm, 1) * self._axes_len() * 1.5,
                        colors=[set_color],
                    ), step)
            if step is None:
                order = np.argsort(flat_t[b], kind="stable")
                for i in range(d):
                    values = flat_y[b][order, i]
                    finite = np.isfinite(values)
                    if finite.any():
                        self._series_points(rr, f"plots/{self._dim_name(i)}/via/{name}{suffix}",
                                            flat_t[b][order][finite], values[finite], color=set_color, label=f"via {name}")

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
        _check_name(name)
        step = self._check_step(step)
        y = _numpy(position, "position")
        if y.ndim == 1:
            y = y[:, None]
        batch_shape, n_times, d = y.shape[:-2], y.shape[-2], y.shape[-1]
        times = _grid_times(t, "t", n_times)
        q = None
        if quaternion is not None:
            q = _numpy(quaternion, "quaternion")
            if q.shape != (*batch_shape, n_times, 4):
                raise ValueError(f"quaternion must have shape {(*batch_shape, n_times, 4)} (xyzw), got {q.shape}")
            q = q.reshape(-1, n_times, 4)
        base = self._base_color(name, color)
        flat = y.reshape(-1, n_times, d)
        for b, suffix in enumerate(_set_suffixes(tuple(batch_shape))):
            set_color = _set_color(base, b, batched=len(batch_shape) > 0 and color is None)
            self._log_path(
                f"{name}{suffix}", times, flat[b], None if q is None else q[b], color=set_color, step=step,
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
        paths = _numpy(paths, "paths")
        if paths.ndim < 3:
            raise ValueError(f"paths must have shape (S, *B, T, D), got {paths.shape}")
        base = self._base_color(name, None)
        self.log_trajectory(name, t, paths, step=step, axes_every=0, color=(*base[:3], 90),
                            time_series=True, marker=False)

    def log_joint_targets(self, t: Any, q: Any, *, name: str = "joint_targets") -> None:
        """Log joint angles as one time series per joint: ``robot/{name}[/b]/joint_j``.

        Args:
            t: `(T,)` times, seconds.
            q: `(*B, T, J)` joint angles in radians (`J = 7` for the iiwa); joints numbered from 1
                as in the URDF (``lbr_iiwa_joint_1`` ...).
            name: group name, e.g. ``"joint_targets"`` or ``"simulated_joints"``.

        Raises:
            ValueError: shapes that do not agree, bad times.
        """
        rr = _rerun()
        _check_name(name)
        q = _numpy(q, "q")
        if q.ndim < 2:
            raise ValueError(f"q must have shape (*B, T, J), got {q.shape}")
        batch_shape, n_times, n_joints = q.shape[:-2], q.shape[-2], q.shape[-1]
        times = _grid_times(t, "t", n_times)
        flat = q.reshape(-1, n_times, n_joints)
        for b, suffix in enumerate(_set_suffixes(tuple(batch_shape))):
            group = f"robot/{name}{suffix}"
            if group not in self._robot_groups:
                self._robot_groups.append(group)
            for j in range(n_joints):
                self._series(rr, f"{group}/joint_{j + 1}", times, flat[b][:, j],
                             color=_PALETTE[j % len(_PALETTE)], label=f"joint {j + 1}", width=1.5)

    def log_simulated(self, t: Any, position: Any, quaternion: Any = None, *, name: str = "simulated") -> None:
        """Log the simulated end-effector path `(*B, T, 3)` (and `(*B, T, 4)` xyzw) like a trajectory."""
        self.log_trajectory(name, t, position, quaternion)

    def log_obstacles(
        self,
        obstacles: Any,
        *,
        clearance: float | None = None,
        name: str = "obstacles",
        color: Sequence[int] | None = None,
        step: int | None = None,
    ) -> None:
        """Log obstacles in ``world``: spheres as ellipsoids, boxes, capsules (2-D ones flat on z = 0).

        Entities ``world/{name}/k`` (obstacle ``k``, its batch entries as instances of one
        primitive; solid) and, with ``clearance``, ``world/{name}/k/clearance``: the obstacle grown
        by the clearance as a wireframe shell (see :mod:`torchpwlfd.viz.obstacle_geometry`).

        Args:
            obstacles: a :mod:`torchpwlfd.obstacles` shape or a sequence of them, 2-D or 3-D.
            clearance: the distance the adaptation keeps (units of the obstacles), >= 0.
            name: group name.
            color: RGB(A) 0-255 (default grey).
            step: log at tick ``step`` of the ``step`` timeline (moving obstacles) instead of statically.

        Raises:
            TypeError: something other than obstacle shapes.
            ValueError: a negative clearance, 3-D obstacles in a 2-D recording, bad names.
        """
        from torchpwlfd.viz.obstacle_geometry import primitives

        rr = _rerun()
        _check_name(name)
        step = self._check_step(step)
        items = self._obstacle_items(obstacles)
        base = tuple(int(c) for c in color) if color is not None else (127, 127, 127)
        solid, shell = base[:3] + (base[3] if len(base) == 4 else 230,), base[:3] + (90,)
        for k, obstacle in enumerate(items):
            centre, radius = obstacle.bounding_sphere()
            reach = radius.unsqueeze(-1) + (clearance or 0.0)
            self._spatial(_numpy(torch.cat([centre - reach, centre + reach]), "obstacles").reshape(-1, obstacle.dim),
                          name)
            entity = f"world/{name}/{k}"
            self._log_world(rr, entity, self._primitive(rr, *primitives(obstacle), solid, "solid"), step)
            if clearance is not None:
                self._log_world(rr, entity + "/clearance",
                                self._primitive(rr, *primitives(obstacle, float(clearance)), shell, "majorwireframe"),
                                step)

    def log_clearance(
        self,
        t: Any,
        path: Any,
        obstacles: Any,
        clearance: float,
        *,
        name: str = "adapted",
        step: int | None = None,
    ) -> torch.Tensor:
        """Log a path's clearance: the path coloured by its distance to the nearest obstacle, and
        that distance as a time series beside the clearance asked for.

        Segment colours: red where the signed distance is below ``clearance``, from orange at
        ``clearance`` to green at ``3 x clearance`` and beyond. Entities
        ``world/{name}[/b]/clearance`` and ``clearance/{name}[/b]``, ``clearance/required`` (with
        ``step``: the strip at that tick and the path's smallest distance as one value).

        Args:
            t: `(T,)` grid times, seconds.
            path: `(*B, T, P)` positions (the obstacles' units, `P` their dimension).
            obstacles: a :mod:`torchpwlfd.obstacles` shape or a sequence (batch dims broadcasting to `*B`).
            clearance: the clearance asked for, >= 0.
            name: the trajectory's name (as in :meth:`log_trajectory`).
            step: log at tick ``step`` of the ``step`` timeline instead.

        Returns:
            `(*B, T)` the smallest signed distance to any obstacle at each grid time (``inf``
            without obstacles).

        Raises:
            ValueError: shapes that do not agree, a negative clearance, bad times.
        """
        from torchpwlfd.obstacles import signed_distances

        rr = _rerun()
        _check_name(name)
        step = self._check_step(step)
        items = self._obstacle_items(obstacles)
        if not (np.isfinite(clearance) and clearance >= 0):
            raise ValueError(f"clearance must be a finite number >= 0, got {clearance!r}")
        x = as_float_tensor(path, "path", dtype=torch.float64, device="cpu")
        if x.dim() < 2 or (items and x.shape[-1] != items[0].dim):
            raise ValueError(f"path must have shape (*B, T, P) with P the obstacles' dimension, got {tuple(x.shape)}")
        times = _grid_times(t, "t", x.shape[-2])
        distance = signed_distances([o.to(dtype=torch.float64, device="cpu") for o in items], x)[0].amin(-2)
        flat_x, flat_d = x.reshape(-1, *x.shape[-2:]).numpy(), distance.reshape(-1, x.shape[-2]).numpy()
        batched = x.dim() > 2
        for b, suffix in enumerate(_set_suffixes(tuple(x.shape[:-2]))):
            spatial = self._spatial(flat_x[b], name)
            segment = np.minimum(flat_d[b][1:], flat_d[b][:-1])
            strips = np.stack([spatial[:-1], spatial[1:]], 1)
            self._log_world(rr, f"world/{name}{suffix}/clearance", rr.LineStrips3D(
                strips, colors=_clearance_colors(segment, float(clearance)), radii=[self._radius(1.2)]), step)
            entity = f"clearance/{name}{suffix}"
            if step is None:
                self._series(rr, entity, times, flat_d[b], color=_set_color(_PALETTE[1], b, batched=batched),
                             label=f"{name}{suffix} clearance", width=1.5)
            else:
                self.log_scalars(entity, float(flat_d[b].min()), step=step)
        if step is None:
            self._series(rr, "clearance/required", times, np.full(times.shape, float(clearance)),
                         color=(214, 39, 40), label="required clearance", width=1.0)
        if "clearance" not in self._scalar_paths:
            self._scalar_paths.append("clearance")
        return distance

    def log_scalars(
        self,
        path: str,
        values: Any,
        *,
        t: Any = None,
        step: int | None = None,
        names: Sequence[str] | None = None,
    ) -> None:
        """Log any scalar signal (tracking error, loop latency ...) as time series.

        Exactly one of ``t`` and ``step``:

        - ``t`` `(T,)` seconds with ``values`` `(T,)` (entity ``path``) or `(T, K)` (entities
          ``path/{names[k]}``, default ``path/k``);
        - ``step`` (int tick) with ``values`` a number (``path``) or `(K,)` (``path/{names[k]}``).

        Raises:
            ValueError: both or neither of ``t``/``step``, shapes that do not agree, bad names.
        """
        rr = _rerun()
        _check_name(path, "path", allow_slash=True)
        if (t is None) == (step is None):
            raise ValueError("log_scalars needs exactly one of t (seconds) and step (tick)")
        values = _numpy(values, "values")
        if step is not None:
            step = self._check_step(step)
            if values.ndim > 1:
                raise ValueError(f"values at one step must be a number or (K,), got {values.shape}")
            single = values.ndim == 0
            values = values.reshape(1, -1)
            index = rr.TimeColumn("step", sequence=[step])
        else:
            if values.ndim not in (1, 2):
                raise ValueError(f"values must have shape (T,) or (T, K), got {values.shape}")
            single = values.ndim == 1
            values = values.reshape(values.shape[0], -1)
            index = rr.TimeColumn("time", duration=_grid_times(t, "t", values.shape[0]))
        if names is not None:
            names = [_check_name(n, "names entries") for n in names]
            if len(names) != values.shape[1]:
                raise ValueError(f"names has {len(names)} entries but values have K = {values.shape[1]}")
            single = False
        for k in range(values.shape[1]):
            entity = path if single else f"{path}/{names[k] if names is not None else k}"
            self.stream.send_columns(entity, indexes=[index], columns=rr.Scalars.columns(scalars=values[:, k]))
            self._entities.add(entity)
        if path not in self._scalar_paths:
            self._scalar_paths.append(path)

    # ------------------------------------------------------------------ output
    def blueprint(self):
        """The default layout: the ``world`` view beside a grid of per-dimension plots, with joint
        and other series below them. Built from what has been logged so far.

        Returns:
            A ``rerun.blueprint.Blueprint``.
        """
        _rerun()
        import rerun.blueprint as rrb

        left = rrb.Spatial3DView(origin="world", name="world", **self._eye_controls(rrb))
        plots = [rrb.TimeSeriesView(origin=f"plots/{n}", name=n) for n in self._plot_dims]
        others = [rrb.TimeSeriesView(origin=g, name=g.split("/", 1)[1]) for g in self._robot_groups]
        others += [rrb.TimeSeriesView(origin=p, name=p) for p in self._scalar_paths]
        right_parts = []
        if plots:
            right_parts.append(rrb.Grid(*plots, name="dimensions"))
        if others:
            right_parts.append(rrb.Horizontal(*others) if len(others) > 1 else others[0])
        if right_parts:
            right = rrb.Vertical(*right_parts, row_shares=[2, 1][: len(right_parts)]) if len(right_parts) > 1 else right_parts[0]
            layout = rrb.Horizontal(left, right, column_shares=[3, 2])
        else:
            layout = left
        try:
            time_panel = rrb.TimePanel(state="expanded", timeline="time")
        except TypeError:  # rerun < 0.24 has no timeline argument
            time_panel = rrb.TimePanel(state="expanded")
        return rrb.Blueprint(
            layout,
            rrb.BlueprintPanel(state="collapsed"),
            rrb.SelectionPanel(state="collapsed"),
            time_panel,
        )

    def _eye_controls(self, rrb) -> dict[str, Any]:
        """A 2-D recording is looked at from above (+z), x to the right and y up, as on paper."""
        if self._dim != 2 or self._low is None or not hasattr(rrb, "EyeControls3D"):
            return {}
        center = (self._low + self._high) / 2
        height = 1.6 * max(self._extent(), 1e-6)
        return {"eye_controls": rrb.EyeControls3D(
            position=(float(center[0]), float(center[1]), height),
            look_target=(float(center[0]), float(center[1]), 0.0),
            eye_up=(0.0, 1.0, 0.0),
        )}

    def save(self, path: str | Path | None = None) -> Path:
        """Write everything logged so far, and the blueprint, to a ``.rrd`` file.

        Data logged afterwards keeps streaming into the same file (complete once the recording
        is closed or garbage-collected; readable before). Open it with ``rerun path.rrd``.

        Args:
            path: the file; may be omitted (or repeated) when ``path`` was given at construction.

        Returns:
            The path written.

        Raises:
            ValueError: no path at all, or a second, different path (a Rerun stream writes to one
                file; create the :class:`Recording` with ``path=`` to save while watching live).
        """
        if path is None:
            if self._path is None:
                raise ValueError("path must be given (no path was given at construction)")
            path = self._path
        path = Path(path)
        if self._path is None and self.server_uri is None and not self._spawned:
            path.parent.mkdir(parents=True, exist_ok=True)
            self.stream.save(str(path), default_blueprint=self.blueprint())
            self._path = path
        elif self._path is not None and path.resolve() == self._path.resolve():
            self.stream.send_blueprint(self.blueprint())
        else:
            raise ValueError(
                f"path {str(path)!r}: this recording already streams to "
                f"{str(self._path) if self._path is not None else 'a viewer'}; pass path= to Recording() "
                "to save and watch at the same time"
            )
        self.stream.flush()
        logger.info("rerun recording %s saved to %s", self.application_id, path)
        return path

    def spawn(self) -> None:
        """Start a Rerun viewer and stream this recording (buffered data included) to it."""
        self.stream.spawn(default_blueprint=self.blueprint())
        self._spawned = True

    def serve(self) -> str:
        """Serve this recording over gRPC (buffered data included); returns the URI to connect to."""
        self.server_uri = self.stream.serve_grpc(default_blueprint=self.blueprint())
        return self.server_uri

    def flush(self) -> None:
        """Block until everything logged has reached the file / viewer."""
        self.stream.flush()

    def close(self) -> None:
        """Flush and close the file / connections (writes the ``.rrd`` footer)."""
        self.stream.flush()
        self.stream.disconnect()

    def __enter__(self) -> "Recording":
        return self

    def __exit__(self, *exc_info: Any) -> None:
        self.close()

    def __repr__(self) -> str:
        return (f"Recording({self.application_id!r}, dim={self._dim}, entities={len(self._entities)}, "
                f"path={str(self._path) if self._path is not None else None!r})")

    # ------------------------------------------------------------------ internals
    def _obstacle_items(self, obstacles: Any) -> list[Any]:
        """A checked list of obstacle shapes whose dimension suits this recording's world view."""
        from torchpwlfd.obstacles.shapes import Obstacle

        items = [obstacles] if isinstance(obstacles, Obstacle) else list(obstacles)
        for k, obstacle in enumerate(items):
            if not isinstance(obstacle, Obstacle):
                raise TypeError(f"obstacles[{k}] must be a tp.obstacles Sphere, Box or Capsule, got {type(obstacle).__name__}")
            if self._dim == 2 and obstacle.dim == 3:
                raise ValueError(f"obstacles[{k}] is 3-D but this recording's world view is 2-D")
        return items

    @staticmethod
    def _primitive(rr, kind: str, arguments: dict[str, np.ndarray], color: tuple[int, ...], fill_mode: str):
        archetype = {"ellipsoids": rr.Ellipsoids3D, "boxes": rr.Boxes3D, "capsules": rr.Capsules3D}[kind]
        n = next(iter(arguments.values())).shape[0]
        return archetype(**arguments, colors=np.tile(np.array(color), (n, 1)), fill_mode=fill_mode)

    def _dim_name(self, d: int) -> str:
        name = self._dim_names[d] if self._dim_names is not None and d < len(self._dim_names) else f"dim_{d}"
        if name not in self._plot_dims:
            self._plot_dims.append(name)
        return name

    @staticmethod
    def _check_step(step: int | None) -> int | None:
        if step is None:
            return None
        if isinstance(step, bool) or not isinstance(step, (int, np.integer)):
            raise TypeError(f"step must be an int, got {type(step).__name__}")
        if step < 0:
            raise ValueError(f"step must be >= 0, got {step}")
        return int(step)

    def _base_color(self, name: str, color: Sequence[int] | None) -> tuple[int, ...]:
        if color is not None:
            color = tuple(int(c) for c in color)
            if len(color) not in (3, 4) or not all(0 <= c <= 255 for c in color):
                raise ValueError(f"color must be RGB or RGBA integers in 0..255, got {color}")
            return color
        if name in _DEFAULT_COLOR_INDEX:
            return _PALETTE[_DEFAULT_COLOR_INDEX[name]]
        if name not in self._color_names:
            self._color_names[name] = (4 + len(self._color_names)) % len(_PALETTE)
        return _PALETTE[self._color_names[name]]

    def _spatial(self, y: np.ndarray, name: str, *, update_extent: bool = True) -> np.ndarray:
        """`(..., D)` -> `(..., 3)` world coordinates (z = 0 in 2-D); fixes ``dim`` on first use."""
        if y.shape[-1] < 2:
            raise ValueError(
                f"{name} has D = {y.shape[-1]}; the world view needs D >= 2 (1-D data: use the plots)"
            )
        if self._dim is None:
            self._dim = 2 if y.shape[-1] == 2 else 3
        planar = y[..., : min(self._dim, y.shape[-1])]
        out = np.concatenate([planar, np.zeros((*y.shape[:-1], 3 - planar.shape[-1]))], axis=-1)
        finite = out[np.isfinite(out).all(-1)]
        if update_extent and finite.size:
            low, high = finite.min(0), finite.max(0)
            self._low = low if self._low is None else np.minimum(self._low, low)
            self._high = high if self._high is None else np.maximum(self._high, high)
        if not self._world_logged:
            rr = _rerun()
            self.stream.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
            self._entities.add("world")
            self._world_logged = True
        return out

    def _extent(self) -> float:
        if self._low is None:
            return 0.0
        return float(np.max(self._high - self._low))

    def _axes_len(self) -> float:
        if self._axis_length is not None:
            return self._axis_length
        extent = self._extent()
        return 0.08 * extent if extent > 0 else 0.1

    def _radius(self, scale: float) -> float:
        extent = self._extent()
        return (0.004 * extent if extent > 0 else 0.005) * scale

    def _log_world(self, rr, entity: str, archetype: Any, step: int | None) -> None:
        if step is None:
            self.stream.log(entity, archetype, static=True)
        else:
            self.stream.set_time("step", sequence=step)
            try:
                self.stream.log(entity, archetype)
            finally:
                self.stream.reset_time()
        self._entities.add(entity)

    def _log_axes(self, rr, entity: str, origins: np.ndarray, quaternion: np.ndarray, step: int | None) -> None:
        vectors = axes_vectors(quaternion, self._axes_len())
        self._log_world(rr, entity, rr.Arrows3D(
            origins=np.repeat(origins, 3, axis=0), vectors=vectors.reshape(-1, 3),
            colors=np.tile(np.array(_AXIS_COLORS), (origins.shape[0], 1)),
        ), step)

    def _series(self, rr, entity: str, times: np.ndarray, values: np.ndarray, *, color, label: str, width: float) -> None:
        self.stream.send_columns(entity, indexes=[rr.TimeColumn("time", duration=times)],
                                 columns=rr.Scalars.columns(scalars=values))
        self.stream.log(entity, rr.SeriesLines(colors=[color], names=[label], widths=[width]), static=True)
        self._entities.add(entity)

    def _series_points(self, rr, entity: str, times: np.ndarray, values: np.ndarray, *, color, label: str) -> None:
        self.stream.send_columns(entity, indexes=[rr.TimeColumn("time", duration=times)],
                                 columns=rr.Scalars.columns(scalars=values))
        self.stream.log(entity, rr.SeriesPoints(colors=[color], names=[label], markers=["circle"],
                                                marker_sizes=[5.0]), static=True)
        self._entities.add(entity)

    def _log_path(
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
        rr = _rerun()
        n_times, d = y.shape
        world = f"world/{entity}"
        q = None
        if quaternion is not None:
            q = _numpy(quaternion, "quaternion")
            if q.shape != (n_times, 4):
                raise ValueError(f"quaternion must have shape {(n_times, 4)} (xyzw), got {q.shape}")
        if d >= 2:
            spatial = self._spatial(y, entity)
            self._log_world(rr, world, rr.LineStrips3D([spatial], colors=[color], radii=[self._radius(radius_scale)]), step)
            if q is not None:
                every = max(1, n_times // 10) if axes_every is None else int(axes_every)
                if every < 0:
                    raise ValueError(f"axes_every must be >= 0, got {axes_every}")
                if every > 0:
                    self._log_axes(rr, world + "/axes", spatial[::every], q[::every], step)
            if marker and step is None:
                time_column = [rr.TimeColumn("time", duration=times)]
                self.stream.send_columns(world + "/marker", indexes=time_column, columns=rr.Points3D.columns(
                    positions=spatial, colors=np.tile(np.array(color), (n_times, 1)),
                    radii=np.full(n_times, self._radius(2.5 * radius_scale)),
                ))
                self._entities.add(world + "/marker")
                if q is not None:
                    vectors = axes_vectors(q, self._axes_len())
                    self.stream.send_columns(world + "/frame", indexes=time_column, columns=rr.Arrows3D.columns(
                        origins=np.repeat(spatial, 3, axis=0), vectors=vectors.reshape(-1, 3),
                        colors=np.tile(np.array(_AXIS_COLORS), (n_times, 1)),
                    ).partition([3] * n_times))
                    self._entities.add(world + "/frame")
        if time_series and step is None:
            for i in range(d):
                self._series(rr, f"plots/{self._dim_name(i)}/{entity}", times, y[:, i], color=color,
                             label=entity, width=1.0 if color == _DEMO_COLOR else 1.5)
