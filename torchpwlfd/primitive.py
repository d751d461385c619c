"""The old path of :mod:`torchpwlfd.primitives.position` (``GPMovementPrimitive``); it keeps working."""

from __future__ import annotations

from torchpwlfd.primitives.fitting import make_gpytorch_model as _make_gpytorch_model
from torchpwlfd.primitives.position import GPMovementPrimitive, _mean_speed

__all__ = ["GPMovementPrimitive"]
