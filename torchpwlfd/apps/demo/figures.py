"""The figures of ``torchpwlfd demo`` (:mod:`torchpwlfd.apps.demo`): the LASA part's four and the
robot part's two, saved as PNG under the output folder.

Every figure of a run names the via-point sets alike: by the scenario names of
:data:`torchpwlfd.apps.demo.LASA_SCENARIOS` (the paper's Table I scenarios) and of the robot's
scenarios (:data:`torchpwlfd.apps.demo.IIWA_SCENARIOS`, ...), in the 2-D / 3-D plots and in the
per-dimension plots; the learned motion is the ``prior mean`` in each. Positions carry their
units (mm for LASA, m for the robots), every trajectory its start and goal marker.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Sequence

import torch

from torchpwlfd.viz import marks

__all__ = ["lasa_figures", "robot_figures"]

#: the figures' resolution (dots per inch): the README shows them at about 650 px wide
_DPI = 110


def _save(out: Path, files: dict[str, str], figures: dict[str, Any]) -> None:
    from torchpwlfd.viz import plots

    for name, fig in figures.items():
        plots.save_figure(fig, out / f"{name}.png", dpi=_DPI)
        files[name] = f"{name}.png"


def _u_frames(y_via: torch.Tensor, d_via: torch.Tensor) -> list[list[float]]:
    """Rows ``[x, y, heading]`` of each set's start and end frame: the start U opens along the
    heading, the end U against the exit direction."""
    frames = []
    for b in range(y_via.shape[0]):
        frames.append([*y_via[b, 0].tolist(), math.atan2(d_via[b, 0, 1], d_via[b, 0, 0])])
        frames.append([*y_via[b, 1].tolist(), math.atan2(-d_via[b, 1, 1], -d_via[b, 1, 0])])
    return frames


def lasa_figures(out: Path, files: dict[str, str], run: Any, names: Sequence[str], *, shape: str, aligned: Any,
                 mean_one: torch.Tensor, kernels: tuple[str, str], n_samples: int) -> None:
    """``demo_lasa``, ``demo_lasa_learning``, ``demo_lasa_dimensions``, ``demo_lasa_samples``.

    Args:
        out, files: the output folder and the demo's ``{name: file}`` list (extended).
        run: the LASA adaptation (``t``, ``mean``, ``var``, ``t_via``, ``y_via`` `(B, 2, 2)` mm,
            ``d_via``, ``adapted`` `(B, T, 2)`, ``samples``, ``sample_set``).
        names: the `B` scenario names.
        shape, aligned, mean_one, kernels, n_samples: the LASA shape, its aligned demonstrations,
            the mean learned from one demonstration on ``run.t``, the two kernels chosen, the
            number of sample paths.
    """
    from torchpwlfd.viz import plots

    t, mean, adapted, y_via, sample_set = run.t, run.mean, run.adapted, run.y_via, run.sample_set
    frames = _u_frames(y_via, run.d_via)
    samples_fig = plots.plot_trajectory_2d(
        {"sample paths": run.samples, names[sample_set]: adapted[sample_set]}, via_points=y_via[sample_set],
        frames=frames[2 * sample_set: 2 * sample_set + 2], unit="mm",
        title=f"{n_samples} adapted sample paths ({names[sample_set]})")
    _samples_in_their_set_colour(samples_fig, n_samples, sample_set)
    # the mean of all demonstrations is the "prior mean" of the other figures: blue there and here;
    # the one-demonstration mean in a colour no via-point set has
    learning = plots.plot_trajectory_2d(
        {f"prior mean, {len(aligned)} aligned demonstrations": mean, "prior mean, one demonstration": mean_one},
        demos=aligned, unit="mm", title=f"LASA {shape}: learned means (kernels {kernels[1]} / {kernels[0]})")  # the legend's order
    _recolour(learning, {"prior mean, one demonstration": marks.TAB10[1 + len(names)]})
    _save(out, files, {
        "demo_lasa_learning": learning,
        "demo_lasa_dimensions": plots.plot_dimensions(
            t, mean, run.var, adapted, run.t_via, y_via, demos=aligned, dim_names=["x [mm]", "y [mm]"],
            set_names=list(names)),
        "demo_lasa": plots.plot_trajectory_2d(
            {"prior mean": mean, **{name: adapted[b] for b, name in enumerate(names)}}, via_points=y_via,
            frames=frames, demos=aligned[:1], unit="mm",
            title=f"LASA {shape}: {len(names)} via-point sets with headings, one batched update"),
        "demo_lasa_samples": samples_fig,
    })


def _recolour(fig: Any, colours: dict[str, str]) -> None:
    """The lines labelled as the keys in the given colours, the legend drawn again to match."""
    ax = fig.axes[0]
    for line in ax.lines:
        if line.get_label() in colours:
            line.set_color(colours[line.get_label()])
    marks.legend(ax, fontsize="small")


def _samples_in_their_set_colour(fig: Any, n_paths: int, index: int) -> None:
    """Sample paths drawn thin and faint in the colour of their set (as its mean, and as the set
    in the other figures), with one legend entry for all of them."""
    ax = fig.axes[0]
    for k, line in enumerate(ax.lines[:n_paths]):
        line.set_linewidth(1.0)
        line.set_alpha(0.6)
        line.set_label("sample paths" if k == 0 else "_nolegend_")
        line.set_color(marks.set_color(index))
    ax.lines[n_paths].set_color(marks.set_color(index))
    marks.legend(ax, fontsize="small")


def robot_figures(out: Path, files: dict[str, str], robot: str, demo: Any, pose_model: Any, adapted: dict[str, Any],
                  names: Sequence[str], n_grid: int) -> None:
    """``demo_{robot}`` (3-D tool paths with orientation axes) and ``demo_{robot}_dimensions``.

    Args:
        out, files: the output folder and the demo's ``{name: file}`` list (extended).
        robot: the robot's name (in the file names and the title).
        demo: the pose demonstration (``t``, ``position`` m).
        pose_model: the fitted :class:`~torchpwlfd.PoseMovementPrimitive`.
        adapted: the adaptation (``t``, ``vias``, ``p`` `(B, T, 3)` m, ``q`` `(B, T, 4)` xyzw).
        names: the `B` scenario names.
        n_grid: points of ``adapted["t"]`` (the orientation axes are drawn at about six of them).
    """
    from torchpwlfd.viz import plots

    t, vias = adapted["t"], adapted["vias"]
    prior_p, prior_q = pose_model.predict(t)
    prior_var, _ = pose_model.predict_variance(t)
    paths = plots.plot_path_3d(
        torch.cat([prior_p[None], adapted["p"]]), torch.cat([prior_q[None], adapted["q"]]),
        via_points=vias.position, labels=["prior mean", *names], axes_every=max(1, n_grid // 6), unit="m",
        title=f"{robot}: learned and adapted tool poses")
    paths.axes[0].view_init(elev=20, azim=-30)
    _save(out, files, {
        f"demo_{robot}": paths,
        f"demo_{robot}_dimensions": plots.plot_dimensions(
            t, prior_p, prior_var, adapted["p"], vias.t, vias.position, demos=[(demo.t, demo.position)],
            dim_names=["x [m]", "y [m]", "z [m]"], set_names=list(names)),
    })
