"""Collision geometry of a robot arm's links as capsules in the link frames.

A :class:`LinkGeometry` is `E` capsules, each fixed in the frame of one link of the URDF:
``links`` (E names), segment ends ``a``, ``b`` `(E, 3)` m in that link's frame and ``radius``
`(E,)` m (``a == b``: a sphere). A robot's body is everything within ``radius`` of a segment; the
signed distance of a capsule to a convex obstacle is the obstacle's signed distance minimised along
the segment, minus ``radius`` (see :mod:`torchpwlfd.obstacles.arm`).

:meth:`LinkGeometry.from_urdf` fits one capsule to each ``<collision>`` element of the URDF:

- ``<sphere>`` and ``<cylinder>`` (and PyBullet's ``<capsule>``) exactly (a cylinder by the capsule
  with the same axis, length and radius, which covers it);
- ``<box>`` and ``<mesh>`` by a capsule covering all vertices (the box's corners, the mesh file's
  vertices, scaled): the axis is the vertices' principal axis, the radius their largest distance from
  it, the segment the shortest one that covers every vertex with that radius. A capsule is convex,
  so covering the vertices covers their convex hull, which is the geometry PyBullet collides with
  for a moving link.

The mesh readers (Wavefront OBJ ``v`` lines, binary and ASCII STL) are written here by hand: a
capsule fit needs the vertices only, and the libraries that read meshes (trimesh, open3d) would be a
large dependency for twenty lines; PyBullet's ``getMeshData`` needs a physics client and returns
the vertices in its inertial frames.
"""

from __future__ import annotations

import logging
import math
import os
import struct
import xml.etree.ElementTree as ElementTree
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import torch

from torchpwlfd._validation import as_float_tensor, shape_str

__all__ = ["LinkGeometry", "read_mesh_vertices", "fit_capsule"]

logger = logging.getLogger(__name__)

# covering radii are widened by this (m): the fit's own rounding (float64 on vertices of metre
# scale, ~1e-15 m) and the STL files' float32 vertices (~1e-8 m at 1 m) stay inside the capsule
_COVER_SLACK = 1e-7


@dataclass(frozen=True, eq=False)
class LinkGeometry:
    """`E` capsules fixed in the frames of a robot's links (see the module docstring).

    Args:
        links: `E` link names of the URDF (a link may carry several capsules).
        a, b: `(E, 3)` segment ends in the link's frame (m); ``a == b`` is a sphere.
        radius: `(E,)` positive radii (m).

    Raises:
        ValueError: shapes that disagree, NaN/Inf, a non-positive radius, no capsule at all.
        TypeError: link names that are not strings.
    """

    links: tuple[str, ...]
    a: torch.Tensor
    b: torch.Tensor
    radius: torch.Tensor

    def __init__(self, links: Sequence[str], a: Any, b: Any, radius: Any):
        links = tuple(links)
        if not all(isinstance(name, str) for name in links):
            raise TypeError("links must be link names (str)")
        pa = as_float_tensor(a, "a")
        pb = as_float_tensor(b, "b", dtype=pa.dtype, device=pa.device)
        r = as_float_tensor(radius, "radius", dtype=pa.dtype, device=pa.device)
        e = len(links)
        if e == 0:
            raise ValueError("links: a LinkGeometry needs at least one capsule")
        for name, value, shape in (("a", pa, (e, 3)), ("b", pb, (e, 3)), ("radius", r, (e,))):
            if tuple(value.shape) != shape:
                raise ValueError(f"{name} must have shape {shape} for {e} links, got {shape_str(value.shape)}")
        if bool((r <= 0).any()):
            raise ValueError(f"radius must be positive, got {float(r.min()):.6g}")
        object.__setattr__(self, "links", links)
        object.__setattr__(self, "a", pa)
        object.__setattr__(self, "b", pb)
        object.__setattr__(self, "radius", r)

    @property
    def count(self) -> int:
        """`E`, the number of capsules."""
        return len(self.links)

    def to(self, dtype: torch.dtype | None = None, device: Any = None) -> "LinkGeometry":
        """The same capsules with tensors in ``dtype`` on ``device``."""
        return LinkGeometry(self.links, self.a.to(dtype=dtype, device=device), self.b.to(dtype=dtype, device=device),
                            self.radius.to(dtype=dtype, device=device))

    def inflated(self, extra: float) -> "LinkGeometry":
        """Every radius ``extra`` m larger (a safety margin around the fitted shapes)."""
        if not (isinstance(extra, (int, float)) and math.isfinite(extra) and extra >= 0):
            raise ValueError(f"extra must be a finite non-negative number (m), got {extra!r}")
        return LinkGeometry(self.links, self.a, self.b, self.radius + extra)

    @classmethod
    def from_urdf(cls, urdf_path: str | os.PathLike, package_dirs: Mapping[str, str] | None = None,
                  links: Sequence[str] | None = None, dtype: torch.dtype = torch.float64) -> "LinkGeometry":
        """One capsule per ``<collision>`` element of a URDF, in its link's frame.

        Args:
            urdf_path: the URDF file.
            package_dirs: ``{package: directory}`` resolving ``package://`` mesh URIs (as :class:`~torchpwlfd.robots.Arm`).
            links: keep only these links (default all that have collision geometry).
            dtype: dtype of the tensors (CPU).

        Returns:
            :class:`LinkGeometry`. Mesh files that cannot be found or read are skipped with one warning
            naming them (their links then have no geometry).

        Raises:
            ValueError: not a URDF, no collision geometry found.
        """
        from torchpwlfd.robots.urdf import read_urdf, resolve_package_uri

        path = os.path.abspath(os.fspath(urdf_path))
        root = ElementTree.fromstring(read_urdf(path))
        wanted = None if links is None else set(links)
        names, ends_a, ends_b, radii, skipped = [], [], [], [], []
        for link in root.iter("link"):
            name = link.get("name", "")
            if wanted is not None and name not in wanted:
                continue
            for element in link.findall("collision"):
                capsule = _collision_capsule(element, os.path.dirname(path), package_dirs, resolve_package_uri, dtype)
                if isinstance(capsule, str):
                    skipped.append(capsule)
                    continue
                names.append(name)
                ends_a.append(capsule[0])
                ends_b.append(capsule[1])
                radii.append(capsule[2])
        if skipped:
            logger.warning("%s: collision geometry skipped (mesh not found or unreadable): %s",
                           os.path.basename(path), ", ".join(dict.fromkeys(skipped)))
        if not names:
            raise ValueError(f"urdf_path: {path!r} has no usable collision geometry"
                             + (f" on the links {sorted(wanted)}" if wanted is not None else ""))
        return cls(names, torch.stack(ends_a), torch.stack(ends_b), torch.stack(radii))

    @classmethod
    def of_arm(cls, arm: Any) -> "LinkGeometry":
        """:meth:`from_urdf` of ``arm``'s URDF (its ``package_dirs``), in the arm's dtype."""
        return cls.from_urdf(arm.urdf_path, getattr(arm, "package_dirs", None), dtype=arm.joint_lower.dtype)


# --------------------------------------------------------------------------- URDF elements
def _origin(element: ElementTree.Element, dtype: torch.dtype) -> tuple[torch.Tensor, torch.Tensor]:
    """Rotation `(3, 3)` and translation `(3,)` of a URDF ``<origin xyz rpy>`` (fixed-axis roll, pitch, yaw)."""
    origin = element.find("origin")
    xyz = [0.0, 0.0, 0.0] if origin is None else [float(v) for v in origin.get("xyz", "0 0 0").split()]
    rpy = [0.0, 0.0, 0.0] if origin is None else [float(v) for v in origin.get("rpy", "0 0 0").split()]
    roll, pitch, yaw = rpy
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    rotation = torch.tensor([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                             [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                             [-sp, cp * sr, cp * cr]], dtype=dtype, device="cpu")
    return rotation, torch.tensor(xyz, dtype=dtype, device="cpu")


def _collision_capsule(element, urdf_dir, package_dirs, resolve, dtype):
    """``(a (3,), b (3,), radius ())`` in the link frame for one ``<collision>``, or the name of a
    mesh that could not be used."""
    rotation, translation = _origin(element, dtype)
    geometry = element.find("geometry")
    shape = None if geometry is None else next(iter(geometry), None)
    if shape is None:
        return "<collision> without geometry"
    kind = shape.tag
    zero = torch.zeros(3, dtype=dtype, device="cpu")
    if kind == "sphere":
        a = b = zero
        radius = torch.tensor(float(shape.get("radius")), dtype=dtype, device="cpu")
    elif kind in ("cylinder", "capsule"):
        half = 0.5 * float(shape.get("length"))
        a, b = zero.clone(), zero.clone()
        a[2], b[2] = -half, half
        radius = torch.tensor(float(shape.get("radius")), dtype=dtype, device="cpu")
    else:
        if kind == "box":
            size = torch.tensor([float(v) for v in shape.get("size").split()], dtype=dtype, device="cpu")
            signs = torch.tensor([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=dtype, device="cpu")
            vertices = 0.5 * signs * size
        elif kind == "mesh":
            filename = shape.get("filename", "")
            resolved = resolve(filename, urdf_dir, package_dirs)
            if resolved is None:
                return filename
            try:
                vertices = read_mesh_vertices(resolved, dtype)
            except ValueError:
                return filename
            scale = shape.get("scale")
            if scale is not None:
                vertices = vertices * torch.tensor([float(v) for v in scale.split()], dtype=dtype, device="cpu")
        else:
            return f"<{kind}>"
        a, b, radius = fit_capsule(vertices)
    return rotation @ a + translation, rotation @ b + translation, radius


# --------------------------------------------------------------------------- meshes and the fit
def read_mesh_vertices(path: str | os.PathLike, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """The vertices `(V, 3)` of a Wavefront OBJ or an STL (binary or ASCII) file, in file units.

    Raises:
        ValueError: another format, an empty or truncated file.
    """
    path = os.fspath(path)
    with open(path, "rb") as file:
        data = file.read()
    extension = os.path.splitext(path)[1].lower()
    if extension == ".obj":
        rows = [line.split()[1:4] for line in data.decode("utf-8", "replace").splitlines() if line.startswith("v ")]
        values = [[float(v) for v in row] for row in rows if len(row) == 3]
    elif extension == ".stl":
        values = _stl_vertices(data, path)
    else:
        raise ValueError(f"mesh {path!r}: only .obj and .stl files are read, got {extension!r}")
    if not values:
        raise ValueError(f"mesh {path!r} has no vertices")
    return torch.tensor(values, dtype=dtype, device="cpu").reshape(-1, 3)


def _stl_vertices(data: bytes, path: str) -> list:
    if len(data) >= 84:
        count = struct.unpack_from("<I", data, 80)[0]
        if len(data) == 84 + 50 * count:  # binary: 12 float32 (normal, 3 vertices) + 2 bytes per facet
            floats = [struct.unpack_from("<12f", data, 84 + 50 * i) for i in range(count)]
            return [list(f[3 * k:3 * k + 3]) for f in floats for k in (1, 2, 3)]
    text = data.decode("ascii", "replace")
    if not text.lstrip().startswith("solid"):
        raise ValueError(f"mesh {path!r} is neither binary nor ASCII STL")
    return [[float(v) for v in line.split()[1:4]] for line in text.splitlines() if line.strip().startswith("vertex")]


def fit_capsule(vertices: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """A capsule covering every vertex of ``vertices (V, 3)``: ``a (3,)``, ``b (3,)``, ``radius ()``.

    The axis is the principal axis through the centroid; the radius is the largest distance ``rho_v``
    of a vertex from it; vertex ``v`` at axial position ``s_v`` is covered by the segment points
    within ``w_v = sqrt(R^2 - rho_v^2)`` of ``s_v``, so the segment ``[min(s_v + w_v), max(s_v - w_v)]``
    (or one point when that is empty) covers them all.
    """
    centre = vertices.mean(0)
    centred = vertices - centre
    _, vectors = torch.linalg.eigh(centred.T @ centred)
    axis = vectors[:, -1]
    s = centred @ axis
    rho = (centred - s.unsqueeze(-1) * axis).norm(dim=-1)
    radius = rho.max()
    w = (radius * radius - rho * rho).clamp_min(0).sqrt()
    start, end = (s + w).min(), (s - w).max()
    if start > end:  # every vertex within reach of one point between them
        start = end = 0.5 * (start + end)
    return centre + start * axis, centre + end * axis, radius + _COVER_SLACK
