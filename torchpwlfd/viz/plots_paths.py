"""Figures of paths in space: a 2-D trajectory plot with via-points and U-shaped frames
(:func:`plot_trajectory_2d`) and 3-D end-effector paths with orientation axes (:func:`plot_path_3d`).
What each holds is listed in :mod:`torchpwlfd.viz.plots`."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import torch

from torchpwlfd.viz import marks
from torchpwlfd.viz._arrays import numpy_of as _numpy
from torchpwlfd.viz.plots_common import DEMO_COLOR, TAB10, new_figure, save_figure
from torchpwlfd.viz.plots_common import demo_arrays as _demo_arrays
from torchpwlfd.viz.u_frames import frames_of, u_frame

__all__ = ["plot_trajectory_2d", "plot_path_3d"]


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
    fig = new_figure((6.0, 5.5))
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
        ax.plot(y[:, 0], y[:, 1], color=DEMO_COLOR, lw=1.0, label=label)
    line_index = 0
    for g, (label, paths) in enumerate(groups):
        for b in range(paths.shape[0]):
            color = TAB10[line_index % len(TAB10)]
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

    fig = new_figure((6.0, 5.5))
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
        ax.plot(paths[b, :, 0], paths[b, :, 1], paths[b, :, 2], color=TAB10[b % len(TAB10)], lw=1.8, label=label)
        if quats is not None:
            origins = paths[b, ::every]
            vectors = axes_vectors(quats[b, ::every], length)
            for k in range(3):  # the colour key: the first path's axes carry the legend labels
                segments = np.stack([origins, origins + vectors[:, k]], axis=1)
                ax.add_collection3d(Line3DCollection(segments, colors=marks.AXIS_COLORS[k], linewidths=1.5,
                                                     label=marks.AXIS_LABELS[k] if b == 0 else None))
