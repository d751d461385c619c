"""Obstacles as the parameters of Rerun's 3-D primitives (numpy only; rerun is not imported here).

:func:`primitives` turns a :mod:`torchpwlfd.obstacles` shape (2-D or 3-D, possibly batched) into
the arguments of ``rerun.Ellipsoids3D`` (spheres; a flat disc in 2-D), ``rerun.Boxes3D`` (boxes;
a flat rectangle in 2-D) or ``rerun.Capsules3D`` (capsules; Rerun's capsule runs along its local
+z axis from its translation, so it is turned onto ``b - a``), one instance per batch entry, in
world coordinates (2-D shapes on the z = 0 plane). ``grow`` enlarges every shape by a distance,
which draws the set of points within the clearance: exact for spheres and capsules; a box grown
by ``c`` is a rounded box, drawn as the box with half extents ``+ c`` (square corners, a little
larger than the true set).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

__all__ = ["primitives", "rotation_z_to"]

# a flat shape in 2-D still needs a thickness for Rerun; relative to its size, invisible
_FLAT = 1e-3


def rotation_z_to(direction: np.ndarray) -> np.ndarray:
    """xyzw quaternions `(K, 4)` turning the z axis onto each row of ``direction (K, 3)`` (a
    zero row: the identity; the opposite of z: half a turn about x)."""
    norm = np.linalg.norm(direction, axis=-1, keepdims=True)
    d = np.where(norm > 0, direction / np.where(norm > 0, norm, 1.0), np.array([0.0, 0.0, 1.0]))
    axis = np.cross(np.array([0.0, 0.0, 1.0]), d)
    w = 1.0 + d[:, 2]
    q = np.concatenate([axis, w[:, None]], -1)
    opposite = w < 1e-12
    q[opposite] = np.array([1.0, 0.0, 0.0, 0.0])
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _matrix_to_xyzw(rotation: torch.Tensor) -> np.ndarray:
    from torchpwlfd.orientation import matrix_to_quaternion

    return matrix_to_quaternion(rotation).detach().cpu().to(torch.float64).numpy().reshape(-1, 4)


def _lift(points: np.ndarray) -> np.ndarray:
    """`(K, P)` -> `(K, 3)`: 2-D points on the z = 0 plane."""
    return np.concatenate([points, np.zeros((points.shape[0], 3 - points.shape[1]))], -1)


def primitives(obstacle: Any, grow: float = 0.0) -> tuple[str, dict[str, np.ndarray]]:
    """The Rerun primitive of ``obstacle`` (all its batch entries flattened, C order).

    Args:
        obstacle: a :class:`~torchpwlfd.obstacles.Sphere`, :class:`~torchpwlfd.obstacles.Box` or
            :class:`~torchpwlfd.obstacles.Capsule`, 2-D or 3-D, batch `*B` (``K = prod(*B)`` instances).
        grow: enlarge the shape by this distance (>= 0, units of the obstacle).

    Returns:
        ``(kind, arguments)``: ``"ellipsoids"`` with ``centers (K, 3)``, ``half_sizes (K, 3)``;
        ``"boxes"`` with ``centers``, ``half_sizes``, ``quaternions (K, 4)`` xyzw; ``"capsules"``
        with ``translations (K, 3)``, ``quaternions``, ``lengths (K,)``, ``radii (K,)``.

    Raises:
        TypeError: not an obstacle shape.
        ValueError: ``grow`` negative or not finite.
    """
    from torchpwlfd.obstacles.shapes import Box, Capsule, Obstacle, Sphere

    if not isinstance(obstacle, Obstacle):
        raise TypeError(f"obstacles must be tp.obstacles Sphere, Box or Capsule shapes, got {type(obstacle).__name__}")
    if not (math.isfinite(grow) and grow >= 0):
        raise ValueError(f"the clearance must be a finite number >= 0, got {grow!r}")
    flat = obstacle.expand_flat(obstacle.batch_shape).to(dtype=torch.float64, device="cpu")
    k, dim = math.prod(obstacle.batch_shape), obstacle.dim
    thin = np.full((k, 1), 0.0)

    def numpy(value: torch.Tensor, *shape: int) -> np.ndarray:
        return value.detach().numpy().reshape(k, *shape)

    if isinstance(flat, Sphere):
        radius = numpy(flat.radius, 1) + grow
        half = np.repeat(radius, 3, -1) if dim == 3 else np.concatenate([radius, radius, thin + _FLAT * radius], -1)
        return "ellipsoids", {"centers": _lift(numpy(flat.center, dim)), "half_sizes": half}
    if isinstance(flat, Box):
        half = numpy(flat.half_extents, dim) + grow
        if dim == 2:
            rotation = flat.rotation.new_zeros(k, 3, 3)
            rotation[:, :2, :2] = flat.rotation.reshape(k, 2, 2)
            rotation[:, 2, 2] = 1.0
            half = np.concatenate([half, thin + _FLAT * half.max(-1, keepdims=True)], -1)
        else:
            rotation = flat.rotation.reshape(k, 3, 3)
        return "boxes", {"centers": _lift(numpy(flat.position, dim)), "half_sizes": half,
                         "quaternions": _matrix_to_xyzw(rotation)}
    if isinstance(flat, Capsule):
        a, b = _lift(numpy(flat.a, dim)), _lift(numpy(flat.b, dim))
        return "capsules", {"translations": a, "quaternions": rotation_z_to(b - a),
                            "lengths": np.linalg.norm(b - a, axis=-1), "radii": numpy(flat.radius) + grow}
    raise TypeError(f"no Rerun primitive for {type(obstacle).__name__}")
