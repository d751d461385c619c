"""Obstacles as PyBullet bodies and URDF files, for the simulation check (pybullet imported lazily).

:func:`create_body` adds one unbatched 3-D obstacle to a PyBullet client as a fixed body (mass 0)
with the same geometry: ``GEOM_SPHERE``, ``GEOM_BOX`` (half extents, orientation xyzw, the
convention PyBullet shares), ``GEOM_CAPSULE`` (PyBullet's capsule runs along its local z axis:
the body is rotated onto ``b - a``). :func:`load_into_pybullet` adds a list; :func:`write_urdf`
writes one as a URDF file for tools that load files.
"""

from __future__ import annotations

import os
from typing import Any, Sequence

import torch

from torchpwlfd.obstacles.shapes import Box, Capsule, Obstacle, Sphere
from torchpwlfd.orientation import matrix_to_quaternion

__all__ = ["create_body", "load_into_pybullet", "write_urdf", "pybullet_geometry"]


def _z_to(direction: torch.Tensor) -> list[float]:
    """xyzw quaternion rotating the z axis onto ``direction`` (3,)."""
    z = direction.new_tensor([0.0, 0.0, 1.0])
    d = direction / direction.norm()
    axis = torch.linalg.cross(z, d)
    w = 1.0 + float(z @ d)
    if w < 1e-12:  # opposite: half a turn about x
        return [1.0, 0.0, 0.0, 0.0]
    q = torch.cat([axis, direction.new_tensor([w])])
    return (q / q.norm()).tolist()


def pybullet_geometry(obstacle: Obstacle) -> dict[str, Any]:
    """The PyBullet description of one unbatched 3-D obstacle: ``kind`` (``"sphere"``, ``"box"``,
    ``"capsule"``), its sizes (m) and the body's ``position`` (3,) and ``quaternion`` (4,) xyzw.

    Raises:
        ValueError: a batched or 2-D obstacle.
    """
    if not isinstance(obstacle, Obstacle):
        raise TypeError(f"obstacle must be a Sphere, Box or Capsule, got {type(obstacle).__name__}")
    if obstacle.dim != 3 or len(obstacle.batch_shape):
        raise ValueError(f"PyBullet takes one 3-D obstacle at a time, got dim {obstacle.dim}, batch {tuple(obstacle.batch_shape)}"
                         "; use obstacle.select(i) for batch entry i")
    o = obstacle.to(dtype=torch.float64, device="cpu")
    if isinstance(o, Sphere):
        return dict(kind="sphere", radius=float(o.radius), position=o.center.tolist(), quaternion=[0.0, 0.0, 0.0, 1.0])
    if isinstance(o, Box):
        return dict(kind="box", half_extents=o.half_extents.tolist(), position=o.position.tolist(),
                    quaternion=matrix_to_quaternion(o.rotation).tolist())
    if isinstance(o, Capsule):
        axis = o.b - o.a
        length = float(axis.norm())
        quaternion = _z_to(axis) if length > 0 else [0.0, 0.0, 0.0, 1.0]
        return dict(kind="capsule", radius=float(o.radius), height=length, position=(0.5 * (o.a + o.b)).tolist(),
                    quaternion=quaternion)
    raise TypeError(f"no PyBullet geometry for {type(obstacle).__name__}")


def create_body(obstacle: Obstacle, client: int) -> int:
    """Add ``obstacle`` to PyBullet client ``client`` as a fixed body; returns its body id."""
    import pybullet as p

    g = pybullet_geometry(obstacle)
    if g["kind"] == "sphere":
        shape = p.createCollisionShape(p.GEOM_SPHERE, radius=g["radius"], physicsClientId=client)
    elif g["kind"] == "box":
        shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=g["half_extents"], physicsClientId=client)
    else:
        shape = p.createCollisionShape(p.GEOM_CAPSULE, radius=g["radius"], height=g["height"], physicsClientId=client)
    return p.createMultiBody(baseMass=0, baseCollisionShapeIndex=shape, basePosition=g["position"],
                             baseOrientation=g["quaternion"], physicsClientId=client)


def load_into_pybullet(obstacles: Obstacle | Sequence[Obstacle], client: int) -> list[int]:
    """Add every obstacle (unbatched, 3-D) to client ``client``; returns the body ids in order."""
    items = [obstacles] if isinstance(obstacles, Obstacle) else list(obstacles)
    return [create_body(o, client) for o in items]


def write_urdf(obstacle: Obstacle, path: str | os.PathLike) -> str:
    """Write ``obstacle`` as a one-link URDF (collision and visual geometry) at its pose; returns the path."""
    g = pybullet_geometry(obstacle)
    if g["kind"] == "sphere":
        geometry = f'<sphere radius="{g["radius"]!r}"/>'
    elif g["kind"] == "box":
        geometry = '<box size="{} {} {}"/>'.format(*(repr(2 * h) for h in g["half_extents"]))
    else:
        geometry = f'<capsule radius="{g["radius"]!r}" length="{g["height"]!r}"/>'
    x, y, z, w = g["quaternion"]
    rpy = _rpy(x, y, z, w)
    origin = '<origin xyz="{} {} {}" rpy="{} {} {}"/>'.format(*(repr(v) for v in g["position"]), *(repr(v) for v in rpy))
    text = (f'<?xml version="1.0"?>\n<robot name="obstacle">\n  <link name="base">\n'
            f'    <inertial><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>\n'
            f'    <collision>{origin}<geometry>{geometry}</geometry></collision>\n'
            f'    <visual>{origin}<geometry>{geometry}</geometry></visual>\n  </link>\n</robot>\n')
    path = os.fspath(path)
    with open(path, "w", encoding="utf-8") as handle:
        handle.write(text)
    return path


def _rpy(x: float, y: float, z: float, w: float) -> tuple[float, float, float]:
    """URDF roll-pitch-yaw (fixed-axis XYZ, radians) of an xyzw quaternion."""
    import math

    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw
