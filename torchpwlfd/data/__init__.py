"""Demonstrations, loaders (LASA, pose CSV), resampling and DTW alignment onto a common clock.

The loaders and the alignment are imported on first use, so ``import torchpwlfd`` stays light
(alignment needs tslearn, which compiles with numba).
"""

from __future__ import annotations

import importlib
from typing import Any

from torchpwlfd.data.demonstration import Demonstration, PoseDemonstration

_LAZY = {
    "lasa_shapes": "loaders",
    "load_lasa": "loaders",
    "load_pose_csv": "loaders",
    "save_pose_csv": "loaders",
    "align": "align",
    "resample": "align",
    "resample_pose": "align",
}

__all__ = ["Demonstration", "PoseDemonstration", *_LAZY]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(f"torchpwlfd.data.{_LAZY[name]}"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'torchpwlfd.data' has no attribute {name!r}")
