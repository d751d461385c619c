"""What the figures of :mod:`torchpwlfd.viz.plots` share: a pyplot-free ``Figure``, demonstrations
as arrays, the demonstration colour, and :func:`save_figure`."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from torchpwlfd.viz import marks
from torchpwlfd.viz._arrays import numpy_of as _numpy

__all__ = ["new_figure", "demo_arrays", "save_figure", "TAB10", "DEMO_COLOR"]

# the logger save_figure has always logged to (torchpwlfd.viz.plots, where it is documented)
logger = logging.getLogger("torchpwlfd.viz.plots")

TAB10 = marks.TAB10
DEMO_COLOR = "#969696"


def new_figure(figsize: tuple[float, float]):
    """A ``matplotlib.figure.Figure`` with constrained layout, built without pyplot (no global state)."""
    from matplotlib.figure import Figure

    return Figure(figsize=figsize, layout="constrained")


def demo_arrays(demos: Any) -> list[tuple[np.ndarray, np.ndarray]]:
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
