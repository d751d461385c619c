"""Obstacles: value types, signed distances, and obstacle-aware adaptation.

- :mod:`~torchpwlfd.obstacles.shapes`: :class:`Sphere`, :class:`Box`, :class:`Capsule` (2-D or
  3-D, batched) with closed-form signed distances and gradients.
- :mod:`~torchpwlfd.obstacles.adaptation`: :func:`adapt` / :func:`adapt_pose`, the pathwise
  adaptation that meets the via-points exactly and keeps a clearance from every obstacle;
  :mod:`~torchpwlfd.obstacles.solver` its iterated QP, :mod:`~torchpwlfd.obstacles.qp` the
  batched non-negative QP.
- :mod:`~torchpwlfd.obstacles.link_geometry`: :class:`LinkGeometry`, capsules on a robot's links
  (fitted to the URDF's collision shapes); :mod:`~torchpwlfd.obstacles.arm`: :func:`adapt_joint`,
  whole-arm clearance for joint-space primitives; :mod:`~torchpwlfd.obstacles.arm_distance`:
  :func:`arm_signed_distances`, the arm's signed distance and its joint gradient.
- :mod:`~torchpwlfd.obstacles.pybullet_bodies`: re-exports :mod:`torchpwlfd.sim.obstacle_bodies`, the obstacles as PyBullet bodies (lazy pybullet).
"""

from __future__ import annotations

from torchpwlfd.obstacles.shapes import Box, Capsule, Obstacle, Sphere, signed_distances

__all__ = ["Sphere", "Box", "Capsule", "Obstacle", "signed_distances", "adapt", "adapt_pose",
           "ObstacleAdaptedPrimitive", "ObstacleAdaptedPosePrimitive", "ObstacleReport", "ObstacleAvoidanceError",
           "load_into_pybullet", "create_body", "write_urdf", "LinkGeometry", "adapt_joint", "arm_signed_distances",
           "ObstacleAdaptedJointPrimitive", "ArmObstacleReport"]

_LAZY = {
    "adapt": "adaptation", "adapt_pose": "adaptation", "ObstacleAdaptedPrimitive": "adaptation",
    "ObstacleAdaptedPosePrimitive": "adaptation", "ObstacleReport": "adaptation",
    "ObstacleAvoidanceError": "adaptation", "load_into_pybullet": "pybullet_bodies",
    "create_body": "pybullet_bodies", "write_urdf": "pybullet_bodies", "LinkGeometry": "link_geometry",
    "adapt_joint": "arm", "arm_signed_distances": "arm_distance", "ObstacleAdaptedJointPrimitive": "arm",
    "ArmObstacleReport": "arm",
}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(f"torchpwlfd.obstacles.{_LAZY[name]}"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'torchpwlfd.obstacles' has no attribute {name!r}")
