"""Obstacle value types and their signed distances, batched, in closed form.

Three convex shapes, in 2-D (`P = 2`) or 3-D (`P = 3`), each possibly a batch (`*B`) of obstacles
whose tensors stack along leading dimensions:

- :class:`Sphere` ``(center (*B, P), radius (*B,))``: a disc in 2-D;
- :class:`Box` ``(half_extents (*B, P), position (*B, P), quaternion (*B, 4) xyzw)`` in 3-D or
  ``angle (*B,)`` (radians, counter-clockwise) in 2-D: a rectangle in 2-D;
- :class:`Capsule` ``(a (*B, P), b (*B, P), radius (*B,))``: all points within ``radius`` of
  the segment ``a-b`` (a stadium in 2-D).

``obstacle.signed_distance(x)`` takes query points ``x (*B, T, P)`` (the obstacle's batch dims
broadcast against ``x``'s leading ones) and returns the signed distance `(*B, T)` (negative
inside) and its gradient `(*B, T, P)` (a unit vector: the outward direction of fastest increase).
Written by hand because the closed forms are three lines each and every library that has them
(pybullet, trimesh, fcl) works on one point at a time on the CPU, outside torch.

Where the gradient is not defined (the centre of a sphere, the axis of a capsule, the medial
planes of a box) a deterministic unit vector is returned: the first coordinate axis for a
sphere, the axis most perpendicular to the segment for a capsule, the face with the lowest index
for a box. Every shape is convex, so its signed distance is a convex function and its
linearisation ``phi(x0) + grad phi(x0) . (x - x0)`` never over-estimates it, which is what the
clearance constraints of :mod:`torchpwlfd.obstacles.adaptation` rely on.
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass
from typing import Any

import torch

from torchpwlfd._validation import as_float_tensor, shape_str
from torchpwlfd.orientation import quaternion_to_matrix

__all__ = ["Sphere", "Box", "Capsule", "Obstacle", "signed_distances"]

# a norm below this fraction of the shape's size counts as "on the centre / axis": the gradient there
# is the deterministic fallback (eps-level lengths have no direction worth trusting)
_DEGENERATE = 1e-12


def _point(value: Any, name: str, dtype=None, device=None) -> torch.Tensor:
    x = as_float_tensor(value, name, dtype=dtype, device=device)
    if x.dim() == 0 or x.shape[-1] not in (2, 3):
        raise ValueError(f"{name} must have shape (*B, 2) or (*B, 3) (2-D or 3-D), got {shape_str(x.shape)}")
    return x


def _positive(value: Any, name: str, like: torch.Tensor) -> torch.Tensor:
    r = as_float_tensor(value, name, dtype=like.dtype, device=like.device)
    if bool((r <= 0).any()):
        raise ValueError(f"{name} must be positive, got {r.reshape(-1)[torch.nonzero(r.reshape(-1) <= 0)[0]].item():.6g}")
    return r


def _batch(name_shapes: dict[str, torch.Size]) -> torch.Size:
    shapes = list(name_shapes.values())
    if all(s == shapes[0] for s in shapes):  # the common case, without torch.broadcast_shapes' Python
        return torch.Size(shapes[0])
    try:
        return torch.broadcast_shapes(*name_shapes.values())
    except RuntimeError:
        text = ", ".join(f"{k} {shape_str(v)}" for k, v in name_shapes.items())
        raise ValueError(f"batch dimensions do not broadcast: {text}") from None


# from this many elements on, a pass over memory costs more than a tensor call's overhead
_LARGE = 1 << 15


def _norm(v: torch.Tensor) -> torch.Tensor:
    """``|v|`` over the last (2 or 3 long) dim: a large ``v`` coordinate by coordinate, several times
    faster than ``vector_norm`` or ``sum(-1)`` on such short rows, a small one in the fewest calls;
    no length here is near overflow."""
    if v.numel() < _LARGE:
        return (v * v).sum(-1).sqrt()
    sq = v[..., 0] * v[..., 0]
    for i in range(1, v.shape[-1]):
        sq = sq.addcmul(v[..., i], v[..., i])
    return sq.sqrt()


def _unit_or_fallback(v: torch.Tensor, norm: torch.Tensor, fallback: torch.Tensor, scale: torch.Tensor):
    """``v / |v|`` where ``|v|`` is resolvable against ``scale``, else ``fallback`` (unit)."""
    ok = norm > _DEGENERATE * scale
    return torch.where(ok.unsqueeze(-1), v / torch.where(ok, norm, torch.ones_like(norm)).unsqueeze(-1), fallback)


class Obstacle(abc.ABC):
    """Common interface of the obstacle shapes (see the module docstring).

    Attributes:
        dim: `P`, 2 or 3.
        batch_shape: `*B`, the broadcast batch shape of the obstacle's tensors.
    """

    dim: int
    batch_shape: torch.Size

    @property
    def batch_device(self) -> torch.device:
        """The device of the obstacle's tensors."""
        return next(iter(self._fields().values())).device

    @abc.abstractmethod
    def signed_distance(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Signed distance `(*B, T)` (negative inside) and its unit gradient `(*B, T, P)` at ``x (*B, T, P)``."""

    def distance(self, x: torch.Tensor) -> torch.Tensor:
        """The signed distance alone `(*B, T)` at ``x (*B, T, P)`` (a shape with a cheaper
        value than value-and-gradient overrides it)."""
        return self.signed_distance(x)[0]

    @abc.abstractmethod
    def bounding_sphere(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Centre `(*B, P)` and radius `(*B,)` of a sphere that contains the obstacle."""

    def to(self, dtype: torch.dtype | None = None, device: Any = None) -> "Obstacle":
        """The same obstacle with its tensors in ``dtype`` on ``device``."""
        fields = {k: (v.to(dtype=dtype, device=device) if isinstance(v, torch.Tensor) else v) for k, v in self._fields().items()}
        return type(self)._from_fields(fields)

    def select(self, i: int) -> "Obstacle":
        """Obstacle ``i`` of the flattened batch (``prod(batch_shape)`` of them), unbatched."""
        flat = self.expand_flat(self.batch_shape)
        return type(self)._from_fields({k: v[i] for k, v in flat._fields().items()})

    def expand_flat(self, batch: torch.Size) -> "Obstacle":
        """The obstacle broadcast to ``batch`` and flattened to `(prod(batch),)`."""
        fields = {}
        for k, v in self._fields().items():
            tail = self._event_dims[k]
            event = v.shape[v.dim() - tail:]
            fields[k] = v.expand(torch.Size([*batch, *event])).reshape(-1, *event)
        return type(self)._from_fields(fields)

    @classmethod
    def stack(cls, items: list["Obstacle"]) -> "Obstacle":
        """Obstacles of this type with equal batch shapes `(N,)`, stacked to batch `(N, O)`."""
        fields = {k: torch.stack([it._fields()[k] for it in items], dim=1) for k in items[0]._fields()}
        return cls._from_fields(fields)

    # subclasses: which fields hold tensors and how many trailing (event) dims each has
    _event_dims: dict[str, int] = {}

    def _fields(self) -> dict[str, torch.Tensor]:
        return {k: getattr(self, k) for k in self._event_dims}

    @classmethod
    def _from_fields(cls, fields: dict[str, torch.Tensor]) -> "Obstacle":
        """An obstacle of already checked ``fields`` (no validation: indexing, reshaping, ``to``)."""
        obj = object.__new__(cls)
        obj._set_fields(fields)
        return obj

    def _set_fields(self, fields: dict[str, torch.Tensor]) -> None:
        """Set the tensor ``fields``, ``dim`` and ``batch_shape``: the one writer of a frozen
        obstacle's attributes, shared by the validating ``__init__`` and :meth:`_from_fields`."""
        event = type(self)._event_dims
        for k, v in fields.items():
            object.__setattr__(self, k, v)  # frozen dataclass: its own __setattr__ refuses
        object.__setattr__(self, "dim", int(fields[next(iter(event))].shape[-1]))
        object.__setattr__(self, "batch_shape", _batch({k: v.shape[:v.dim() - event[k]] for k, v in fields.items()}))


@dataclass(frozen=True, init=False, eq=False)
class Sphere(Obstacle):
    """A sphere (a disc in 2-D): ``phi(x) = |x - center| - radius``.

    Args:
        center: `(*B, P)`, `P` = 2 or 3 (data units: mm for LASA, m for robots).
        radius: `()` or `(*B,)`, positive.

    Raises:
        ValueError: NaN/Inf, a non-positive radius, `P` not 2 or 3, batch dims that do not broadcast.
    """

    center: torch.Tensor
    radius: torch.Tensor
    _event_dims = {"center": 1, "radius": 0}

    def __init__(self, center: Any, radius: Any):
        c = _point(center, "center")
        r = _positive(radius, "radius", c)
        self._set_fields({"center": c, "radius": r})

    def signed_distance(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        c = self.center.unsqueeze(-2)
        d = x - c
        norm = _norm(d)
        r = self.radius.unsqueeze(-1)
        fallback = torch.zeros((d.shape[-1],), dtype=d.dtype, device=d.device)
        fallback[0] = 1.0
        return norm - r, _unit_or_fallback(d, norm, fallback, r)

    def distance(self, x: torch.Tensor) -> torch.Tensor:
        # a large batch coordinate by coordinate, without the (*B, T, P) difference: the value
        # of signed_distance to rounding at a fraction of its memory traffic
        if x.numel() < _LARGE:
            return _norm(x - self.center.unsqueeze(-2)) - self.radius.unsqueeze(-1)
        c = self.center
        if x.dim() == c.dim() + 1 and x.shape[-3] == 1 and x.shape[:-3] == c.shape[:-2]:
            # the solver's layout, points (*B, 1, T, P) against centres (*B, O, P): cdist's direct
            # (not matrix-product) distances, one pass and no (*B, O, T) temporaries
            d = torch.cdist(c, x.squeeze(-3), compute_mode="donot_use_mm_for_euclid_dist")
            return d.sub_(self.radius.unsqueeze(-1))
        # in place where the buffer is fresh: every new (*B, T) buffer this large costs page faults
        sq = None
        for i in range(x.shape[-1]):
            d = x[..., i] - self.center[..., i, None]
            sq = d.square_() if sq is None else sq.addcmul_(d, d)
        r = self.radius.unsqueeze(-1)
        sq = sq.sqrt_()
        # a radius batch larger than the centre's broadcasts the result wider: not in place then
        return sq.sub_(r) if torch.broadcast_shapes(sq.shape, r.shape) == sq.shape else sq - r

    def bounding_sphere(self) -> tuple[torch.Tensor, torch.Tensor]:
        return self.center, self.radius.expand(self.center.shape[:-1])


def _rotation_2d(angle: torch.Tensor) -> torch.Tensor:
    c, s = torch.cos(angle), torch.sin(angle)
    return torch.stack([torch.stack([c, -s], -1), torch.stack([s, c], -1)], -2)


@dataclass(frozen=True, init=False, eq=False)
class Box(Obstacle):
    """An oriented box (a rectangle in 2-D).

    ``p = R^T (x - position)``, ``q = |p| - half_extents``:
    ``phi(x) = |max(q, 0)| + min(max_i q_i, 0)``.

    Args:
        half_extents: `(*B, P)`, positive.
        position: `(*B, P)` the centre.
        quaternion: 3-D only: `(*B, 4)` unit xyzw orientation (default identity).
        angle: 2-D only: `()` or `(*B,)` rotation in radians (default 0).

    Attributes:
        rotation: `(*B, P, P)` the box's axes as columns.

    Raises:
        ValueError: non-positive half extents, a quaternion that is not unit (|q| off 1 by more
            than 1e-6) or given in 2-D, an angle in 3-D, shapes that disagree.
    """

    half_extents: torch.Tensor
    position: torch.Tensor
    rotation: torch.Tensor
    _event_dims = {"half_extents": 1, "position": 1, "rotation": 2}

    def __init__(self, half_extents: Any, position: Any, quaternion: Any = None, *, angle: Any = None):
        p = _point(position, "position")
        h = _positive(half_extents, "half_extents", p)
        if h.dim() == 0 or h.shape[-1] != p.shape[-1]:
            raise ValueError(f"half_extents {shape_str(h.shape)} and position {shape_str(p.shape)} must have the same last dimension")
        kw = dict(dtype=p.dtype, device=p.device)
        if p.shape[-1] == 2:
            if quaternion is not None:
                raise ValueError("quaternion is for 3-D boxes; a 2-D box takes angle= (radians)")
            a = torch.zeros((), **kw) if angle is None else as_float_tensor(angle, "angle", **kw)
            rot = _rotation_2d(a)
        else:
            if angle is not None:
                raise ValueError("angle is for 2-D boxes; a 3-D box takes quaternion= (xyzw)")
            if quaternion is None:
                rot = torch.eye(3, **kw)
            else:
                q = as_float_tensor(quaternion, "quaternion", **kw)
                if q.dim() == 0 or q.shape[-1] != 4:
                    raise ValueError(f"quaternion must have shape (*B, 4) (xyzw), got {shape_str(q.shape)}")
                # recorded data rounds to ~1e-7; a larger error is a wrong input, not rounding
                off = (torch.linalg.vector_norm(q, dim=-1) - 1).abs()
                if bool((off > 1e-6).any()):
                    raise ValueError(f"quaternion must be unit (xyzw); its norm is off 1 by {float(off.max()):.3g}")
                rot = quaternion_to_matrix(q / torch.linalg.vector_norm(q, dim=-1, keepdim=True))
        self._set_fields({"half_extents": h, "position": p, "rotation": rot})

    def signed_distance(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        rot = self.rotation.unsqueeze(-3)  # (*B, 1, P, P)
        local = ((x - self.position.unsqueeze(-2)).unsqueeze(-2) @ rot).squeeze(-2)  # R^T (x - c), (*B, T, P)
        sign = torch.where(local >= 0, 1.0, -1.0).to(local.dtype)
        q = local.abs() - self.half_extents.unsqueeze(-2)
        outside = q.clamp_min(0)
        out_norm = _norm(outside)
        deepest, face = q.max(dim=-1)
        phi = out_norm + deepest.clamp_max(0)
        axes = torch.arange(q.shape[-1], device=q.device)
        inside_grad = (axes == face.unsqueeze(-1)).to(local.dtype) * sign
        scale = self.half_extents.amax(-1, keepdim=True)
        grad_local = _unit_or_fallback(outside * sign, out_norm, inside_grad, scale)
        return phi, (rot @ grad_local.unsqueeze(-1)).squeeze(-1)

    def bounding_sphere(self) -> tuple[torch.Tensor, torch.Tensor]:
        batch = torch.broadcast_shapes(self.position.shape[:-1], self.half_extents.shape[:-1])
        return self.position.expand(*batch, self.dim), _norm(self.half_extents).expand(batch)


@dataclass(frozen=True, init=False, eq=False)
class Capsule(Obstacle):
    """All points within ``radius`` of the segment ``a-b``: ``phi(x) = dist(x, [a, b]) - radius``.

    Args:
        a, b: `(*B, P)` the segment's ends (equal ends: a sphere).
        radius: `()` or `(*B,)`, positive.

    Raises:
        ValueError: non-positive radius, ends of different dimension, NaN/Inf.
    """

    a: torch.Tensor
    b: torch.Tensor
    radius: torch.Tensor
    _event_dims = {"a": 1, "b": 1, "radius": 0}

    def __init__(self, a: Any, b: Any, radius: Any):
        pa = _point(a, "a")
        pb = _point(b, "b", dtype=pa.dtype, device=pa.device)
        if pa.shape[-1] != pb.shape[-1]:
            raise ValueError(f"a {shape_str(pa.shape)} and b {shape_str(pb.shape)} must have the same dimension")
        r = _positive(radius, "radius", pa)
        self._set_fields({"a": pa, "b": pb, "radius": r})

    def signed_distance(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        a, b = self.a.unsqueeze(-2), self.b.unsqueeze(-2)
        ab = b - a
        length2 = (ab * ab).sum(-1, keepdim=True)
        r = self.radius.unsqueeze(-1)
        tiny = (_DEGENERATE * r.unsqueeze(-1)) ** 2
        s = (((x - a) * ab).sum(-1, keepdim=True) / length2.clamp_min(tiny)).clamp(0, 1)
        d = x - (a + s * ab)
        norm = _norm(d)
        return norm - r, _unit_or_fallback(d, norm, _perpendicular(ab).expand_as(d), r)

    def bounding_sphere(self) -> tuple[torch.Tensor, torch.Tensor]:
        centre = 0.5 * (self.a + self.b)
        return centre, 0.5 * _norm(self.b - self.a) + self.radius


def _perpendicular(v: torch.Tensor) -> torch.Tensor:
    """A unit vector perpendicular to ``v (..., P)`` (the coordinate axis least aligned with it,
    made orthogonal); the first axis for a zero ``v``."""
    axis = torch.nn.functional.one_hot(v.abs().argmin(-1), v.shape[-1]).to(v.dtype)
    n2 = (v * v).sum(-1, keepdim=True)
    w = axis - v * (axis * v).sum(-1, keepdim=True) / torch.where(n2 > 0, n2, torch.ones_like(n2))
    return w / _norm(w).unsqueeze(-1)


def signed_distances(obstacles: list[Obstacle], x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Every obstacle's signed distance `(*B, O, T)` and gradient `(*B, O, T, P)` at ``x (*B, T, P)``."""
    parts = [o.signed_distance(x) for o in obstacles]
    if not parts:
        shape = x.shape[:-1]
        return x.new_full((*shape[:-1], 0, shape[-1]), math.inf), x.new_zeros((*shape[:-1], 0, *x.shape[-2:]))
    phis, grads = zip(*parts)
    batch = torch.broadcast_shapes(*(p.shape for p in phis))
    return (torch.stack([p.expand(batch) for p in phis], -2),
            torch.stack([g.expand(*batch, x.shape[-1]) for g in grads], -3))
