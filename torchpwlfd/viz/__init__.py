"""Visualisation: Rerun recordings and matplotlib figures of a torchpwlfd session.

- :mod:`torchpwlfd.viz.rerun`: :class:`~torchpwlfd.viz.rerun.Recording` logs demonstrations, the
  learned mean and variance, via-points with their axes, prior / adapted trajectories, sample
  paths, joint targets and the simulated end-effector path on a ``time`` timeline, with a
  blueprint, to a ``.rrd`` file; :func:`~torchpwlfd.viz.rerun.read_rrd` indexes one.
- :mod:`torchpwlfd.viz.plots`: the paper's figures as ``matplotlib.figure.Figure`` objects
  (no pyplot state, Agg-safe); :mod:`torchpwlfd.viz.marks` what they mark (start, goal, the
  orientation axes' colours, units) and their legends, built from the artists drawn.

Neither rerun nor matplotlib is imported by ``import torchpwlfd.viz``: the sub-modules and the
names below load on first access.
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY_NAMES = {
    "Recording": "rerun",
    "read_rrd": "rerun",
    "plot_dimensions": "plots",
    "plot_trajectory_2d": "plots",
    "plot_path_3d": "plots",
    "plot_method_comparison": "plots",
    "save_figure": "plots",
}
_LAZY_SUBMODULES = ("rerun", "plots")

__all__ = [*_LAZY_SUBMODULES, *_LAZY_NAMES]


def __getattr__(name: str) -> Any:
    if name in _LAZY_SUBMODULES:
        module = importlib.import_module(f"torchpwlfd.viz.{name}")
        globals()[name] = module
        return module
    if name in _LAZY_NAMES:
        value = getattr(importlib.import_module(f"torchpwlfd.viz.{_LAZY_NAMES[name]}"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'torchpwlfd.viz' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
