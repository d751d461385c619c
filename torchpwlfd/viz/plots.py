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

:func:`plot_dimensions` lives here; the path figures in :mod:`torchpwlfd.viz.plots_paths`, the
comparison in :mod:`torchpwlfd.viz.plots_comparison`, what they share (:func:`save_figure`) in
:mod:`torchpwlfd.viz.plots_common`; every name is importable from here.
"""

from __future__ import annotations

import math
import textwrap
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from torchpwlfd.viz import marks
from torchpwlfd.viz._arrays import numpy_of as _numpy
from torchpwlfd.viz.plots_common import DEMO_COLOR, TAB10, new_figure, save_figure
from torchpwlfd.viz.plots_common import demo_arrays as _demo_arrays
from torchpwlfd.viz.plots_comparison import COMPARISON_KEYS, plot_method_comparison
from torchpwlfd.viz.plots_paths import plot_path_3d, plot_trajectory_2d
from torchpwlfd.viz.u_frames import u_frame

__all__ = [
    "plot_dimensions",
    "plot_trajectory_2d",
    "plot_path_3d",
    "plot_method_comparison",
    "save_figure",
    "u_frame",
    "COMPARISON_KEYS",
]

MEAN_WIDTH = 1.8  # pt, the learned mean's line (a band or demonstration within it cannot be seen)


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
    fig = new_figure((4.0 * n_cols, 2.2 * d + 0.6))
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
    demo_lines = [ax.plot(dt, dy[:, i], color=DEMO_COLOR, lw=0.8)[0] for dt, dy in demo_arrays]
    mean_line = ax.plot(times, mean[:, i], color=TAB10[0], lw=MEAN_WIDTH)[0]
    band = None
    if std is not None:
        band = ax.fill_between(times, mean[:, i] - n_std * std[:, i], mean[:, i] + n_std * std[:, i],
                               color=TAB10[0], alpha=0.2, lw=0)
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
    if demo_lines and marks.hidden_under_line(ax, deviation, MEAN_WIDTH):
        covered.append("the demonstration" if len(demo_lines) == 1 else "the demonstrations")
    elif demo_lines:
        demo_lines[0].set_label("demonstrations" if len(demo_lines) > 1 else "demonstration")
    if band is not None and marks.hidden_under_line(ax, float(n_std * np.nanmax(std[:, i])), MEAN_WIDTH):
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
    ax_p.plot(times, mean[:, i], color=TAB10[0], lw=1.2, ls="--", label="prior mean")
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
