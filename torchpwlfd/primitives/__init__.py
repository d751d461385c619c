"""The movement primitives, one module each: ``position`` (:class:`GPMovementPrimitive`, one exact
GP per output dimension), ``fitting`` (its fit pipeline: alignment, noise, training set,
standardisation, kernel selection, marginal-likelihood refinement), ``pose``
(:class:`PoseMovementPrimitive`: position and orientation), ``joint``
(:class:`JointMovementPrimitive`: joint space, inside the arm's limits) and ``model_files`` (what
every primitive's ``save`` writes and ``load`` reads)."""

from __future__ import annotations

from torchpwlfd.primitives import model_files
from torchpwlfd.primitives.joint import AdaptedJointPrimitive, JointMovementPrimitive
from torchpwlfd.primitives.pose import AdaptedPosePrimitive, PoseMovementPrimitive, PoseViaPoints, chordal_mean
from torchpwlfd.primitives.position import GPMovementPrimitive

__all__ = ["GPMovementPrimitive", "PoseMovementPrimitive", "PoseViaPoints", "AdaptedPosePrimitive", "chordal_mean",
           "JointMovementPrimitive", "AdaptedJointPrimitive", "model_files"]
