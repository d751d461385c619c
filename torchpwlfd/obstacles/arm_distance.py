"""Signed distance of a robot arm's body (a :class:`~torchpwlfd.obstacles.LinkGeometry`) to
obstacles, and its gradient in the joints, batched.

At joints ``q`` the signed distance of the arm to obstacle ``o`` is the smallest over its capsules ``e``,

    phi_o(q) = min_e min_{s in [0, 1]} phi_o(a_e(q) + s (b_e(q) - a_e(q))) - r_e,

(the world segment ends ``a_e(q)``, ``b_e(q)`` from the arm's joint frames and one fixed transform
per capsule, see :meth:`ArmKinematics.capsules`). For a convex obstacle the inner function is
convex in ``s``; its minimiser ``s*`` is in closed form for a sphere (the projection of its centre)
and a box (the best of 49 candidates, :func:`_box_minimiser`), and found by a bracketing search
for other shapes (7 rounds of 17 samples: ``5e-7`` of the segment). Capsules farther than the
solver's cutoff get a cheap lower bound instead (:func:`_near_segments`). By the envelope theorem the gradient in ``q``
is the obstacle's outward normal ``n`` at the closest point ``p`` times that point's geometric
Jacobian: for each joint ``i`` between the root and the capsule's link,
``d phi / d q_i = (w_i x (p - o_i)) . n`` (revolute, world axis ``w_i`` through ``o_i``) or
``w_i . n`` (prismatic). Written here because pytorch-kinematics gives link frames, not distances,
and the collision libraries (pybullet, fcl) work one pair at a time outside torch.
"""

from __future__ import annotations

import math
import weakref
from typing import Any, Sequence

import torch

from torchpwlfd._validation import as_float_tensor
from torchpwlfd.obstacles.adaptation import _check_obstacles
from torchpwlfd.obstacles.link_geometry import LinkGeometry
from torchpwlfd.obstacles.shapes import _DEGENERATE, Box, Obstacle, Sphere, _norm
from torchpwlfd.orientation import quaternion_to_matrix

__all__ = ["ArmKinematics", "arm_signed_distances"]

_SAMPLES, _ROUNDS = 17, 7  # (2 / 16)^7 ~ 5e-7 of a segment (< 0.3 m): sub-micrometre closest points


# --------------------------------------------------------------------------- kinematics of every link
class ArmKinematics:
    """World poses of every capsule of a :class:`LinkGeometry` and the joint axes, batched.

    Built once per arm, geometry, dtype and device (:meth:`of`), in float64 from the URDF's text
    (:func:`~torchpwlfd.robots.serial.link_attachments`), not from pytorch-kinematics' float32
    origins: joints outside the arm's chain (fingers, another arm) held where
    :func:`~torchpwlfd.sim.check_in_pybullet` holds them (0, or the nearest limit), mimic joints
    of the chain following their master.

    Args:
        arm: a :class:`~torchpwlfd.robots.Arm`.
        geometry: the capsules (their links must be links of the arm's URDF).
        dtype, device: of the computation.

    Attributes:
        attach: `(E,)` the frame each capsule is fixed in: 0 the base link, ``i + 1`` chain joint ``i``.
        ancestor: `(E, Jc)` the chain joints that move each capsule.
        prismatic: `(Jc,)` the chain's prismatic joints.
        selection: `(Jc, J)` the chain's joints as linear in the arm's (mimic joints), or None without mimic joints.

    Raises:
        ValueError: a capsule on a link the URDF does not have (the links are listed).
    """

    _cache: "weakref.WeakKeyDictionary[Any, dict]" = weakref.WeakKeyDictionary()

    def __init__(self, arm: Any, geometry: LinkGeometry, dtype: torch.dtype, device: torch.device):
        from torchpwlfd.robots.ik import allocating_on
        from torchpwlfd.robots.serial import link_attachments

        links = list(arm.urdf_tree.links)
        unknown = sorted(set(geometry.links) - set(links))
        if unknown:
            raise ValueError(f"link_geometry: links {unknown} are not links of {arm.urdf_path}; its links are {links}")
        self.serial = arm.kinematics(dtype, device)
        self.n_frames = len(self.serial.chain_joint_names)
        with allocating_on("cpu"):
            attach, local = link_attachments(arm.urdf_tree, arm.base_link, self.serial.chain_joint_names, geometry.links)
            g64 = geometry.to(dtype=torch.float64, device="cpu")
            ends = torch.stack([g64.a, g64.b], 1)  # (E, 2, 3) in the link frames
            # in the frames they are fixed in, float64 (one rounding to dtype at the end)
            ends_local = (local[:, None, :3, :3] @ ends.unsqueeze(-1)).squeeze(-1) + local[:, None, :3, 3]
            world_rotation = quaternion_to_matrix(arm.base_quaternion.to(dtype=torch.float64, device="cpu"))
        kw = dict(dtype=dtype, device=device)
        self.attach = torch.tensor(attach, dtype=torch.long, device=device)
        self.ancestor = torch.arange(self.n_frames, device=device) < self.attach.unsqueeze(-1)  # (E, Jc)
        self.prismatic = self.serial.prismatic
        self.selection = self.serial.selection if self.serial.mimics else None
        self.ends_local = ends_local.to(**kw)
        self.world_rotation = world_rotation.to(**kw)  # world <- base link
        self.world_translation = arm.base_position.to(**kw)
        self.radius = geometry.to(**kw).radius
        self.links = geometry.links
        self._stack_points(dtype, device)

    def _stack_points(self, dtype: torch.dtype, device: torch.device) -> None:
        """Every point :meth:`capsules` returns as one linear map of the joint frames: row ``k`` of
        ``self.lift (K, 4 Jc)`` holds, in the block of the frame it is fixed in, its coordinates there
        and a 1 (a point) or a 0 (a direction), so that the ``K = 2 E + 2 Jc`` capsule ends, joint axes
        and joint origins are one matrix product of the stacked ``[R_i^T; p_i^T]``; what is fixed in
        the base (a capsule on the base link) and the world translation are ``self.offset (K, 3)``."""
        e, j = self.ends_local.shape[0], self.n_frames
        lift = torch.zeros((2 * e + 2 * j, 4 * j), dtype=dtype, device=device)
        offset = torch.zeros((2 * e + 2 * j, 3), dtype=dtype, device=device)
        for capsule in range(e):
            frame = int(self.attach[capsule])
            for end in range(2):
                row, point = 2 * capsule + end, self.ends_local[capsule, end]
                if frame == 0:  # on the base: fixed
                    offset[row] = point
                else:
                    lift[row, 4 * (frame - 1):4 * frame - 1], lift[row, 4 * frame - 1] = point, 1.0
        axis = self.serial.axis.to(dtype=dtype, device=device)
        for joint in range(j):
            lift[2 * e + joint, 4 * joint:4 * joint + 3] = axis[joint]
            lift[2 * e + j + joint, 4 * joint + 3] = 1.0
        is_point = torch.ones((2 * e + 2 * j, 1), dtype=dtype, device=device)
        is_point[2 * e:2 * e + j] = 0.0
        self.lift = lift
        self.offset = offset @ self.world_rotation.transpose(0, 1) + is_point * self.world_translation

    @classmethod
    def of(cls, arm: Any, geometry: LinkGeometry, dtype: torch.dtype, device: torch.device) -> "ArmKinematics":
        """The kinematics of ``arm`` with ``geometry``, kept while the arm lives (the last 8 geometries)."""
        per_arm = cls._cache.setdefault(arm, {})
        key = (id(geometry), dtype, torch.device(device))
        if key not in per_arm or per_arm[key][0] is not geometry:
            if len(per_arm) >= 8:  # a few geometries per arm in use at a time; the oldest goes
                per_arm.pop(next(iter(per_arm)))
            per_arm[key] = (geometry, cls(arm, geometry, dtype, torch.device(device)))
        return per_arm[key][1]

    def capsules(self, q: torch.Tensor):
        """``q (M, J)`` -> world ends ``a, b (M, E, 3)``, the chain joints' axes ``w (M, Jc, 3)`` and
        origins ``o (M, Jc, 3)`` (``Jc = J`` without mimic joints).

        From the joint frames of the arm's :class:`~torchpwlfd.robots.SerialKinematics` (seven
        chained 3x3 products) and one fixed transform per capsule (``link_attachments``), not from
        pytorch-kinematics' ``forward_kinematics_tensor``, which composes every frame of the URDF
        (fixed ones, fingers) at every call and dominated the adaptation's time; every point is then
        one row of one matrix product (:meth:`_stack_points`), not a gather of a rotation per capsule."""
        rot, pos = self.serial.joint_frames(q)  # (M, Jc, 3, 3), (M, Jc, 3) in the base frame
        m, j = q.shape[0], self.n_frames
        frames = torch.cat([rot.transpose(-1, -2), pos.unsqueeze(-2)], -2)  # (M, Jc, 4, 3): [R^T; p^T]
        frames = frames.permute(1, 2, 0, 3).reshape(4 * j, 3 * m)
        points = (self.lift @ frames).view(-1, 3) @ self.world_rotation.transpose(0, 1)
        points = points.view(-1, m, 3) + self.offset.unsqueeze(1)  # (K, M, 3) world
        e = self.ends_local.shape[0]
        ends = points[:2 * e].view(e, 2, m, 3).permute(2, 0, 1, 3)  # (M, E, 2, 3)
        w, o = points[2 * e:2 * e + j].transpose(0, 1), points[2 * e + j:].transpose(0, 1)
        return ends[:, :, 0], ends[:, :, 1], w, o


def _box_frame(obstacle: Box, a: torch.Tensor, d: torch.Tensor):
    """Segment starts and directions `(A, X, 3)` in the frame of the box batch `(A,)` (the ends
    turned once, not at every evaluation) and its half extents `(A, 1, 3)`."""
    rot = obstacle.rotation  # (A, 3, 3)
    a_local = torch.einsum("axi,aij->axj", a - obstacle.position.unsqueeze(-2), rot)
    return a_local, torch.einsum("axi,aij->axj", d, rot), obstacle.half_extents.unsqueeze(-2)


def _segment_value(obstacle: Obstacle, a: torch.Tensor, d: torch.Tensor):
    """``s (A, X, S) -> phi(a + s d)``: the value alone, the box in its own frame; the generic
    signed distance otherwise."""
    if isinstance(obstacle, Box):
        a_local, d_local, half = _box_frame(obstacle, a, d)
        return _box_value(a_local, d_local, half)

    def generic(s):
        points = a.unsqueeze(-2) + s.unsqueeze(-1) * d.unsqueeze(-2)  # (A, X, S, 3)
        return obstacle.signed_distance(points.reshape(a.shape[0], -1, 3))[0].reshape(s.shape)

    return generic


def _box_value(a_local: torch.Tensor, d_local: torch.Tensor, half: torch.Tensor):
    """``s (A, X, S) -> phi(a + s d)`` of a box, from the segments in its frame (:func:`_box_frame`)."""
    a_local, d_local, half = a_local.unsqueeze(-2), d_local.unsqueeze(-2), half.unsqueeze(-2)

    def value(s):
        q = (a_local + s.unsqueeze(-1) * d_local).abs() - half
        return _length(q.clamp_min(0)) + q.amax(-1).clamp_max(0)

    return value


def _box_index_tables() -> tuple[tuple[int, ...], tuple[int, ...], tuple[tuple[int, ...], ...]]:
    """The index tables of :func:`_box_tables` as tuples (immutable)."""
    pairs = [(k, m) for k in range(6) for m in range(k + 1, 6)]
    states = [(i, j, k) for i in range(3) for j in range(3) for k in range(3) if (i, j, k) != (0, 0, 0)]
    # choice 0: within, 1: above +h (piece 2 axis), 2: below -h (piece 2 axis + 1)
    patterns = tuple(tuple(2 * axis + choice - 1 if choice else 6 for choice, axis in zip(state, range(3)))
                     for state in states)
    return tuple(k for k, _ in pairs), tuple(m for _, m in pairs), patterns


# constants, not a cache: tuples, turned into tensors where they are used (a few small copies)
_BOX_FIRST, _BOX_SECOND, _BOX_PATTERNS = _box_index_tables()


def _box_tables(dtype: torch.dtype, device: torch.device):
    """The fixed tables of :func:`_box_minimiser`, in ``dtype`` on ``device``: the signs `(6,)` of the
    pieces ``k = (axis, sign)``, the pairs `(15,)`, `(15,)` of pieces that cross, and the 26 outside
    patterns `(3, 26)` (each axis above, below or within the box, not all within) as the piece of
    each axis, 6 (a zero column) for an axis within."""
    sign = torch.tensor([1.0, -1.0] * 3, dtype=dtype, device=device)
    first = torch.tensor(_BOX_FIRST, dtype=torch.long, device=device)
    second = torch.tensor(_BOX_SECOND, dtype=torch.long, device=device)
    patterns = torch.tensor(_BOX_PATTERNS, dtype=torch.long, device=device).T.contiguous()
    return sign, first, second, patterns


def _box_minimiser(a_local: torch.Tensor, d_local: torch.Tensor, half: torch.Tensor):
    """The minimiser ``s* (A, X)`` in ``[0, 1]`` of a box's ``phi(a + s d)`` and the minimum
    ``phi(a + s* d)`` `(A, X)`, in closed form.

    Along the segment every ``q_i = |u_i(s)| - h_i`` is the larger of two affine pieces
    ``l_k(s) = +-u_i(s) - h_i`` (six in all). Between the points where some ``l_k = 0`` the set of
    positive pieces is fixed: none (inside: ``phi = max_k l_k``, piecewise affine, smallest at a
    crossing ``l_k = l_m`` or an end of the interval) or some (``phi^2 = sum`` of their squares,
    a quadratic, smallest at its vertex or an end of the interval). ``phi`` is convex, so its
    minimiser is one of: the ends 0 and 1, the 6 zeros of the pieces, the 15 crossings and the
    vertices of the 26 sets of positive pieces (at most one per axis); the smallest ``phi`` among
    these 49 candidates, evaluated exactly, is the minimum. One evaluation of 49 points in place
    of the 7 rounds of 17 of :func:`_bracket_search`, and exact instead of to ``5e-7``. Gathers and
    elementwise sums, not matrix products: a set's result does not depend on the batch around it."""
    sign, first, second, patterns = _box_tables(a_local.dtype, a_local.device)
    start = a_local.repeat_interleave(2, -1) * sign - half.repeat_interleave(2, -1)  # l_k(0), (A, X, 6)
    slope = d_local.repeat_interleave(2, -1) * sign
    zeros = -start / slope
    crossings = (start.index_select(-1, second) - start.index_select(-1, first)) / \
        (slope.index_select(-1, first) - slope.index_select(-1, second))
    pad = torch.zeros_like(start[..., :1])
    moment, weight = torch.cat([start * slope, pad], -1), torch.cat([slope * slope, pad], -1)  # (A, X, 7)
    pick = lambda v: v.index_select(-1, patterns[0]) + v.index_select(-1, patterns[1]) + v.index_select(-1, patterns[2])
    vertices = -pick(moment) / pick(weight)
    ends = torch.stack([torch.zeros_like(start[..., 0]), torch.ones_like(start[..., 0])], -1)
    # a zero slope (a segment parallel to a face, or a point) has no such candidate: 0 stands in
    s = torch.cat([ends, zeros, crossings, vertices], -1).nan_to_num_(0.0, 0.0, 0.0).clamp_(0.0, 1.0)
    value = _box_value(a_local, d_local, half)(s)
    lowest = value.amin(-1, keepdim=True)
    # a flat minimum (a segment parallel to a face) has many minimisers: the first candidate within
    # _TIE of the minimum, so that rounding (another batch around a set) does not pick another one
    first = (value <= lowest + _TIE * _box_scale(a_local, d_local, half)).to(torch.int8).argmax(-1, keepdim=True)
    return s.gather(-1, first).squeeze(-1), lowest.squeeze(-1)


# relative tie between candidates (and faces): far above the rounding of metre-scale coordinates
# (~1e-15 m) and of paths that differ by their batch, far below any clearance (1e-9 of the scale)
_TIE = 1e-9


def _box_scale(a_local: torch.Tensor, d_local: torch.Tensor, half: torch.Tensor) -> torch.Tensor:
    """`(A, X, 1)`: the size of the coordinates of a box problem (m), for its tie tolerance."""
    return (a_local.abs().amax(-1, keepdim=True) + d_local.abs().amax(-1, keepdim=True) + half.amax(-1, keepdim=True))


def _box_closest(obstacle: Box, a: torch.Tensor, d: torch.Tensor):
    """:func:`_closest_on_segments` of a box: value `(A, X)`, point and outward normal `(A, X, 3)`.

    The normal is the box's gradient at the point (``obstacle.signed_distance``'s), except that
    inside, where faces tie (a closest point on the box's medial axis, as a crossing candidate is),
    the first face within ``_TIE`` of the deepest is taken, and its + side within ``_TIE`` of a
    mid-plane, not whichever rounding favours."""
    a_local, d_local, half = _box_frame(obstacle, a, d)
    s, phi = _box_minimiser(a_local, d_local, half)
    u = a_local + s.unsqueeze(-1) * d_local
    tol = _TIE * _box_scale(a_local, d_local, half)
    # a point on a mid-plane of the box (a crossing of an axis' two pieces: u_i = 0 up to rounding)
    # is as close to both of that axis' faces: the + face within _TIE, not the side rounding picks
    sign = torch.where(u >= -tol, 1.0, -1.0).to(u.dtype)
    q = u.abs() - half
    outside = q.clamp_min(0)
    out_norm = _length(outside).unsqueeze(-1)
    face = (q >= q.amax(-1, keepdim=True) - tol).to(torch.int8).argmax(-1, keepdim=True)
    inside = torch.zeros_like(u).scatter_(-1, face, 1.0) * sign
    local = torch.where(out_norm > tol, outside * sign / out_norm.clamp_min(torch.finfo(u.dtype).tiny), inside)
    normal = torch.einsum("aij,axj->axi", obstacle.rotation, local)
    return phi, a + s.unsqueeze(-1) * d, normal


def _closest_on_segments(obstacle: Obstacle, a: torch.Tensor, b: torch.Tensor):
    """The point of each segment ``a-b`` closest to the obstacle: obstacle batch `(A,)`, ends
    `(A, X, 3)` -> value `(A, X)`, point `(A, X, 3)`, outward normal `(A, X, 3)`. A sphere's is the
    projection of its centre, a box's :func:`_box_minimiser` (both exact); other shapes by a
    bracketing search of the convex ``phi(a + s d)``."""
    d = b - a
    if isinstance(obstacle, Box):
        return _box_closest(obstacle, a, d)
    if isinstance(obstacle, Sphere):
        return _sphere_closest(obstacle, a, d)
    best_s = _bracket_search(_segment_value(obstacle, a, d), torch.zeros_like(a[..., 0]))
    candidates = torch.stack([best_s, torch.zeros_like(best_s), torch.ones_like(best_s)], -1)  # ends: kinks at the caps
    points = a.unsqueeze(-2) + candidates.unsqueeze(-1) * d.unsqueeze(-2)  # (A, X, 3, 3)
    phi, grad = obstacle.signed_distance(points.reshape(a.shape[0], -1, 3))
    phi, grad = phi.reshape(*a.shape[:-1], 3), grad.reshape(*a.shape[:-1], 3, 3)
    best = phi.argmin(-1, keepdim=True)
    pick = lambda v: v.gather(-2, best.unsqueeze(-1).expand(*best.shape, 3)).squeeze(-2)
    return phi.gather(-1, best).squeeze(-1), pick(points), pick(grad)


def _sphere_closest(obstacle: Sphere, a: torch.Tensor, d: torch.Tensor):
    """:func:`_closest_on_segments` of a sphere: ``Sphere.signed_distance`` at the projection of its
    centre (the same fallback normal, ``+x``, for a centre on the segment), in fewer tensor calls."""
    point = a + _sphere_minimiser(obstacle.center, a, d).unsqueeze(-1) * d
    offset = point - obstacle.center.unsqueeze(-2)
    length = _length(offset)
    radius = obstacle.radius.unsqueeze(-1)
    resolved = (length > _DEGENERATE * radius).unsqueeze(-1)
    fallback = torch.zeros_like(offset[:1, :1])
    fallback[..., 0] = 1.0
    normal = torch.where(resolved, offset / torch.where(resolved, length.unsqueeze(-1), torch.ones_like(offset)), fallback)
    return length - radius, point, normal


def _dot(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """``x . y`` over the last (3-long) dim as a batched product: fewer passes than ``(x * y).sum(-1)``."""
    x, y = torch.broadcast_tensors(x, y)
    return (x.unsqueeze(-2) @ y.unsqueeze(-1)).reshape(x.shape[:-1])


def _length(v: torch.Tensor) -> torch.Tensor:
    """``|v|`` over the last dim in one call (``vector_norm``: no square temporary)."""
    return torch.linalg.vector_norm(v, dim=-1)


def _sphere_minimiser(center: torch.Tensor, a: torch.Tensor, d: torch.Tensor) -> torch.Tensor:
    """``s (A, X)``: the projection of ``center (A, 3)`` on the segments ``a + s d`` `(A, X, 3)`,
    clamped to ``[0, 1]`` (0 for a segment of no length)."""
    length2, along = _dot(d, d), _dot(center.unsqueeze(-2) - a, d)
    return torch.where(length2 > 0, along / torch.where(length2 > 0, length2, torch.ones_like(length2)),
                       torch.zeros_like(along)).clamp(0, 1)


def _bracket_search(value, zeros: torch.Tensor) -> torch.Tensor:
    """The minimiser in ``[0, 1]`` of the convex ``value (A, X, S) -> (A, X, S)``, to ``(2 / 16)^7``.

    Each round samples ``_SAMPLES`` evenly spaced points of the bracket in one evaluation; a convex
    function's minimiser lies between the neighbours of the smallest sample, so the bracket shrinks
    by ``2 / (_SAMPLES - 1)`` a round: the accuracy of 30 golden-section steps in 7 batched
    evaluations instead of 31 sequential ones (for the shapes without a closed form)."""
    lo, width = zeros, torch.ones_like(zeros)
    steps = torch.linspace(0.0, 1.0, _SAMPLES, dtype=zeros.dtype, device=zeros.device)
    for _ in range(_ROUNDS):
        s = lo.unsqueeze(-1) + width.unsqueeze(-1) * steps  # (A, X, S)
        k = value(s).argmin(-1)
        h = width / (_SAMPLES - 1)
        hi = s.gather(-1, (k + 1).clamp_max(_SAMPLES - 1).unsqueeze(-1)).squeeze(-1)
        lo = lo + (k - 1).clamp_min(0).to(lo.dtype) * h
        width = hi - lo
    return lo + 0.5 * width


_BOUND_SAMPLES = 5  # points along a segment for the lower bound of :func:`_near_segments`


def _near_segments(obstacle: Obstacle, a: torch.Tensor, b: torch.Tensor, radius: torch.Tensor, cutoff: float):
    """:func:`_closest_on_segments` where a capsule may be closer than ``cutoff`` (m); elsewhere a
    lower bound, which is all the solver needs of a capsule farther than any clearance. A sphere's
    exact distance costs less than any bound: it is exact everywhere. A box's bound is the distance
    to its bounding sphere (:func:`_bounding_sphere_bound`, closed form); other shapes' is ``phi`` at
    ``_BOUND_SAMPLES`` evenly spaced points ``f_i`` of the segment (length ``L``, pieces of length
    ``l = L / 4``) and, a signed distance being 1-Lipschitz, ``min_i (f_i + f_{i+1} - l) / 2`` (the
    lowest a 1-Lipschitz function can dip between two samples), with the lowest sample's point and
    normal (:func:`_sampled_bound`)."""
    if math.isinf(cutoff) or isinstance(obstacle, Sphere):
        return _closest_on_segments(obstacle, a, b)
    if isinstance(obstacle, Box):
        phi, point, normal = _bounding_sphere_bound(obstacle, a, b)
    else:
        phi, point, normal = _sampled_bound(obstacle, a, b)
    near = torch.nonzero(phi - radius < cutoff)  # (K, 2): set, segment
    if near.shape[0]:
        rows, cols = near[:, 0], near[:, 1]
        exact = _closest_on_segments(_rows_of(obstacle, rows, force=True), a[rows, cols].unsqueeze(1), b[rows, cols].unsqueeze(1))
        phi[rows, cols], point[rows, cols], normal[rows, cols] = exact[0][:, 0], exact[1][:, 0], exact[2][:, 0]
    return phi, point, normal


def _near_values(obstacle: Obstacle, a: torch.Tensor, b: torch.Tensor, radius: torch.Tensor, cutoff: float) -> torch.Tensor:
    """The values `(A, X)` of :func:`_near_segments` alone (judging a path needs no point or
    normal): the same closed forms and bounds without the steps that make the normals."""
    d = b - a
    if isinstance(obstacle, Sphere):
        centre = obstacle.center.unsqueeze(-2)
        return _length(a + _sphere_minimiser(obstacle.center, a, d).unsqueeze(-1) * d - centre) - obstacle.radius.unsqueeze(-1)
    if not isinstance(obstacle, Box) or math.isinf(cutoff):
        return _near_segments(obstacle, a, b, radius, cutoff)[0]
    centre, bound_radius = obstacle.bounding_sphere()
    point = a + _sphere_minimiser(centre, a, d).unsqueeze(-1) * d
    phi = _length(point - centre.unsqueeze(-2)) - bound_radius.unsqueeze(-1)
    near = torch.nonzero(phi - radius < cutoff)  # (K, 2): set, segment
    if near.shape[0]:
        rows, cols = near[:, 0], near[:, 1]
        box = _rows_of(obstacle, rows, force=True)
        phi[rows, cols] = _box_minimiser(*_box_frame(box, a[rows, cols].unsqueeze(1), d[rows, cols].unsqueeze(1)))[1][:, 0]
    return phi


def _sampled_bound(obstacle: Obstacle, a: torch.Tensor, b: torch.Tensor):
    """The 1-Lipschitz bound of :func:`_near_segments` from ``_BOUND_SAMPLES`` samples: value
    `(A, X)`, the lowest sample `(A, X, 3)` and the obstacle's normal there."""
    d = b - a
    s = torch.linspace(0.0, 1.0, _BOUND_SAMPLES, dtype=a.dtype, device=a.device).expand(*a.shape[:-1], -1)
    f = _segment_value(obstacle, a, d)(s)  # (A, X, S), values only
    phi = (0.5 * (f[..., 1:] + f[..., :-1] - (_norm(d) / (_BOUND_SAMPLES - 1)).unsqueeze(-1))).amin(-1)
    point = a + s.gather(-1, f.argmin(-1, keepdim=True)) * d  # the lowest sample
    _, normal = obstacle.signed_distance(point)
    return phi, point, normal


def _bounding_sphere_bound(obstacle: Obstacle, a: torch.Tensor, b: torch.Tensor):
    """A lower bound of the obstacle's distance along each segment: the distance `(A, X)` to its
    bounding sphere (which contains it), with the segment's point closest to the sphere and the
    sphere's normal there: the value and gradient of one function, in closed form."""
    centre, radius = obstacle.bounding_sphere()  # (A, 3), (A,)
    d = b - a
    point = a + _sphere_minimiser(centre, a, d).unsqueeze(-1) * d
    offset = point - centre.unsqueeze(-2)
    length = _length(offset)
    normal = offset / length.clamp_min(torch.finfo(a.dtype).tiny).unsqueeze(-1)
    return length - radius.unsqueeze(-1), point, normal


def _distances(kin: ArmKinematics, obstacles: list[Obstacle], q: torch.Tensor, cutoff: float = math.inf,
               gradient: bool = True):
    """``q (A, T, J)``, obstacles of batch `(A,)` -> ``phi (A, O, T)`` m, ``grad (A, O, T, J)`` m/rad
    (None unless ``gradient``: judging a path needs the values alone), closest capsule ``(A, O, T)``;
    exact where ``phi < cutoff`` (see :func:`_near_segments`)."""
    n_set, t_len, j = q.shape
    if not obstacles:
        return q.new_zeros((n_set, 0, t_len)), q.new_zeros((n_set, 0, t_len, j)) if gradient else None, \
            torch.zeros((n_set, 0, t_len), dtype=torch.long, device=q.device)
    a, b, w, o = kin.capsules(q.reshape(-1, j))
    e = a.shape[1]
    a, b = a.reshape(n_set, t_len * e, 3), b.reshape(n_set, t_len * e, 3)
    radius = kin.radius.repeat(t_len)
    phis, grads, links = [], [], []
    for obstacle in obstacles:
        if gradient:
            phi, point, normal = _near_segments(obstacle, a, b, radius, cutoff)
        else:
            phi = _near_values(obstacle, a, b, radius, cutoff)
        phi, link = (phi - radius).reshape(n_set, t_len, e).min(-1)  # (A, T)
        phis.append(phi)
        links.append(link)
        if gradient:
            grads.append(_joint_gradient(kin, link, point, normal, w, o))
    return torch.stack(phis, 1), torch.stack(grads, 1) if gradient else None, torch.stack(links, 1)


def _joint_gradient(kin: ArmKinematics, link: torch.Tensor, point: torch.Tensor, normal: torch.Tensor,
                    w: torch.Tensor, o: torch.Tensor) -> torch.Tensor:
    """``d phi / d q`` `(A, T, J)` of the closest capsules ``link (A, T)`` (the module docstring's
    envelope theorem), from the closest points and normals `(A, T E, 3)` and the chain joints' axes
    `(A T, Jc, 3)`; a mimic joint's column goes to its master (``kin.selection``)."""
    n_set, t_len = link.shape
    j = w.shape[1]
    take = lambda v: v.reshape(n_set, t_len, -1, 3).gather(2, link[..., None, None].expand(n_set, t_len, 1, 3)).squeeze(2)
    point, normal = take(point), take(normal)  # (A, T, 3)
    w_, o_ = w.reshape(n_set, t_len, j, 3), o.reshape(n_set, t_len, j, 3)
    lever = torch.linalg.cross(w_, point.unsqueeze(2) - o_, dim=-1)  # dp/dq_i of a revolute joint
    dp = torch.where(kin.prismatic[:, None], w_, lever)
    grad = (dp @ normal.unsqueeze(-1)).squeeze(-1) * kin.ancestor[link].to(point.dtype)
    return grad if kin.selection is None else grad @ kin.selection


def arm_signed_distances(arm: Any, q: Any, obstacles: Obstacle | Sequence[Obstacle],
                         link_geometry: LinkGeometry | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Signed distance of the arm's body to every obstacle and its gradient in the joints.

    Args:
        arm: a :class:`~torchpwlfd.robots.Arm`.
        q: `(*B, T, J)` joints (rad; m for prismatic joints).
        obstacles: unbatched 3-D :class:`~torchpwlfd.obstacles.Sphere` / ``Box`` / ``Capsule`` (or a list).
        link_geometry: the capsules; default :meth:`LinkGeometry.of_arm`.

    Returns:
        ``phi (*B, O, T)`` m (negative: a link inside the obstacle) and ``grad (*B, O, T, J)`` m/rad,
        in ``q``'s dtype.

    Raises:
        ValueError: ``q`` without `J` joints, batched or 2-D obstacles, unknown links.
    """
    q = arm.check_joints(as_float_tensor(q, "q"))
    if q.dim() < 2:
        raise ValueError(f"q must have shape (*B, T, J), got {tuple(q.shape)}")
    dtype = torch.float64
    obstacles = _check_obstacles(obstacles, 3, dtype, q.device)
    for i, o in enumerate(obstacles):
        if len(o.batch_shape):
            raise ValueError(f"obstacles[{i}] is batched {tuple(o.batch_shape)}; pass unbatched obstacles")
    geometry = link_geometry if link_geometry is not None else _default_geometry(arm)
    kin = ArmKinematics.of(arm, geometry, dtype, q.device)
    flat = q.reshape(-1, *q.shape[-2:]).to(dtype)
    flat_obstacles = [o.expand_flat(torch.Size([flat.shape[0]])) for o in obstacles]
    phi, grad, _ = _distances(kin, flat_obstacles, flat)
    return phi.reshape(*q.shape[:-2], *phi.shape[1:]).to(q.dtype), grad.reshape(*q.shape[:-2], *grad.shape[1:]).to(q.dtype)


_GEOMETRY: "weakref.WeakKeyDictionary[Any, LinkGeometry]" = weakref.WeakKeyDictionary()


def _default_geometry(arm: Any) -> LinkGeometry:
    """:meth:`LinkGeometry.of_arm`, fitted once per arm (reading meshes takes tens of ms)."""
    if arm not in _GEOMETRY:
        _GEOMETRY[arm] = LinkGeometry.of_arm(arm)
    return _GEOMETRY[arm]


def _rows_of(obstacle: Obstacle, rows: torch.Tensor | None, force: bool = False) -> Obstacle:
    """Rows ``rows`` of an obstacle of batch `(N,)` (itself for all of them, unless ``force``)."""
    if rows is None or (not force and rows.shape[0] == obstacle.batch_shape[0]):
        return obstacle
    return type(obstacle)._from_fields({k: v.index_select(0, rows) for k, v in obstacle._fields().items()})
