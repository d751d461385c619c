"""torchpwlfd: learning from demonstration with Gaussian processes and pathwise adaptation.

A movement primitive is learned from one or a few demonstrations (one exact GPyTorch GP per
output dimension) and re-targeted zero-shot to new via-points by pathwise (Matheron)
conditioning. Shapes follow one grammar everywhere: `(*B, T, D)` for adapted trajectories,
`(S, *B, T, D)` for adapted sample paths. Quaternions are xyzw.

Heavy optional parts (``robots``, ``sim``, ``perception``, ``viz``, ``baselines``,
``benchmarks``, ``online``, ``obstacles``) are sub-modules loaded on first attribute access, so
``import torchpwlfd`` stays light.
"""

from __future__ import annotations

import importlib
from typing import Any

from torchpwlfd._version import __version__
from torchpwlfd.data import Demonstration, PoseDemonstration
from torchpwlfd.viapoints import ViaPoints

# Public names whose modules pull in GPyTorch are resolved on first access.
_LAZY_NAMES = {
    "GPMovementPrimitive": "primitives.position",
    "AdaptedPrimitive": "pathwise",
    "Adapter": "pathwise",
    "pathwise_update": "pathwise",
    "PoseMovementPrimitive": "primitives.pose",
    "PoseViaPoints": "primitives.pose",
    "AdaptedPosePrimitive": "primitives.pose",
    "JointMovementPrimitive": "primitives.joint",
    "AdaptedJointPrimitive": "primitives.joint",
    "latency_single_thread": "_threads",
}

_LAZY_SUBMODULES = (
    "data",
    "noise",
    "kernels",
    "orientation",
    "robots",
    "sim",
    "perception",
    "online",
    "viz",
    "baselines",
    "benchmarks",
    "metrics",
    "obstacles",
    "primitives",
)

__all__ = [
    "__version__",
    "Demonstration",
    "PoseDemonstration",
    "ViaPoints",
    "PoseViaPoints",
    "GPMovementPrimitive",
    "PoseMovementPrimitive",
    "AdaptedPrimitive",
    "AdaptedPosePrimitive",
    "JointMovementPrimitive",
    "AdaptedJointPrimitive",
    "Adapter",
    "pathwise_update",
    "latency_single_thread",
    *_LAZY_SUBMODULES,
]


def __getattr__(name: str) -> Any:
    if name in _LAZY_NAMES:
        value = getattr(importlib.import_module(f"torchpwlfd.{_LAZY_NAMES[name]}"), name)
        globals()[name] = value
        return value
    if name in _LAZY_SUBMODULES:
        module = importlib.import_module(f"torchpwlfd.{name}")
        globals()[name] = module
        return module
    raise AttributeError(f"module 'torchpwlfd' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
