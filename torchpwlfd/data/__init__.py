"""Demonstrations, loaders (LASA, pose and joint CSV, ROS bags), export for a robot, resampling
and DTW alignment onto a common clock.

The loaders are imported on first use (``rosbags`` only inside the bag functions); ``dir()``
lists them all, so tab completion finds them before they are loaded. DTW is our exact numpy implementation (tslearn's is the
optional ``backend="tslearn"``, imported only then).
"""

from __future__ import annotations

import importlib
from typing import Any

from torchpwlfd.data.demonstration import Demonstration, PoseDemonstration

# imported eagerly (numpy and torch only) so the function ``align`` is never shadowed by the
# sub-module of the same name once something imports ``torchpwlfd.data.align`` directly
from torchpwlfd.data.align import align, resample, resample_pose

_LAZY = {
    "lasa_shapes": "loaders",
    "load_lasa": "loaders",
    "load_pose_csv": "pose_csv",
    "save_pose_csv": "pose_csv",
    "load_joint_csv": "joint_csv",
    "load_rosbag": "rosbag",
    "save_joint_csv": "export",
    "save_joint_trajectory_bag": "export",
}

__all__ = ["Demonstration", "PoseDemonstration", "align", "resample", "resample_pose", *_LAZY]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(f"torchpwlfd.data.{_LAZY[name]}"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'torchpwlfd.data' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
