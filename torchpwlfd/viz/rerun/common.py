"""What every part of a :class:`~torchpwlfd.viz.rerun.Recording` shares and that holds no state:
the colours, entity-name checks, checked times, batch suffixes and orientation axes as arrows."""

from __future__ import annotations

import re
from types import MappingProxyType
from typing import Any

import numpy as np
import torch

from torchpwlfd._validation import as_float_tensor, check_times, check_unit_quaternion

__all__ = [
    "PALETTE", "DEMO_COLOR", "AXIS_COLORS", "DEFAULT_COLOR_INDEX",
    "check_name", "check_step", "grid_times", "set_suffixes", "set_color", "axes_vectors",
]

_NAME = re.compile(r"^[A-Za-z0-9_.\-]+$")

# tab10, the matplotlib default cycle, so figures and recordings use the same colours.
PALETTE = (
    (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
    (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207),
)
DEMO_COLOR = (150, 150, 150)
AXIS_COLORS = ((230, 40, 40), (40, 200, 40), (40, 90, 230))
# palette index of the names a session uses (read-only); any other name gets the next free colour
DEFAULT_COLOR_INDEX = MappingProxyType({"prior": 0, "mean": 0, "adapted": 1, "samples": 1, "simulated": 2, "new": 3})


def check_name(name: str, what: str = "name", *, allow_slash: bool = False) -> str:
    """``name`` if it is a valid entity-path part (or, with ``allow_slash``, path), else an error."""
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


def check_step(step: int | None) -> int | None:
    """A tick of the ``step`` timeline: ``None`` or an int >= 0."""
    if step is None:
        return None
    if isinstance(step, bool) or not isinstance(step, (int, np.integer)):
        raise TypeError(f"step must be an int, got {type(step).__name__}")
    if step < 0:
        raise ValueError(f"step must be >= 0, got {step}")
    return int(step)


def grid_times(t: Any, name: str, length: int | None = None) -> np.ndarray:
    """Checked times `(T,)` in seconds as float64 numpy (a bare number is one time)."""
    t_tensor = as_float_tensor(t, name)
    if t_tensor.dim() == 0:
        t_tensor = t_tensor.reshape(1)
    check_times(t_tensor, name)
    if length is not None and t_tensor.shape[0] != length:
        raise ValueError(f"{name} has {t_tensor.shape[0]} times but the values have T = {length}")
    return t_tensor.detach().cpu().to(torch.float64).numpy()


def set_suffixes(batch_shape: tuple[int, ...]) -> list[str]:
    """Entity-path suffixes of the sets of a batch: ``[""]`` unbatched, ``["/0", "/1", ...]`` batched."""
    if len(batch_shape) == 0:
        return [""]
    return [f"/{b}" for b in range(int(np.prod(batch_shape)))]


def set_color(base: tuple[int, ...], index: int, *, batched: bool) -> tuple[int, ...]:
    """Colour of set ``index`` of a batch: the palette cycled from ``base``, so sets differ."""
    if not batched or base not in PALETTE:
        return base
    return PALETTE[(PALETTE.index(base) + index) % len(PALETTE)]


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
