"""The old path of :mod:`torchpwlfd.primitives.pose`; it keeps working."""

from __future__ import annotations

from torchpwlfd.primitives.pose import AdaptedPosePrimitive, PoseMovementPrimitive, PoseViaPoints, chordal_mean

__all__ = ["PoseViaPoints", "PoseMovementPrimitive", "AdaptedPosePrimitive", "chordal_mean"]
