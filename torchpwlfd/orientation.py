"""Orientation conventions and rotation-manifold maths.

**Convention: quaternions are xyzw** (scalar last) everywhere in torchpwlfd, as in roma, SciPy and
PyBullet. pytorch-kinematics uses wxyz; convert only at that boundary with :func:`xyzw_to_wxyz` /
:func:`wxyz_to_xyzw`. Rotation vectors (axis times angle, radians) are the tangent space used to
learn and correct orientations: ``r = log(q_ref^-1 q)`` and ``q = q_ref exp(r)``.

The maths is roma's (tiny, torch-only, xyzw, differentiable, small-angle safe); this module adds
the conventions and the batching the primitives need.
"""

from __future__ import annotations

import roma
import torch

__all__ = [
    "xyzw_to_wxyz",
    "wxyz_to_xyzw",
    "quaternion_multiply",
    "quaternion_inverse",
    "quaternion_log",
    "quaternion_exp",
    "relative_rotation_vector",
    "compose_rotation_vector",
    "geodesic_distance",
    "make_sign_continuous",
    "quaternion_to_matrix",
    "matrix_to_quaternion",
    "heading_to_direction",
    "direction_to_heading",
    "identity_quaternion",
]


def xyzw_to_wxyz(q: torch.Tensor) -> torch.Tensor:
    """`(..., 4)` xyzw -> `(..., 4)` wxyz (pytorch-kinematics' convention)."""
    return torch.cat([q[..., 3:], q[..., :3]], dim=-1)


def wxyz_to_xyzw(q: torch.Tensor) -> torch.Tensor:
    """`(..., 4)` wxyz -> `(..., 4)` xyzw."""
    return torch.cat([q[..., 1:], q[..., :1]], dim=-1)


def identity_quaternion(shape: tuple[int, ...] = (), **tensor_kwargs) -> torch.Tensor:
    """Identity rotation(s) `(*shape, 4)` xyzw."""
    q = torch.zeros(*shape, 4, **tensor_kwargs)
    q[..., 3] = 1
    return q


def quaternion_multiply(p: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """Hamilton product ``p q`` of `(..., 4)` xyzw quaternions (broadcasting); rotation ``p`` after ``q``."""
    p, q = torch.broadcast_tensors(p, q)
    return roma.quat_product(p, q)


def quaternion_inverse(q: torch.Tensor) -> torch.Tensor:
    """Inverse of unit quaternions `(..., 4)` xyzw (the conjugate)."""
    return roma.quat_conjugation(q)


def quaternion_log(q: torch.Tensor) -> torch.Tensor:
    """Unit quaternion `(..., 4)` xyzw -> rotation vector `(..., 3)`, angle in [0, pi] (shortest arc)."""
    return roma.unitquat_to_rotvec(q, shortest_arc=True)


def quaternion_exp(r: torch.Tensor) -> torch.Tensor:
    """Rotation vector `(..., 3)` radians -> unit quaternion `(..., 4)` xyzw."""
    return roma.rotvec_to_unitquat(r)


def relative_rotation_vector(q_from: torch.Tensor, q_to: torch.Tensor) -> torch.Tensor:
    """``log(q_from^-1 q_to)`` `(..., 3)`: the body-frame rotation taking ``q_from`` to ``q_to``."""
    return quaternion_log(quaternion_multiply(quaternion_inverse(q_from), q_to))


def compose_rotation_vector(q: torch.Tensor, r: torch.Tensor) -> torch.Tensor:
    """``q exp(r)`` `(..., 4)` xyzw: rotate ``q`` by the body-frame rotation vector ``r`` `(..., 3)`."""
    return quaternion_multiply(q, quaternion_exp(r))


def geodesic_distance(q1: torch.Tensor, q2: torch.Tensor) -> torch.Tensor:
    """Angle in radians `(...)` between the rotations of unit quaternions ``q1`` and ``q2`` (sign-blind)."""
    q1, q2 = torch.broadcast_tensors(q1, q2)
    return roma.unitquat_geodesic_distance(q1, q2)


def make_sign_continuous(q: torch.Tensor, dim: int = -2) -> torch.Tensor:
    """Flip quaternions along a sequence so consecutive ones have a non-negative dot product.

    ``q`` and ``-q`` are the same rotation; a recorded sequence may jump between them. Flipping
    ``q_j`` where ``<q_j, q_{j-1}> < 0`` (cumulatively) removes the jumps; the first element's
    sign is kept.

    Args:
        q: `(..., N, 4)` xyzw quaternions, the sequence along ``dim``.
        dim: the sequence dimension (default -2).

    Returns:
        `(..., N, 4)` a new tensor; ``q`` is not modified.
    """
    q = q.movedim(dim, -2)
    if q.shape[-2] < 2:
        return q.clone().movedim(-2, dim)
    dots = (q[..., 1:, :] * q[..., :-1, :]).sum(-1)
    flips = (dots < 0).to(torch.int64)
    parity = torch.cumsum(flips, dim=-1) % 2
    sign = torch.cat([torch.ones_like(parity[..., :1]), 1 - 2 * parity], dim=-1).to(q.dtype)
    return (q * sign.unsqueeze(-1)).movedim(-2, dim)


def quaternion_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """`(..., 4)` xyzw -> `(..., 3, 3)` rotation matrices."""
    return roma.unitquat_to_rotmat(q)


def matrix_to_quaternion(R: torch.Tensor) -> torch.Tensor:
    """`(..., 3, 3)` rotation matrices -> `(..., 4)` xyzw unit quaternions."""
    return roma.rotmat_to_unitquat(R)


def heading_to_direction(angle: torch.Tensor) -> torch.Tensor:
    """2D heading angles `(...)` radians (from the x axis, counter-clockwise) -> unit directions `(..., 2)`."""
    return torch.stack([torch.cos(angle), torch.sin(angle)], dim=-1)


def direction_to_heading(direction: torch.Tensor) -> torch.Tensor:
    """2D directions `(..., 2)` -> heading angles `(...)` in (-pi, pi]."""
    return torch.atan2(direction[..., 1], direction[..., 0])
