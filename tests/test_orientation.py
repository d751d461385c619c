"""Orientation maths: conventions (xyzw vs wxyz), quaternion algebra against SciPy and
pytorch-kinematics, log/exp and the relative/compose pair, gradients by gradcheck in float64,
sign continuity against a loop, headings."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation
from torch.autograd import gradcheck

from torchpwlfd.orientation import (
    compose_rotation_vector,
    direction_to_heading,
    geodesic_distance,
    heading_to_direction,
    identity_quaternion,
    make_sign_continuous,
    matrix_to_quaternion,
    quaternion_exp,
    quaternion_inverse,
    quaternion_log,
    quaternion_multiply,
    quaternion_to_matrix,
    relative_rotation_vector,
    wxyz_to_xyzw,
    xyzw_to_wxyz,
)

from conftest import rounding_tol

F64 = torch.float64


def random_quaternions(n: int, seed: int) -> torch.Tensor:
    """`(n, 4)` uniformly random unit quaternions, xyzw, either sign."""
    q = torch.randn(n, 4, generator=torch.Generator().manual_seed(seed), dtype=F64)
    return q / q.norm(dim=-1, keepdim=True)


def rotation_vectors(n: int, seed: int, low: float, high: float) -> torch.Tensor:
    """`(n, 3)` random axes with angles uniform in [low, high] radians."""
    g = torch.Generator().manual_seed(seed)
    axis = torch.randn(n, 3, generator=g, dtype=F64)
    angle = low + (high - low) * torch.rand(n, 1, generator=g, dtype=F64)
    return axis / axis.norm(dim=-1, keepdim=True) * angle


def same_rotation(q1: torch.Tensor, q2: torch.Tensor, atol: float | None = None) -> None:
    """q1 == +-q2 entrywise (the same rotation); by default to the rounding of two computations of
    unit quaternions (a few products, a square root and a division each)."""
    atol = rounding_tol(1.0, n=16, paths=2) if atol is None else atol
    sign = torch.where((q1 * q2).sum(-1, keepdim=True) < 0, -1.0, 1.0).to(q1.dtype)
    torch.testing.assert_close(q1, sign * q2, rtol=0, atol=atol)


# --- conventions ------------------------------------------------------------------------------


def test_xyzw_wxyz_round_trip_and_layout():
    q = random_quaternions(50, 1).reshape(5, 10, 4)
    wxyz = xyzw_to_wxyz(q)
    torch.testing.assert_close(wxyz[..., 0], q[..., 3], rtol=0, atol=0)  # permutations: no arithmetic
    torch.testing.assert_close(wxyz[..., 1:], q[..., :3], rtol=0, atol=0)  # as above
    torch.testing.assert_close(wxyz_to_xyzw(wxyz), q, rtol=0, atol=0)  # as above
    torch.testing.assert_close(xyzw_to_wxyz(wxyz_to_xyzw(q)), q, rtol=0, atol=0)  # as above


def test_identity_quaternion():
    q = identity_quaternion((2, 3), dtype=F64)
    assert q.shape == (2, 3, 4)
    torch.testing.assert_close(q, torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=F64).expand(2, 3, 4), rtol=0, atol=0)  # exact constants
    torch.testing.assert_close(quaternion_to_matrix(q), torch.eye(3, dtype=F64).expand(2, 3, 3, 3), rtol=0, atol=0)  # 0s and 1s: exact


def test_matrix_matches_scipy_and_pytorch_kinematics_through_the_convention_boundary():
    import pytorch_kinematics as pk

    q = random_quaternions(64, 2)
    ours = quaternion_to_matrix(q)
    scipy = torch.from_numpy(Rotation.from_quat(q.numpy()).as_matrix())  # SciPy: xyzw
    pk_matrix = pk.quaternion_to_matrix(xyzw_to_wxyz(q))  # pytorch-kinematics: wxyz
    # each entry a few products of unit components, in each library
    torch.testing.assert_close(ours, scipy, rtol=0, atol=rounding_tol(1.0, n=8, paths=2))
    torch.testing.assert_close(ours, pk_matrix, rtol=0, atol=rounding_tol(1.0, n=8, paths=2))
    # the opposite direction, and the wrong convention is really wrong
    same_rotation(matrix_to_quaternion(ours), q)
    same_rotation(wxyz_to_xyzw(pk.matrix_to_quaternion(ours)), q)
    assert (quaternion_to_matrix(xyzw_to_wxyz(q)) - ours).abs().max() > 0.1


# --- algebra against SciPy --------------------------------------------------------------------


def test_multiply_and_inverse_match_scipy():
    p, q = random_quaternions(64, 3), random_quaternions(64, 4)
    ours = quaternion_multiply(p, q)
    scipy = (Rotation.from_quat(p.numpy()) * Rotation.from_quat(q.numpy())).as_quat()
    same_rotation(ours, torch.from_numpy(scipy))
    # the Hamilton product itself, not only its rotation: p q has the closed form below
    pv, pw, qv, qw = p[:, :3], p[:, 3:], q[:, :3], q[:, 3:]
    closed = torch.cat([pw * qv + qw * pv + torch.cross(pv, qv, dim=-1), pw * qw - (pv * qv).sum(-1, keepdim=True)], -1)
    torch.testing.assert_close(ours, closed, rtol=0, atol=rounding_tol(1.0, n=8, paths=2))  # the same 4-term sums
    same_rotation(quaternion_multiply(q, quaternion_inverse(q)), identity_quaternion((64,), dtype=F64))
    torch.testing.assert_close(quaternion_to_matrix(quaternion_inverse(q)), quaternion_to_matrix(q).mT, rtol=0, atol=rounding_tol(1.0, n=8, paths=2))  # as above


def test_multiply_broadcasts():
    p = random_quaternions(3, 5).reshape(3, 1, 4)
    q = random_quaternions(4, 6).reshape(1, 4, 4)
    out = quaternion_multiply(p, q)
    assert out.shape == (3, 4, 4)
    for i in range(3):
        for j in range(4):
            torch.testing.assert_close(out[i, j], quaternion_multiply(p[i, 0], q[0, j]), rtol=0, atol=0)  # broadcast: the same elementwise ops


def test_exp_and_log_match_scipy():
    r = rotation_vectors(100, 7, 0.0, math.pi - 1e-3)
    q = quaternion_exp(r)
    torch.testing.assert_close(q.norm(dim=-1), torch.ones(100, dtype=F64), rtol=0, atol=rounding_tol(1.0, n=2))  # (sin, cos) of one angle
    same_rotation(q, torch.from_numpy(Rotation.from_rotvec(r.numpy()).as_quat()))
    # atan2 back to an angle of up to pi: a few roundings of pi, for exp and for log
    torch.testing.assert_close(quaternion_log(q), r, rtol=0, atol=rounding_tol(math.pi, n=8, paths=2))
    # the shortest arc: log(-q) is log(q), angle in [0, pi]
    torch.testing.assert_close(quaternion_log(-q), r, rtol=0, atol=rounding_tol(math.pi, n=8, paths=2))
    qa = random_quaternions(100, 8)
    torch.testing.assert_close(quaternion_log(qa), torch.from_numpy(Rotation.from_quat(qa.numpy()).as_rotvec()),
                               rtol=0, atol=rounding_tol(math.pi, n=8, paths=2))  # as above, ours and SciPy's
    assert float(quaternion_log(qa).norm(dim=-1).max()) <= math.pi + rounding_tol(math.pi, n=8)


@pytest.mark.parametrize("angle", [0.0, 1e-12, 1e-8, 1e-4])
def test_small_angles(angle):
    r = rotation_vectors(10, 9, angle, angle)
    q = quaternion_exp(r)
    # exp(r) = (sin(|r|/2) r/|r|, cos(|r|/2)); for small |r| (r/2, 1 - |r|^2/8) to O(|r|^3)
    torch.testing.assert_close(q[:, :3], r / 2, rtol=1e-8, atol=1e-300)
    # the round trip is relatively exact at any size (no cancellation in the small-angle branch)
    torch.testing.assert_close(quaternion_log(q), r, rtol=rounding_tol(n=8, paths=2), atol=1e-300)
    assert torch.isfinite(q).all()


def test_relative_and_compose_are_inverse_and_match_scipy():
    q1, q2 = random_quaternions(64, 10), random_quaternions(64, 11)
    r = relative_rotation_vector(q1, q2)
    scipy = (Rotation.from_quat(q1.numpy()).inv() * Rotation.from_quat(q2.numpy())).as_rotvec()
    torch.testing.assert_close(r, torch.from_numpy(scipy), rtol=0, atol=rounding_tol(math.pi, n=8, paths=2))  # angles up to pi, two libraries
    same_rotation(compose_rotation_vector(q1, r), q2)
    delta = rotation_vectors(64, 12, 0.0, 3.0)
    # exp, a product, a product and log: each a few roundings of the angle (up to 3)
    torch.testing.assert_close(relative_rotation_vector(q1, compose_rotation_vector(q1, delta)), delta, rtol=0,
                               atol=rounding_tol(math.pi, n=32, paths=2))


def test_geodesic_distance_closed_form():
    q1, q2 = random_quaternions(64, 13), random_quaternions(64, 14)
    dot = (q1 * q2).sum(-1).abs().clamp(max=1.0)
    closed = 2 * torch.acos(dot)
    torch.testing.assert_close(geodesic_distance(q1, q2), closed, rtol=0, atol=1e-7)  # acos near 1 loses digits
    torch.testing.assert_close(geodesic_distance(q1, q2), relative_rotation_vector(q1, q2).norm(dim=-1), rtol=0, atol=rounding_tol(math.pi, n=8, paths=2))  # atan2 both
    torch.testing.assert_close(geodesic_distance(q1, -q1), torch.zeros(64, dtype=F64), rtol=0, atol=1e-7)


# --- gradients --------------------------------------------------------------------------------


def _unit_w_positive(n, seed, low, high):
    """Unit quaternions with angles in [low, high] (w > 0: away from the shortest-arc switch at pi)."""
    return quaternion_exp(rotation_vectors(n, seed, low, high))


@pytest.mark.parametrize("low, high", [(0.1, 3.0), (1e-7, 1e-5)])
def test_gradcheck_log_and_exp(low, high):
    r = rotation_vectors(6, 20, low, high).requires_grad_(True)
    assert gradcheck(quaternion_exp, (r,), eps=1e-6, atol=1e-8)
    q = _unit_w_positive(6, 21, low, high).requires_grad_(True)
    assert gradcheck(quaternion_log, (q,), eps=1e-6, atol=1e-8)


def test_gradcheck_at_the_identity():
    assert gradcheck(quaternion_exp, (torch.zeros(2, 3, dtype=F64, requires_grad=True),), eps=1e-6, atol=1e-8)
    assert gradcheck(quaternion_log, (identity_quaternion((2,), dtype=F64).requires_grad_(True),), eps=1e-6, atol=1e-8)


def test_gradcheck_relative_and_compose():
    q1 = _unit_w_positive(5, 22, 0.1, 2.0).requires_grad_(True)
    delta = rotation_vectors(5, 23, 0.2, 2.5)
    q2 = compose_rotation_vector(q1.detach(), delta).requires_grad_(True)  # relative angle <= 2.5 < pi
    assert gradcheck(relative_rotation_vector, (q1, q2), eps=1e-6, atol=1e-8)
    r = rotation_vectors(5, 24, 0.1, 3.0).requires_grad_(True)
    assert gradcheck(compose_rotation_vector, (q1, r), eps=1e-6, atol=1e-8)


def test_gradient_of_exp_has_the_closed_form_at_zero():
    # d exp(r) / d r at r = 0 is [I/2; 0]
    jac = torch.autograd.functional.jacobian(quaternion_exp, torch.zeros(3, dtype=F64))
    torch.testing.assert_close(jac, torch.cat([0.5 * torch.eye(3, dtype=F64), torch.zeros(1, 3, dtype=F64)]), rtol=0,
                               atol=rounding_tol(0.5, n=8))  # autograd of the small-angle series at 0


# --- sign continuity ------------------------------------------------------------------------------


def sign_continuous_loop(q: np.ndarray) -> np.ndarray:
    out = q.copy()
    for j in range(1, len(out)):
        if np.dot(out[j], out[j - 1]) < 0:
            out[j] = -out[j]
    return out


def flipped_sequence(n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """A smooth rotation sequence `(n, 4)` and a copy with random sign flips."""
    t = torch.linspace(0, 1, n, dtype=F64)
    smooth = quaternion_exp(torch.stack([2 * t, torch.sin(3 * t), 0.5 * t], -1))
    flips = torch.rand(n, generator=torch.Generator().manual_seed(seed), dtype=F64) < 0.3
    return smooth, torch.where(flips.unsqueeze(-1), -smooth, smooth)


def test_make_sign_continuous_matches_a_loop_and_removes_every_jump():
    smooth, flipped = flipped_sequence(200, 30)
    raw = flipped.clone()
    out = make_sign_continuous(flipped)
    torch.testing.assert_close(flipped, raw, rtol=0, atol=0)  # the input is not modified
    np.testing.assert_array_equal(out.numpy(), sign_continuous_loop(flipped.numpy()))
    assert float((out[1:] * out[:-1]).sum(-1).min()) > 0
    same_rotation(out, flipped, atol=0)  # every element is +-itself
    sign = 1.0 if float(flipped[0] @ smooth[0]) > 0 else -1.0
    torch.testing.assert_close(out, sign * smooth, rtol=0, atol=0)  # the first element's sign is kept


def test_make_sign_continuous_batch_and_dim_vs_loop():
    seqs = torch.stack([flipped_sequence(50, s)[1] for s in range(6)]).reshape(2, 3, 50, 4)
    out = make_sign_continuous(seqs)  # dim=-2
    for i in range(2):
        for j in range(3):
            torch.testing.assert_close(out[i, j], make_sign_continuous(seqs[i, j]), rtol=0, atol=0)  # sign flips: exact
    moved = make_sign_continuous(seqs.movedim(2, 0), dim=0)  # (50, 2, 3, 4), sequence along dim 0
    torch.testing.assert_close(moved.movedim(0, 2), out, rtol=0, atol=0)  # sign flips: exact


@pytest.mark.parametrize("n", [0, 1])
def test_make_sign_continuous_short_sequences(n):
    q = -random_quaternions(max(n, 1), 31)[:n]
    out = make_sign_continuous(q)
    torch.testing.assert_close(out, q, rtol=0, atol=0)  # nothing to flip: returned as given
    assert out.data_ptr() != q.data_ptr() or n == 0


# --- headings ----------------------------------------------------------------------------------


def test_heading_direction_round_trip_and_values():
    angles = torch.linspace(-math.pi, math.pi, 41, dtype=F64)[1:]  # (-pi, pi]
    d = heading_to_direction(angles)
    # (cos, sin) of one angle, and atan2 back: a few roundings of 1 and of pi
    torch.testing.assert_close(d.norm(dim=-1), torch.ones(40, dtype=F64), rtol=0, atol=rounding_tol(1.0, n=2))
    torch.testing.assert_close(direction_to_heading(d), angles, rtol=0, atol=rounding_tol(math.pi, n=2, paths=2))
    torch.testing.assert_close(heading_to_direction(torch.tensor(math.pi / 2, dtype=F64)),
                               torch.tensor([0.0, 1.0], dtype=F64), rtol=0, atol=rounding_tol(1.0))  # cos(fl(pi / 2)) = 6e-17
    # any length, and batched
    v = torch.tensor([[[3.0, 3.0], [-2.0, 0.0]], [[0.0, -5.0], [1.0, -1.0]]], dtype=F64)
    expected = torch.tensor([[math.pi / 4, math.pi], [-math.pi / 2, -math.pi / 4]], dtype=F64)
    torch.testing.assert_close(direction_to_heading(v), expected, rtol=0, atol=rounding_tol(math.pi, paths=2))  # atan2, once
    assert heading_to_direction(expected).shape == (2, 2, 2)


def test_heading_is_a_rotation_about_z():
    """A 2D heading of theta is the rotation about z by theta applied to the x axis."""
    theta = torch.linspace(-3, 3, 13, dtype=F64)
    q = quaternion_exp(torch.stack([torch.zeros_like(theta), torch.zeros_like(theta), theta], -1))
    x_axis = quaternion_to_matrix(q)[..., :2, 0]
    torch.testing.assert_close(heading_to_direction(theta), x_axis, rtol=0, atol=rounding_tol(1.0, n=8, paths=2))  # (cos, sin) vs exp then matrix
