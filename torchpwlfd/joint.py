"""The old path of :mod:`torchpwlfd.primitives.joint`; it keeps working."""

from __future__ import annotations

from torchpwlfd.primitives.joint import AdaptedJointPrimitive, JointMovementPrimitive

__all__ = ["JointMovementPrimitive", "AdaptedJointPrimitive"]
