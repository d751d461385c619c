"""Matplotlib figures of the method: per-dimension correction, 2-D / 3-D paths, method comparison.

Every function builds a ``matplotlib.figure.Figure`` directly (no pyplot, no global state, no
``show``), so it is safe in threads, notebooks and headless runs (Agg), and returns it; pass
``path=`` (or call :func:`save_figure`) to write it. Inputs are torch tensors or numpy arrays.
Colours follow matplotlib's default cycle (tab10), as in the Rerun recordings: prior blue, sets
of adapted trajectories from orange on, demonstrations grey.

What each figure holds (so a figure can be checked by counting its artists):

- :func:`plot_dimensions`: `D` rows; columns *prior*, and with ``corrected`` *correction* and
  *corrected*. Prior: one line per demonstration, the mean line, a band. Correction: a zero line,
  one line per set, one scatter per set with via-points. Corrected: the prior mean (dashed), one
  line per set, one band per set with ``corrected_var``, one scatter per set with via-points.
- :func:`plot_trajectory_2d`: one line per demonstration, per trajectory, per U-shaped frame; one
  scatter per via-point set; with ``mark_ends`` a start and a goal scatter.
- :func:`plot_path_3d`: one line per path; with quaternions three line collections (x, y, z axes)
  per path; one scatter for via-points; with ``mark_ends`` a start and a goal scatter.

Legends list what is drawn and can be seen, nothing else (:mod:`torchpwlfd.viz.marks`); sets are
named by ``set_names`` / ``labels`` / the mapping's keys, the same in every figure of a session.
- :func:`plot_method_comparison`: one bar axis per metric with one bar group per method, and a
  table of the means.
"""

from __future__ import annotations

import logging
import math
import textwrap
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import torch

from torchpwlfd.viz import marks
from torchpwlfd.viz._arrays import numpy_of as _numpy
from torchpwlfd.viz.u_frames import frames_of, u_frame

__all__ = [
    "plot_dimensions",
    "plot_trajectory_2d",
    "plot_path_3d",
    "plot_method_comparison",
    "save_figure",
    "u_frame",
    "COMPARISON_KEYS",
]

logger = logging.getLogger(__name__)

COMPARISON_KEYS = ("method", "scenario", "shape", "start_cos", "end_cos", "end_dist", "extent", "time_s")
"""Keys of a row of the comparison of methods (``torchpwlfd table1 --json``)."""

_METRIC_TITLES = {
    "start_cos": "Start Cos (1 is best)",
    "end_cos": "End Cos (1 is best)",
    "end_dist": "End Dist (0 is best)",
    "extent": "Extent",
    "time_s": "Time [s] (lower is better)",
}
_TAB10 = marks.TAB10
_DEMO_COLOR = "#969696"
_MEAN_WIDTH = 1.8  # pt, the learned mean's line (a band or demonstration within it cannot be seen)


def _figure(figsize: tuple[float, float]):
    from matplotlib.figure import Figure

    return Figure(figsize=figsize, layout="constrained")


def _demo_arrays(demos: Any) -> list[tuple[np.ndarray, np.ndarray]]:
    """Demonstrations (objects with ``.t`` and ``.y``/``.position``, or ``(t, y)`` pairs) -> arrays."""
    if demos is None:
        return []
    if hasattr(demos, "t") or (isinstance(demos, tuple) and len(demos) == 2 and not hasattr(demos[0], "t")):
        demos = [demos]
    out = []
    for k, demo in enumerate(demos):
        if hasattr(demo, "t"):
            t, y = demo.t, demo.position if hasattr(demo, "position") else demo.y
        else:
            t, y = demo
        t = _numpy(t, f"demos[{k}].t")
        y = _numpy(y, f"demos[{k}]")
        if y.ndim == 1:
            y = y[:, None]
        if t.ndim != 1 or y.ndim != 2 or y.shape[0] != t.shape[0]:
            raise ValueError(f"demos[{k}] must be t (N,) and y (N, D), got {t.shape} and {y.shape}")
        out.append((t, y))
    return out


def save_figure(fig: Any, path: str | Path, *, dpi: int = 150) -> Path:
    """Write a figure to ``path`` (format from the suffix: .png, .pdf, .svg ...), creating folders.

    Args:
        fig: a ``matplotlib.figure.Figure``.
        path: the file to write.
        dpi: resolution of raster formats.

    Returns:
        The path written.

    Raises:
        TypeError: ``fig`` is not a matplotlib Figure.
    """
    from matplotlib.figure import Figure

    if not isinstance(fig, Figure):
        raise TypeError(f"fig must be a matplotlib.figure.Figure, got {type(fig).__name__}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    logger.info("figure saved to %s", path)
    return path


def plot_dimensions(
    t: Any,
    prior_mean: Any,
    prior_var: Any = None,
    corrected: Any = None,
    t_v: Any = None,
    y_v: Any = None,
    demos: Any = None,
    *,
    corrected_var: Any = None,
    dim_names: Sequence[str] | None = None,
    set_names: Sequence[str] | None = None,
    n_std: float = 2.0,
    path: str | Path | None = None,
):
    """Per-dimension prior, correction and corrected trajectory: the pathwise update at a glance.

    ``corrected = prior + correction``, with
    ``correction(t) = k_c(t, t_v) [k_c(t_v, t_v) + Sigma]^-1 (y_v - prior(t_v))``; the correction
    column shows it together with the residuals ``y_v - prior(t_v)`` at the via-points (the prior
    read off at ``t_v`` by linear interpolation of the grid, for the plot only).

    Args:
        t: `(T,)` grid times, seconds.
        prior_mean: `(T, D)` (or `(T,)`) prior trajectory / learned mean.
        prior_var: `(T, D)` its variance, drawn as a band of ``n_std`` standard deviations.
        corrected: `(*B, T, D)` corrected trajectories (one line per set); ``None``: prior only.
        t_v: `(M,)` or `(*B, M)` via-point times, seconds.
        y_v: `(M, D)` or `(*B, M, D)` via-point values; NaN = free (not drawn).
        demos: demonstrations (``Demonstration`` objects or ``(t, y)`` pairs), drawn in grey.
        corrected_var: `(*B, T, D)` variance of the corrected trajectories (a band per set).
        dim_names: row titles, with units (``"x [m]"``; default ``dim 0``, ``dim 1``, ...).
        set_names: one legend name per corrected set, as the session's other figures name them
            (default ``set 0``, ``set 1``, ...; ``corrected`` for a single set).
        n_std: band half-width in standard deviations (a band, or a demonstration, within the
            mean line's width is not listed: the mean's legend entry says it covers it).
        path: also write the figure there (:func:`save_figure`).

    Returns:
        The ``matplotlib.figure.Figure``; ``fig.axes`` is row-major, `D` x (1 or 3).

    Raises:
        ValueError: shapes that do not agree, negative variances, via-points without times.
    """
    times, mean, std = _check_prior(t, prior_mean, prior_var)
    sets, corrected_std = _check_corrected(corrected, corrected_var, mean)
    n_sets = 1 if sets is None else sets.shape[0]
    via_t, via_y = _check_via_points(t_v, y_v, mean.shape[1], n_sets)
    demo_arrays = _check_dimension_options(n_std, dim_names, mean.shape[1], demos)
    if set_names is not None and len(set_names) != n_sets:
        raise ValueError(f"set_names has {len(set_names)} entries but corrected has {n_sets} sets")
    names = list(set_names) if set_names is not None else (["corrected"] if n_sets == 1 else [f"set {b}" for b in range(n_sets)])
    fig = _dimensions_figure(times, mean, std, (sets, names), corrected_std, via_t, via_y, demo_arrays, dim_names, n_std)
    if path is not None:
        save_figure(fig, path)
    return fig


def _check_prior(t: Any, prior_mean: Any, prior_var: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Grid times `(T,)`, prior mean `(T, D)` and its standard deviation (or None)."""
    mean = _numpy(prior_mean, "prior_mean")
    if mean.ndim == 1:
        mean = mean[:, None]
    if mean.ndim != 2:
        raise ValueError(f"prior_mean must have shape (T, D), got {mean.shape}")
    n_times = mean.shape[0]
    times = _numpy(t, "t")
    if times.shape != (n_times,):
        raise ValueError(f"t must have shape (T,) = ({n_times},), got {times.shape}")
    std = None
    if prior_var is not None:
        var = _numpy(prior_var, "prior_var")
        if var.ndim == 1:
            var = var[:, None]
        if var.shape != mean.shape:
            raise ValueError(f"prior_var must have the shape of prior_mean {mean.shape}, got {var.shape}")
        if (var < 0).any():
            raise ValueError("prior_var must be non-negative (a variance)")
        std = np.sqrt(var)
    return times, mean, std


def _check_corrected(
    corrected: Any, corrected_var: Any, mean: np.ndarray
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Corrected trajectories as `(n_sets, T, D)` and their standard deviations (or None each)."""
    n_times, d = mean.shape
    sets = None
    if corrected is not None:
        corr = _numpy(corrected, "corrected")
        if corr.ndim == 1:
            corr = corr[:, None]
        if corr.shape[-2:] != mean.shape:
            raise ValueError(f"corrected must have shape (*B, T, D) with (T, D) = {mean.shape}, got {corr.shape}")
        sets = corr.reshape(-1, n_times, d)
    corrected_std = None
    if corrected_var is not None:
        if sets is None:
            raise ValueError("corrected_var is given but corrected is not")
        cvar = _numpy(corrected_var, "corrected_var")
        if cvar.shape != corr.shape:
            raise ValueError(f"corrected_var must have the shape of corrected {corr.shape}, got {cvar.shape}")
        if (cvar < 0).any():
            raise ValueError("corrected_var must be non-negative (a variance)")
        corrected_std = np.sqrt(cvar).reshape(-1, n_times, d)
    return sets, corrected_std


def _check_via_points(t_v: Any, y_v: Any, d: int, n_sets: int) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Via-point times `(n_sets, M)` and values `(n_sets, M, D)`, one set per corrected set (or None)."""
    via_t = via_y = None
    if (t_v is None) != (y_v is None):
        raise ValueError("t_v and y_v must be given together")
    if y_v is not None:
        via_y = _numpy(y_v, "y_v", allow_nan=True)
        if via_y.ndim == 1:
            via_y = via_y[:, None]
        if via_y.shape[-1] != d:
            raise ValueError(f"y_v must have last dimension D = {d}, got shape {via_y.shape}")
        m = via_y.shape[-2]
        via_t = _numpy(t_v, "t_v").reshape(-1) if np.ndim(t_v) == 0 else _numpy(t_v, "t_v")
        if via_t.shape[-1] != m:
            raise ValueError(f"t_v has {via_t.shape[-1]} times but y_v has M = {m}")
        try:
            via_batch = np.broadcast_shapes(via_t.shape[:-1], via_y.shape[:-2])
        except ValueError:
            raise ValueError(f"t_v {via_t.shape} and y_v {via_y.shape} have batch shapes that do not broadcast") from None
        n_via_sets = int(np.prod(via_batch))
        if n_via_sets not in (1, n_sets):
            raise ValueError(f"y_v has {n_via_sets} via-point sets but corrected has {n_sets}")
        via_y = np.broadcast_to(np.broadcast_to(via_y, (*via_batch, m, d)).reshape(-1, m, d), (n_sets, m, d))
        via_t = np.broadcast_to(np.broadcast_to(via_t, (*via_batch, m)).reshape(-1, m), (n_sets, m))
    return via_t, via_y


def _check_dimension_options(
    n_std: float, dim_names: Sequence[str] | None, d: int, demos: Any
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Check ``n_std`` and ``dim_names``; return the demonstrations as ``(t, y)`` arrays."""
    if not (math.isfinite(n_std) and n_std > 0):
        raise ValueError(f"n_std must be a positive number, got {n_std!r}")
    if dim_names is not None and len(dim_names) != d:
        raise ValueError(f"dim_names has {len(dim_names)} entries but the data has D = {d}")
    demo_arrays = _demo_arrays(demos)
    for k, (_, y) in enumerate(demo_arrays):
        if y.shape[1] < d:
            raise ValueError(f"demos[{k}] has D = {y.shape[1]} but prior_mean has D = {d}")
    return demo_arrays


def _dimensions_figure(
    times: np.ndarray,
    mean: np.ndarray,
    std: np.ndarray | None,
    named_sets: tuple[np.ndarray | None, list[str]],
    corrected_std: np.ndarray | None,
    via_t: np.ndarray | None,
    via_y: np.ndarray | None,
    demo_arrays: list[tuple[np.ndarray, np.ndarray]],
    dim_names: Sequence[str] | None,
    n_std: float,
):
    """One row per dimension: the prior column and, with corrected sets, correction and corrected."""
    (sets, names), d = named_sets, mean.shape[1]
    n_cols = 1 if sets is None else 3
    fig = _figure((4.0 * n_cols, 2.2 * d + 0.6))
    axes = fig.subplots(d, n_cols, squeeze=False, sharex=True)
    for i in range(d):
        label = dim_names[i] if dim_names is not None else f"dim {i}"
        _draw_prior_column(axes[i, 0], i, label, times, mean, std, demo_arrays, n_std)
        if sets is not None:
            _draw_corrected_columns(axes[i, 1], axes[i, 2], i, times, mean, sets, corrected_std, via_t, via_y, n_std,
                                    names)
    axes[0, 0].set_title("prior")
    if sets is not None:
        axes[0, 1].set_title("correction")
        axes[0, 2].set_title("corrected")
        # beside the column, not over the paths
        marks.legend(axes[0, 2], fontsize="small", loc="upper left", bbox_to_anchor=(1.02, 1.0))
    marks.legend(axes[0, 0], fontsize="small")
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    return fig


def _draw_prior_column(
    ax: Any,
    i: int,
    label: str,
    times: np.ndarray,
    mean: np.ndarray,
    std: np.ndarray | None,
    demo_arrays: list[tuple[np.ndarray, np.ndarray]],
    n_std: float,
) -> None:
    demo_lines = [ax.plot(dt, dy[:, i], color=_DEMO_COLOR, lw=0.8)[0] for dt, dy in demo_arrays]
    mean_line = ax.plot(times, mean[:, i], color=_TAB10[0], lw=_MEAN_WIDTH)[0]
    band = None
    if std is not None:
        band = ax.fill_between(times, mean[:, i] - n_std * std[:, i], mean[:, i] + n_std * std[:, i],
                               color=_TAB10[0], alpha=0.2, lw=0)
    _label_prior(ax, i, times, mean, std, demo_arrays, n_std, (mean_line, demo_lines, band))
    ax.set_ylabel(label)


def _label_prior(ax: Any, i: int, times: np.ndarray, mean: np.ndarray, std: np.ndarray | None,
                 demo_arrays: list[tuple[np.ndarray, np.ndarray]], n_std: float, artists: tuple) -> None:
    """Legend labels for what can be seen: a band or demonstrations within the mean line's width
    are named in the mean's label instead ("covers ...")."""
    mean_line, demo_lines, band = artists
    covered = []
    deviation = max((float(np.nanmax(np.abs(dy[:, i] - np.interp(dt, times, mean[:, i])))) for dt, dy in demo_arrays),
                    default=math.nan)
    if demo_lines and marks.hidden_under_line(ax, deviation, _MEAN_WIDTH):
        covered.append("the demonstration" if len(demo_lines) == 1 else "the demonstrations")
    elif demo_lines:
        demo_lines[0].set_label("demonstrations" if len(demo_lines) > 1 else "demonstration")
    if band is not None and marks.hidden_under_line(ax, float(n_std * np.nanmax(std[:, i])), _MEAN_WIDTH):
        covered.append(f"its ±\u00a0{n_std:g}\u00a0std band")  # no line break inside "± 2 std"
    elif band is not None:
        band.set_label(f"prior ± {n_std:g} std")
    # wrapped: a legend entry as wide as one column of axes
    mean_line.set_label(textwrap.fill(f"prior mean (covers {' and '.join(covered)})", 26) if covered else "prior mean")


def _draw_corrected_columns(
    ax_c: Any,
    ax_p: Any,
    i: int,
    times: np.ndarray,
    mean: np.ndarray,
    sets: np.ndarray,
    corrected_std: np.ndarray | None,
    via_t: np.ndarray | None,
    via_y: np.ndarray | None,
    n_std: float,
    names: list[str],
) -> None:
    """Dimension ``i`` of the correction (with the via-point residuals) and of the corrected sets."""
    ax_c.axhline(0.0, color="0.5", lw=0.8)
    ax_p.plot(times, mean[:, i], color=_TAB10[0], lw=1.2, ls="--", label="prior mean")
    for b in range(sets.shape[0]):
        color = marks.set_color(b)
        ax_c.plot(times, sets[b, :, i] - mean[:, i], color=color, lw=1.5)
        ax_p.plot(times, sets[b, :, i], color=color, lw=1.8, label=names[b])
        if corrected_std is not None:
            ax_p.fill_between(times, sets[b, :, i] - n_std * corrected_std[b, :, i],
                              sets[b, :, i] + n_std * corrected_std[b, :, i], color=color, alpha=0.2, lw=0)
        if via_y is not None:
            keep = np.isfinite(via_y[b, :, i])
            tv, yv = via_t[b][keep], via_y[b, keep, i]
            residual = yv - np.interp(tv, times, mean[:, i])
            ax_c.scatter(tv, residual, color=color, edgecolor="k", zorder=3, s=30)
            ax_p.scatter(tv, yv, color=color, edgecolor="k", zorder=3, s=30,
                         label="via-points" if b == 0 else None)


def _groups(trajectories: Any, dim: int, name: str) -> list[tuple[str | None, np.ndarray]]:
    """Trajectories as (label, `(n, T, dim)`) groups: a mapping, a sequence of arrays, or one array."""
    if isinstance(trajectories, Mapping):
        items = list(trajectories.items())
    elif isinstance(trajectories, (list, tuple)) and trajectories and all(
        isinstance(x, (torch.Tensor, np.ndarray)) for x in trajectories
    ):
        items = [(None, x) for x in trajectories]
    else:
        items = [(None, trajectories)]
    out = []
    for k, (label, value) in enumerate(items):
        array = _numpy(value, f"{name}[{label if label is not None else k}]")
        if array.ndim < 2 or array.shape[-1] < dim:
            raise ValueError(f"{name} entries must have shape (*B, T, {dim}), got {array.shape}")
        out.append((None if label is None else str(label), array[..., :dim].reshape(-1, array.shape[-2], dim)))
    return out


def plot_trajectory_2d(
    trajectories: Any,
    via_points: Any = None,
    frames: Any = None,
    *,
    demos: Any = None,
    frame_size: float | None = None,
    unit: str | None = None,
    mark_ends: bool = True,
    title: str | None = None,
    path: str | Path | None = None,
):
    """A 2-D trajectory plot with demonstrations, via-points and U-shaped frames (the paper's
    scenarios: the endpoints are U-shaped frames, position + heading, that are moved).

    Args:
        trajectories: `(*B, T, 2)` array (one line per set), a sequence of such arrays, or a
            mapping label -> array (``{"prior": prior, "adapted": adapted}``); extra coordinates
            beyond 2 are ignored.
        via_points: `(M, 2)` or `(*B, M, 2)` positions (one scatter per set; NaN rows not drawn).
        frames: U-shaped frames, `(K, 3)` rows ``[x, y, heading]`` (radians), or a mapping with
            ``position`` `(K, 2)` and ``heading`` `(K,)` or ``direction`` `(K, 2)`; see :func:`u_frame`.
        demos: demonstrations, drawn in grey under the trajectories.
        frame_size: width of a U (default 8 % of the data's extent).
        unit: of the positions, on the axis labels (``"mm"``: ``x [mm]``).
        mark_ends: mark each trajectory's start (hollow square) and goal (hollow star).
        title: axes title.
        path: also write the figure there.

    Returns:
        The ``matplotlib.figure.Figure`` (one axes, equal aspect); its legend lists the drawn artists.

    Raises:
        ValueError: shapes that are not 2-D trajectories / via-points / frames.
    """
    groups, demo_arrays, vias, frame_pos, frame_heading = _check_trajectory_2d(trajectories, via_points, frames, demos)
    size = _frame_size(groups, demo_arrays, frame_pos, frame_size)
    fig = _figure((6.0, 5.5))
    ax = fig.add_subplot()
    _draw_lines_2d(ax, groups, demo_arrays)
    _draw_vias_and_frames_2d(ax, vias, frame_pos, frame_heading, size)
    if mark_ends:
        marks.mark_ends(ax, [paths[b] for _, paths in groups for b in range(paths.shape[0])])
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel(marks.axis_label("x", unit))
    ax.set_ylabel(marks.axis_label("y", unit))
    if title is not None:
        ax.set_title(title)
    marks.legend(ax, fontsize="small")
    if path is not None:
        save_figure(fig, path)
    return fig


def _check_trajectory_2d(trajectories: Any, via_points: Any, frames: Any, demos: Any):
    """Trajectory groups, 2-D demonstrations, via-points `(n_sets, M, 2)` and frames (or None)."""
    groups = _groups(trajectories, 2, "trajectories")
    demo_arrays = [(t, y[:, :2]) for t, y in _demo_arrays(demos)]
    for k, (_, y) in enumerate(demo_arrays):
        if y.shape[1] != 2:
            raise ValueError(f"demos[{k}] must have D >= 2 for a 2-D plot, got D = {y.shape[1]}")
    vias = None
    if via_points is not None:
        vias = _numpy(via_points, "via_points", allow_nan=True)
        if vias.ndim < 2 or vias.shape[-1] < 2:
            raise ValueError(f"via_points must have shape (*B, M, 2), got {vias.shape}")
        vias = vias[..., :2].reshape(-1, vias.shape[-2], 2)
    frame_pos = frame_heading = None
    if frames is not None:
        frame_pos, frame_heading = frames_of(frames)
    return groups, demo_arrays, vias, frame_pos, frame_heading


def _frame_size(groups, demo_arrays, frame_pos, frame_size: float | None) -> float:
    """``frame_size``, or 8 % of the extent of everything drawn."""
    everything = [a.reshape(-1, 2) for _, a in groups] + [y for _, y in demo_arrays]
    if frame_pos is not None:
        everything.append(frame_pos)
    stacked = np.concatenate(everything, axis=0)
    stacked = stacked[np.isfinite(stacked).all(-1)]
    extent = float(np.max(stacked.max(0) - stacked.min(0))) if stacked.size else 1.0
    size = frame_size if frame_size is not None else 0.08 * (extent if extent > 0 else 1.0)
    if not (math.isfinite(size) and size > 0):
        raise ValueError(f"frame_size must be a positive number, got {frame_size!r}")
    return size


def _draw_lines_2d(ax: Any, groups, demo_arrays) -> None:
    """Demonstrations in grey, then one coloured line per trajectory."""
    for k, (_, y) in enumerate(demo_arrays):
        label = None if k else ("demonstrations" if len(demo_arrays) > 1 else "demonstration")
        ax.plot(y[:, 0], y[:, 1], color=_DEMO_COLOR, lw=1.0, label=label)
    line_index = 0
    for g, (label, paths) in enumerate(groups):
        for b in range(paths.shape[0]):
            color = _TAB10[line_index % len(_TAB10)]
            line_index += 1
            name = label if label is not None else f"trajectory {g}"
            if paths.shape[0] > 1:
                name = f"{name} {b}"
            ax.plot(paths[b, :, 0], paths[b, :, 1], color=color, lw=1.8, label=name)


def _draw_vias_and_frames_2d(ax: Any, vias, frame_pos, frame_heading, size: float) -> None:
    if vias is not None:
        for b in range(vias.shape[0]):
            keep = np.isfinite(vias[b]).all(-1)
            ax.scatter(vias[b, keep, 0], vias[b, keep, 1], color="k" if vias.shape[0] == 1 else marks.set_color(b),
                       marker="o", s=36, zorder=4, edgecolor="k", label="via-points" if b == 0 else None)
    if frame_pos is not None:
        for k in range(frame_pos.shape[0]):
            corners = u_frame(frame_pos[k], float(frame_heading[k]), size)
            ax.plot(corners[:, 0], corners[:, 1], color="k", lw=2.2, solid_capstyle="round",
                    label="U-shaped frames" if k == 0 else None)


def plot_path_3d(
    position: Any,
    quaternion: Any = None,
    *,
    axes_every: int | None = None,
    axis_length: float | None = None,
    via_points: Any = None,
    labels: Sequence[str] | None = None,
    unit: str | None = "m",
    mark_ends: bool = True,
    title: str | None = None,
    path: str | Path | None = None,
):
    """3-D end-effector path(s) with orientation axes (x red, y green, z blue, keyed in the legend).

    Args:
        position: `(*B, T, 3)` positions (one line per set), in ``unit``.
        quaternion: `(*B, T, 4)` unit quaternions, xyzw: axes drawn every ``axes_every`` samples.
        axes_every: spacing of the drawn frames in samples (default about 10 per path).
        axis_length: length of an axis (default 8 % of the path's extent).
        via_points: `(M, 3)` positions drawn as black dots (NaN rows not drawn).
        labels: one legend label per set (default ``set 0``, ``set 1``, ... for several).
        unit: of the positions, on the axis labels (default ``"m"``: ``x [m]``; None: none).
        mark_ends: mark each path's start (hollow square) and goal (hollow star).
        title: axes title.
        path: also write the figure there.

    Returns:
        The ``matplotlib.figure.Figure`` (one 3-D axes, equal scaling); its legend lists the
        drawn artists, the orientation axes' colours among them.

    Raises:
        ValueError: shapes that do not agree, non-unit quaternions, ``axes_every < 1``.
    """
    paths, quats, every = _check_paths_3d(position, quaternion, axes_every, labels)
    vias = None
    if via_points is not None:
        vias = _numpy(via_points, "via_points", allow_nan=True).reshape(-1, 3)
        vias = vias[np.isfinite(vias).all(-1)]
    low, high, extent, length = _bounds_3d(paths, vias, axis_length)

    fig = _figure((6.0, 5.5))
    ax = fig.add_subplot(projection="3d")
    _draw_paths_3d(ax, paths, quats, every, length, labels)
    if vias is not None:
        ax.scatter(vias[:, 0], vias[:, 1], vias[:, 2], color="k", s=30, depthshade=False, label="via-points")
    if mark_ends:
        marks.mark_ends(ax, list(paths))
    marks.set_cube_limits(ax, low, high, 0.5 * max(extent, 1e-9) + (length if quats is not None else 0.0), unit)
    if title is not None:
        ax.set_title(title)
    marks.legend(ax, fontsize="small", loc="upper left")
    if path is not None:
        save_figure(fig, path)
    return fig


def _check_paths_3d(
    position: Any, quaternion: Any, axes_every: int | None, labels: Sequence[str] | None
) -> tuple[np.ndarray, np.ndarray | None, int]:
    """Paths `(n, T, 3)`, their quaternions `(n, T, 4)` (or None) and the frame spacing."""
    pos = _numpy(position, "position")
    if pos.ndim < 2 or pos.shape[-1] != 3:
        raise ValueError(f"position must have shape (*B, T, 3), got {pos.shape}")
    n_times = pos.shape[-2]
    paths = pos.reshape(-1, n_times, 3)
    quats = None
    if quaternion is not None:
        q = _numpy(quaternion, "quaternion")
        if q.shape != (*pos.shape[:-1], 4):
            raise ValueError(f"quaternion must have shape {(*pos.shape[:-1], 4)} (xyzw), got {q.shape}")
        quats = q.reshape(-1, n_times, 4)
    every = max(1, n_times // 10) if axes_every is None else int(axes_every)
    if every < 1:
        raise ValueError(f"axes_every must be >= 1, got {axes_every}")
    if labels is not None and len(labels) != paths.shape[0]:
        raise ValueError(f"labels has {len(labels)} entries but position has {paths.shape[0]} paths")
    return paths, quats, every


def _bounds_3d(
    paths: np.ndarray, vias: np.ndarray | None, axis_length: float | None
) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Bounding box ``low, high`` of paths and via-points, its extent, and the axis length."""
    low, high = paths.reshape(-1, 3).min(0), paths.reshape(-1, 3).max(0)
    if vias is not None and vias.size:
        low, high = np.minimum(low, vias.min(0)), np.maximum(high, vias.max(0))
    extent = float(np.max(high - low))
    length = axis_length if axis_length is not None else 0.08 * (extent if extent > 0 else 1.0)
    if not (math.isfinite(length) and length > 0):
        raise ValueError(f"axis_length must be a positive number, got {axis_length!r}")
    return low, high, extent, length


def _draw_paths_3d(
    ax: Any, paths: np.ndarray, quats: np.ndarray | None, every: int, length: float, labels: Sequence[str] | None
) -> None:
    """One line per path and, with quaternions, its orientation axes every ``every`` samples."""
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    from torchpwlfd.viz.rerun import axes_vectors

    for b in range(paths.shape[0]):
        label = labels[b] if labels is not None else (None if paths.shape[0] == 1 else f"set {b}")
        ax.plot(paths[b, :, 0], paths[b, :, 1], paths[b, :, 2], color=_TAB10[b % len(_TAB10)], lw=1.8, label=label)
        if quats is not None:
            origins = paths[b, ::every]
            vectors = axes_vectors(quats[b, ::every], length)
            for k in range(3):  # the colour key: the first path's axes carry the legend labels
                segments = np.stack([origins, origins + vectors[:, k]], axis=1)
                ax.add_collection3d(Line3DCollection(segments, colors=marks.AXIS_COLORS[k], linewidths=1.5,
                                                     label=marks.AXIS_LABELS[k] if b == 0 else None))


def _metric_value(row: Mapping[str, Any], key: str, index: int) -> float:
    value = row[key]
    if value is None:
        return math.nan
    try:
        return float(value)
    except (TypeError, ValueError):
        raise ValueError(f"rows[{index}][{key!r}] must be a number or None, got {value!r}") from None


def plot_method_comparison(
    rows: Sequence[Mapping[str, Any]],
    *,
    metrics: Sequence[str] = ("start_cos", "end_cos", "end_dist", "time_s"),
    table: bool = True,
    title: str | None = None,
    path: str | Path | None = None,
):
    """Comparison of methods across scenarios: grouped bars per metric and a table of means.

    Rows with the same method and scenario (several shapes, repeats) are averaged; the error bar
    is their standard deviation. ``None``/NaN values (a method that failed) are left out. Time is
    drawn on a log scale.

    Args:
        rows: dicts with keys ``method, scenario, shape, start_cos, end_cos, end_dist, extent,
            time_s`` (:data:`COMPARISON_KEYS`), as printed by ``torchpwlfd table1 --json``.
        metrics: which numeric keys get a bar axis, in order.
        table: add a table of the means (one row per method and scenario).
        title: figure title.
        path: also write the figure there.

    Returns:
        The ``matplotlib.figure.Figure``: ``len(metrics)`` bar axes (one ``BarContainer`` per
        method in each), then the table axes when ``table``.

    Raises:
        ValueError: no rows, a row missing a key, a non-numeric metric, an unknown metric.
    """
    rows, metrics = _check_comparison_rows(rows, metrics)
    methods = list(dict.fromkeys(str(r["method"]) for r in rows))
    scenarios = list(dict.fromkeys(str(r["scenario"]) for r in rows))
    values, shapes = _group_rows(rows)
    fig, grid = _comparison_figure(len(metrics), len(values), table)
    for j, metric in enumerate(metrics):
        _draw_metric_bars(fig.add_subplot(grid[0, j]), metric, methods, scenarios, values)
    handles, labels = fig.axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncols=min(len(methods), 6), fontsize="small")
    if table:
        _draw_means_table(fig.add_subplot(grid[1, :]), values, shapes)
    if title is not None:
        fig.suptitle(title)
    if path is not None:
        save_figure(fig, path)
    return fig


def _check_comparison_rows(
    rows: Sequence[Mapping[str, Any]], metrics: Sequence[str]
) -> tuple[list[Mapping[str, Any]], list[str]]:
    rows = list(rows)
    if not rows:
        raise ValueError("rows must hold at least one row")
    metrics = list(metrics)
    for metric in metrics:
        if metric not in COMPARISON_KEYS[3:]:
            raise ValueError(f"metrics entries must be among {COMPARISON_KEYS[3:]}, got {metric!r}")
    for index, row in enumerate(rows):
        if not isinstance(row, Mapping):
            raise TypeError(f"rows[{index}] must be a mapping, got {type(row).__name__}")
        missing = [k for k in COMPARISON_KEYS if k not in row]
        if missing:
            raise ValueError(f"rows[{index}] is missing the key(s) {missing}")
    return rows, metrics


def _group_rows(
    rows: list[Mapping[str, Any]],
) -> tuple[dict[tuple[str, str], dict[str, list[float]]], dict[tuple[str, str], list[str]]]:
    """Per (method, scenario): every numeric metric's values, and the shapes seen, in row order."""
    numeric = COMPARISON_KEYS[3:]
    values: dict[tuple[str, str], dict[str, list[float]]] = {}
    shapes: dict[tuple[str, str], list[str]] = {}
    for index, row in enumerate(rows):
        key = (str(row["method"]), str(row["scenario"]))
        bucket = values.setdefault(key, {m: [] for m in numeric})
        for metric in numeric:
            bucket[metric].append(_metric_value(row, metric, index))
        shapes.setdefault(key, [])
        if str(row["shape"]) not in shapes[key]:
            shapes[key].append(str(row["shape"]))
    return values, shapes


def _stat(
    values: dict[tuple[str, str], dict[str, list[float]]], method: str, scenario: str, metric: str
) -> tuple[float, float]:
    """Mean and standard deviation of the finite values (NaN, 0 when there are none)."""
    data = np.array(values.get((method, scenario), {}).get(metric, []), dtype=float)
    data = data[np.isfinite(data)]
    if data.size == 0:
        return math.nan, 0.0
    return float(data.mean()), float(data.std()) if data.size > 1 else 0.0


def _comparison_figure(n_metrics: int, n_table_rows: int, table: bool):
    """The figure and its grid: a row of bar axes, and a row for the table when ``table``."""
    table_height = 0.28 * (n_table_rows + 1) + 0.4 if table else 0.0
    fig = _figure((max(8.0, 3.2 * n_metrics), 3.4 + table_height))
    if table:
        grid = fig.add_gridspec(2, n_metrics, height_ratios=[3.4, table_height])
    else:
        grid = fig.add_gridspec(1, n_metrics)
    return fig, grid


def _draw_metric_bars(
    ax: Any,
    metric: str,
    methods: list[str],
    scenarios: list[str],
    values: dict[tuple[str, str], dict[str, list[float]]],
) -> None:
    """One metric: a group of bars per scenario, one bar per method."""
    x = np.arange(len(scenarios))
    width = 0.8 / len(methods)
    for i, method in enumerate(methods):
        stats = [_stat(values, method, s, metric) for s in scenarios]
        means = np.array([s[0] for s in stats])
        errors = np.array([s[1] for s in stats])
        ax.bar(x + (i - (len(methods) - 1) / 2) * width, means, width,
               yerr=errors if errors.any() else None, color=_TAB10[i % len(_TAB10)], label=method,
               capsize=2)
    if metric == "time_s":
        positive = [v for bucket in values.values() for v in bucket["time_s"] if math.isfinite(v) and v > 0]
        if positive:
            ax.set_yscale("log")
    ax.set_xticks(x, scenarios, rotation=20, ha="right", fontsize="small")
    ax.set_title(_METRIC_TITLES.get(metric, metric), fontsize="medium")
    if metric in ("start_cos", "end_cos"):
        ax.axhline(1.0, color="0.5", lw=0.8, ls=":")


def _draw_means_table(
    ax: Any, values: dict[tuple[str, str], dict[str, list[float]]], shapes: dict[tuple[str, str], list[str]]
) -> None:
    ax.axis("off")
    numeric = COMPARISON_KEYS[3:]
    header = ["method", "scenario", "shape", *numeric]
    cells = []
    for (method, scenario), _ in values.items():
        cells.append([method, scenario, ", ".join(shapes[(method, scenario)]),
                      *(_format(_stat(values, method, scenario, m)[0], m) for m in numeric)])
    tab = ax.table(cellText=cells, colLabels=header, loc="center", cellLoc="center")
    tab.auto_set_font_size(False)
    tab.set_fontsize(8)


def _format(value: float, metric: str) -> str:
    if not math.isfinite(value):
        return "-"
    return f"{value:.3g}" if metric == "extent" else f"{value:.4f}"
