"""What the figures of :mod:`torchpwlfd.viz.plots` mark and how they say it: start and goal
markers, the orientation axes' colour key, units on the axes, and legends built from the drawn
artists only.

A legend lists an artist when its label does not start with ``_`` and it is visible; an artist
that is drawn but cannot be seen (a variance band narrower than the mean line over it, a
demonstration the mean covers) gets a ``_`` label and the line over it says so in its own label
(:func:`hidden_under_line`), so the legend never lists what the reader cannot find.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

__all__ = ["TAB10", "set_color", "AXIS_COLORS", "AXIS_LABELS", "START_LABEL", "GOAL_LABEL", "mark_ends", "legend", "hidden_under_line",
           "axis_label", "set_cube_limits"]

#: matplotlib's default cycle (tab10): the prior blue, via-point sets from orange on (:func:`set_color`)
TAB10 = (
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd",
    "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf",
)
#: Orientation axes x, y, z: red, green, blue (as in the Rerun recordings), and their legend labels.
AXIS_COLORS = ("#e62828", "#28c828", "#285ae6")
AXIS_LABELS = ("frame x axis", "frame y axis", "frame z axis")
START_LABEL = "start"
GOAL_LABEL = "goal"


def set_color(index: int) -> str:
    """Colour of via-point set ``index`` (orange, green, red, ...), the same in every figure."""
    return TAB10[(1 + index) % len(TAB10)]


def axis_label(name: str, unit: str | None) -> str:
    """``"x [m]"`` for ``("x", "m")``; the bare name without a unit."""
    return name if not unit else f"{name} [{unit}]"


def _ends(paths: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """First and last finite point `(n, D)` of each path `(T, D)` (paths without one are left out)."""
    starts, goals = [], []
    for path in paths:
        finite = np.flatnonzero(np.isfinite(path).all(-1))
        if finite.size:
            starts.append(path[finite[0]])
            goals.append(path[finite[-1]])
    d = paths[0].shape[-1] if len(paths) else 2
    return np.reshape(starts, (-1, d)), np.reshape(goals, (-1, d))


def mark_ends(ax: Any, paths: Sequence[np.ndarray]) -> None:
    """A hollow square on each path's start and a hollow star on its goal, one legend entry each.

    Hollow (black edges, no face) so that a via-point drawn at the same place stays visible
    inside; drawn for 2-D axes (paths `(T, 2)`) and 3-D axes (paths `(T, 3)`).
    """
    starts, goals = _ends(paths)
    if not starts.shape[0]:
        return
    three_d = starts.shape[1] == 3
    for points, marker, size, label in ((starts, "s", 90, START_LABEL), (goals, "*", 220, GOAL_LABEL)):
        coordinates = [points[:, k] for k in range(points.shape[1])]
        extra = {"depthshade": False} if three_d else {}
        ax.scatter(*coordinates, marker=marker, s=size, facecolors="none", edgecolors="k", linewidths=1.3,
                   zorder=5, label=label, **extra)


def _kind(handle: Any) -> int:
    """Legend order: lines (paths), then bands and line collections (orientation axes), then markers."""
    from matplotlib.collections import PathCollection
    from matplotlib.lines import Line2D

    if isinstance(handle, Line2D):
        return 0
    return 2 if isinstance(handle, PathCollection) else 1


def legend(ax: Any, **options: Any) -> Any:
    """The legend of ``ax`` from its visible, labelled artists (None when there is none): paths
    first, then bands and orientation axes, then markers, each in the order drawn.

    Labels that repeat (the same name drawn in several pieces) are listed once.
    """
    handles, labels = ax.get_legend_handles_labels()
    seen: dict[str, Any] = {}
    for handle, label in zip(handles, labels):
        if handle.get_visible() and label not in seen:
            seen[label] = handle
    if not seen:
        return None
    order = sorted(seen, key=lambda label: _kind(seen[label]))  # stable: the drawing order within a kind
    return ax.legend([seen[label] for label in order], order, **options)


def hidden_under_line(ax: Any, deviation: float, line_width_pt: float) -> bool:
    """Whether a vertical ``deviation`` (data units) from a line lies within that line's width.

    The width in data units is ``line_width_pt`` over the axes' height in points times its
    y range, with the height from the axes' position before the layout shrinks it (so a little
    small: a deviation near the line's width counts as visible).
    """
    low, high = ax.get_ylim()
    height_pt = ax.get_position().height * ax.figure.get_figheight() * 72.0
    if not (math.isfinite(deviation) and height_pt > 0):
        return False
    return deviation < line_width_pt * (high - low) / height_pt


def set_cube_limits(ax: Any, low: np.ndarray, high: np.ndarray, pad: float, unit: str | None) -> None:
    """Equal scaling on 3-D axes: a cube of half-side ``pad`` around the box centre, axes
    labelled with ``unit``."""
    center = (low + high) / 2
    ax.set_xlim(center[0] - pad, center[0] + pad)
    ax.set_ylim(center[1] - pad, center[1] + pad)
    ax.set_zlim(center[2] - pad, center[2] + pad)
    ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel(axis_label("x", unit))
    ax.set_ylabel(axis_label("y", unit))
    ax.set_zlabel(axis_label("z", unit))
