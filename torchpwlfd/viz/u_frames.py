"""U-shaped frames of the 2-D figures (the paper's scenarios: a start or end frame, position and
heading, that is moved): their corners and how a caller passes them. numpy only."""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from torchpwlfd.viz._arrays import numpy_of as _numpy

__all__ = ["u_frame", "frames_of"]


def u_frame(position: Any, heading: float, size: float, depth: float | None = None) -> np.ndarray:
    """Corners of a U-shaped frame: its closed base centred at ``position``, arms along ``heading``.

    The U opens towards ``heading``: a trajectory leaving a start frame, or entering an end frame
    (then pass the heading the opening faces), goes through the opening.

    Args:
        position: `(2,)` centre of the base.
        heading: direction the U opens to, radians from the x axis (counter-clockwise).
        size: width of the U (units of the positions).
        depth: length of the arms (default ``0.7 * size``).

    Returns:
        `(4, 2)` polyline: arm tip, base corner, base corner, arm tip.
    """
    p = _numpy(position, "position").reshape(2)
    depth = 0.7 * size if depth is None else depth
    u = np.array([math.cos(heading), math.sin(heading)])
    n = np.array([-u[1], u[0]])
    half = 0.5 * size
    return np.stack([p + half * n + depth * u, p + half * n, p - half * n, p - half * n + depth * u])


def frames_of(frames: Any) -> tuple[np.ndarray, np.ndarray]:
    """``frames`` -> positions `(K, 2)`, headings `(K,)` radians."""
    if isinstance(frames, Mapping):
        if "position" not in frames or not ({"heading", "direction"} & set(frames)):
            raise ValueError("frames as a mapping needs 'position' and 'heading' (radians) or 'direction'")
        pos = _numpy(frames["position"], "frames['position']").reshape(-1, 2)
        if "heading" in frames:
            heading = _numpy(frames["heading"], "frames['heading']").reshape(-1)
        else:
            direction = _numpy(frames["direction"], "frames['direction']").reshape(-1, 2)
            heading = np.arctan2(direction[:, 1], direction[:, 0])
    else:
        rows = _numpy(frames, "frames")
        if rows.ndim == 1:
            rows = rows[None]
        if rows.ndim != 2 or rows.shape[1] != 3:
            raise ValueError(f"frames must have shape (K, 3) rows [x, y, heading], got {rows.shape}")
        pos, heading = rows[:, :2], rows[:, 2]
    if pos.shape[0] != heading.shape[0]:
        raise ValueError(f"frames have {pos.shape[0]} positions but {heading.shape[0]} headings")
    return pos, heading
