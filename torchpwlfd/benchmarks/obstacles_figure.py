"""The README's 2-D obstacle figure (``assets/obstacles_2d.png``), drawn from a scene that
:func:`torchpwlfd.benchmarks.obstacles.save_figure` computes: the discs with their clearance, the
learned motion, the plain adaptation through the discs and the obstacle-aware one around them,
its start and goal marked, positions in mm, a legend of what is drawn (matplotlib's ``Figure``,
no pyplot state)."""

from __future__ import annotations

from typing import Any, Sequence

import torch

__all__ = ["scene_figure"]


def scene_figure(paths: Sequence[torch.Tensor], vias: torch.Tensor, obstacles: Sequence[Any], clearance: float,
                 report: Any, shape: str) -> Any:
    """The scene's ``matplotlib.figure.Figure``.

    Args:
        paths: `(T, 2)` mm each: the learned motion (prior), the plain adaptation, ours.
        vias: `(M, 2)` mm the via-points (start and goal).
        obstacles: 2-D :class:`~torchpwlfd.obstacles.Sphere` discs.
        clearance: mm, drawn dotted around each disc.
        report: the obstacle-aware adaptation's :class:`~torchpwlfd.obstacles.ObstacleReport`.
        shape: the LASA shape (in the title).

    Returns:
        The Figure (one axes, equal aspect).
    """
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle

    from torchpwlfd.viz import marks

    fig = Figure(figsize=(6, 5.5), dpi=120, layout="constrained")
    ax = fig.add_subplot()
    for k, o in enumerate(obstacles):
        c, r = o.center.tolist(), float(o.radius)
        ax.add_patch(Circle(c, r, color="tab:gray", alpha=0.45, lw=0, label="obstacles" if k == 0 else None))
        ax.add_patch(Circle(c, r + clearance, fill=False, ls=":", color="tab:gray", lw=0.8,
                            label=f"clearance {clearance:.2f} mm" if k == 0 else None))
    prior, plain, ours = (p.detach().cpu().double().numpy() for p in paths)
    ax.plot(*prior.T, "k--", lw=1.2, label="prior mean (learned motion)")
    ax.plot(*plain.T, color="tab:red", lw=1.6, label="plain adaptation (collides)")
    ax.plot(*ours.T, color="tab:blue", lw=2.0, label="obstacle-aware adaptation")
    ax.scatter(*vias.detach().cpu().double().numpy().T, color="tab:green", s=40, zorder=4, label="via-points")
    marks.mark_ends(ax, [ours])
    ax.set_aspect("equal")
    ax.set_xlabel(marks.axis_label("x", "mm"))
    ax.set_ylabel(marks.axis_label("y", "mm"))
    ax.set_title(f"LASA {shape}: {len(obstacles)} obstacles, clearance {clearance:.2f} mm\n"
                 f"{int(report.iterations)} iterations, min clearance {float(report.min_clearance):.2f} mm", fontsize=9)
    marks.legend(ax, loc="upper left", fontsize=7, framealpha=0.85)
    return fig
