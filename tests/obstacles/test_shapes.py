"""Obstacle shapes: signed distances against closed forms and finite differences, batching, bad input."""

from __future__ import annotations

import math

import pytest
import torch

from torchpwlfd.obstacles import Box, Capsule, Sphere, signed_distances

EPS = torch.finfo(torch.float64).eps
# the float32 runs of the same comparisons validate the eps-based bounds (the same formula at eps32)
DTYPES = pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["f64", "f32"])


def _points(dim: int, n: int, seed: int, scale: float = 3.0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return (torch.rand((n, dim), generator=g, dtype=torch.float64) * 2 - 1) * scale


def _random_quaternion(seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    q = torch.randn(4, generator=g, dtype=torch.float64)
    return q / q.norm()


@DTYPES
def test_sphere_matches_the_closed_form(dtype):
    c = torch.tensor([0.5, -1.0, 2.0], dtype=dtype)
    s = Sphere(c, 1.5)
    x = _points(3, 200, 0).to(dtype)
    phi, grad = s.signed_distance(x)
    expected = (x - c).norm(dim=-1) - 1.5
    # a few roundings of numbers of size ~5 on both sides: c x n x eps(dtype) x scale, 50 x eps x 5
    # (c n = 50 covers the difference, 3-term norm, sqrt and subtraction of both paths), cond 1;
    # validated in float32 (f32). A radius or centre off by 1e-9 m would show in float64.
    e = torch.finfo(dtype).eps
    assert torch.allclose(phi, expected, atol=50 * e * 5, rtol=0)
    assert torch.allclose(grad, (x - c) / (x - c).norm(dim=-1, keepdim=True), atol=50 * e, rtol=0)


def test_box_2d_matches_the_rectangle_distance_computed_by_sampling_its_boundary():
    # independent oracle: the distance to a densely sampled boundary, signed by an inside test
    h = torch.tensor([1.0, 0.5], dtype=torch.float64)
    c = torch.tensor([0.3, -0.2], dtype=torch.float64)
    angle = 0.7
    box = Box(h, c, angle=angle)
    n = 4000
    u = torch.linspace(-1, 1, n, dtype=torch.float64)
    edges = torch.cat([torch.stack([u * h[0], torch.full_like(u, s * h[1])], -1) for s in (-1, 1)]
                      + [torch.stack([torch.full_like(u, s * h[0]), u * h[1]], -1) for s in (-1, 1)])
    rot = torch.tensor([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]], dtype=torch.float64)
    boundary = edges @ rot.T + c
    x = _points(2, 300, 1, scale=2.5)
    local = (x - c) @ rot
    inside = (local.abs() <= h).all(-1)
    oracle = torch.cdist(x, boundary).min(-1).values * torch.where(inside, -1.0, 1.0).to(torch.float64)
    phi, _ = box.signed_distance(x)
    # the sampled boundary is off the true one by at most half a sample spacing (2 / n of a side)
    assert torch.allclose(phi, oracle, atol=2 * float(h.max()) / n, rtol=0)


@DTYPES
def test_box_3d_outside_and_inside_closed_forms(dtype):
    q = _random_quaternion(3)
    box = Box([0.2, 0.3, 0.4], [1.0, 2.0, 3.0], q).to(dtype=dtype)
    rot = box.rotation
    # the point is built by a rotation and a shift to ~3 m and taken back by the box: c x n x
    # eps(dtype) x scale with c n = 100 (two 3 x 3 rotations, the shifts, the norm), scale ~1 m
    # after the cancellation of the 3 m shift (3 eps each); validated in float32 (f32)
    e = torch.finfo(dtype).eps
    # a point beyond a corner: distance = norm of the corner offset
    offset = torch.tensor([0.1, -0.2, 0.3], dtype=dtype)
    corner = torch.tensor([0.2, -0.3, 0.4], dtype=dtype)
    x = (rot @ (corner + offset) + box.position).unsqueeze(0)
    phi, grad = box.signed_distance(x)
    assert abs(float(phi[0]) - float(offset.norm())) < 100 * e
    assert torch.allclose(grad[0], rot @ (offset / offset.norm()), atol=100 * e)
    # a point inside, nearest the +z face
    x = (rot @ torch.tensor([0.05, 0.0, 0.35], dtype=dtype) + box.position).unsqueeze(0)
    phi, grad = box.signed_distance(x)
    assert abs(float(phi[0]) + 0.05) < 100 * e
    assert torch.allclose(grad[0], rot[:, 2], atol=100 * e)


def test_capsule_matches_the_segment_distance():
    a = torch.tensor([0.0, 0.0, 0.0], dtype=torch.float64)
    b = torch.tensor([1.0, 2.0, -1.0], dtype=torch.float64)
    cap = Capsule(a, b, 0.3)
    x = _points(3, 200, 4)
    s = torch.linspace(0, 1, 20001, dtype=torch.float64)
    segment = a + s[:, None] * (b - a)
    oracle = torch.cdist(x, segment).min(-1).values - 0.3
    phi, _ = cap.signed_distance(x)
    # sampled segment: off by at most half a spacing |b - a| / 20000
    assert torch.allclose(phi, oracle, atol=float((b - a).norm()) / 20000, rtol=0)


@pytest.mark.parametrize("make", [
    lambda: Sphere([0.2, -0.1], 0.7),
    lambda: Sphere([0.2, -0.1, 0.3], 0.7),
    lambda: Box([0.5, 0.8], [0.1, 0.2], angle=0.4),
    lambda: Box([0.5, 0.8, 0.3], [0.1, 0.2, -0.1], _random_quaternion(5)),
    lambda: Capsule([0.0, 0.0], [1.0, 0.5], 0.25),
    lambda: Capsule([0.0, 0.0, 0.1], [1.0, 0.5, -0.3], 0.25),
], ids=["sphere2", "sphere3", "box2", "box3", "capsule2", "capsule3"])
def test_gradient_matches_central_differences(make):
    obstacle = make()
    x = _points(obstacle.dim, 100, 6, scale=2.0)
    phi, grad = obstacle.signed_distance(x)
    h = 1e-6
    fd = torch.stack([(obstacle.signed_distance(x + h * e)[0] - obstacle.signed_distance(x - h * e)[0]) / (2 * h)
                      for e in torch.eye(obstacle.dim, dtype=torch.float64)], -1)
    # away from the kinks (medial planes of a box, its edges): central differences err by
    # ~h^2 curvature + eps / h ~ 1e-10; points within 10 h of a kink are excluded
    smooth = (fd.norm(dim=-1) - 1).abs() < 1e-6
    assert int(smooth.sum()) > 80
    assert torch.allclose(grad[smooth], fd[smooth], atol=1e-7)
    # unit gradients: a normalised difference, a few roundings of unit-size terms (c n = 100,
    # cond 1, scale 1); validated in float32 on the same points at 100 eps32
    assert torch.allclose(grad.norm(dim=-1), torch.ones_like(phi), atol=100 * EPS)
    grad32 = obstacle.to(dtype=torch.float32).signed_distance(x.float())[1]
    assert torch.allclose(grad32.norm(dim=-1), torch.ones_like(phi, dtype=torch.float32), atol=100 * torch.finfo(torch.float32).eps)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_batches_broadcast_and_equal_a_loop(dtype):
    g = torch.Generator().manual_seed(7)
    centers = torch.randn((4, 3, 2), generator=g, dtype=torch.float64).to(dtype)
    radii = (torch.rand((4, 3), generator=g, dtype=torch.float64) + 0.1).to(dtype)
    spheres = Sphere(centers, radii)
    assert spheres.batch_shape == (4, 3)
    x = torch.randn((4, 3, 10, 2), generator=g, dtype=torch.float64).to(dtype)
    phi, grad = spheres.signed_distance(x)
    # batch vs loop reduce the 2-term norms in other layouts (other vector kernels on another
    # CPU): no bit-for-bit claim. |x - c| - r and (x - c) / |x - c|: a difference, a 2-term norm,
    # a sqrt, a subtraction or division: c x n x eps(dtype) x scale with 2 paths x 4 x n = 4
    # and scale |x - c| + r (1 for the unit gradient). Float32 (the second parameter) validates
    # it at eps32; a centre or radius from the wrong batch member is O(0.1) off.
    e = torch.finfo(dtype).eps
    tol_phi = 2 * 4 * 4 * e * float((x - centers.unsqueeze(-2)).norm(dim=-1).max() + radii.max())
    tol_grad = 2 * 4 * 4 * e
    for i in range(4):
        for j in range(3):
            p, q = Sphere(centers[i, j], radii[i, j]).signed_distance(x[i, j])
            assert torch.allclose(phi[i, j], p, atol=tol_phi, rtol=0) and torch.allclose(grad[i, j], q, atol=tol_grad, rtol=0)
    # an unbatched box against batched points, and a list of obstacles stacked on a new axis
    box = Box([0.5, 0.5], [0.0, 0.0], angle=0.1)
    phi_b, _ = box.signed_distance(x)
    assert phi_b.shape == (4, 3, 10)
    both, grads = signed_distances([spheres, box], x)
    assert both.shape == (4, 3, 2, 10) and grads.shape == (4, 3, 2, 10, 2)
    assert torch.equal(both[:, :, 0], phi) and torch.equal(both[:, :, 1], phi_b)  # signed_distances calls the same signed_distance on the same x, then stacks


def test_degenerate_points_get_a_unit_gradient():
    s = Sphere([1.0, 2.0], 0.5)
    _, grad = s.signed_distance(torch.tensor([[1.0, 2.0]], dtype=torch.float64))
    assert torch.equal(grad, torch.tensor([[1.0, 0.0]], dtype=torch.float64))  # the fallback unit vector, a constant: no arithmetic
    cap = Capsule([0.0, 0.0, 0.0], [0.0, 0.0, 1.0], 0.2)
    _, grad = cap.signed_distance(torch.tensor([[0.0, 0.0, 0.5]], dtype=torch.float64))
    assert abs(float(grad.norm()) - 1) < 10 * EPS and abs(float(grad[0, 2])) < 10 * EPS


@pytest.mark.parametrize("make, match", [
    (lambda: Sphere([0.0, 0.0], -1.0), "radius must be positive"),
    (lambda: Sphere([0.0, 0.0], 0.0), "radius must be positive"),
    (lambda: Sphere([0.0, 0.0, 0.0, 0.0], 1.0), "center must have shape"),
    (lambda: Sphere([0.0, float("nan")], 1.0), "center"),
    (lambda: Box([1.0, 1.0, 1.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 2.0]), "quaternion must be unit"),
    (lambda: Box([1.0, 1.0], [0.0, 0.0], [0.0, 0.0, 0.0, 1.0]), "quaternion is for 3-D"),
    (lambda: Box([1.0, 1.0, 1.0], [0.0, 0.0, 0.0], angle=0.3), "angle is for 2-D"),
    (lambda: Box([1.0, -1.0], [0.0, 0.0]), "half_extents must be positive"),
    (lambda: Box([1.0, 1.0, 1.0], [0.0, 0.0]), "same last dimension"),
    (lambda: Capsule([0.0, 0.0], [1.0, 0.0, 0.0], 0.1), "same dimension"),
    (lambda: Sphere(torch.zeros(3, 2), torch.ones(4)), "do not broadcast"),
])
def test_bad_input_names_the_argument(make, match):
    with pytest.raises(ValueError, match=match):
        make()


@DTYPES
@pytest.mark.parametrize("dim", [2, 3])
def test_sphere_distance_of_a_large_batch_equals_signed_distance(dim, dtype):
    # the solver's layout, paths (A, 1, T, P) against centres (A, O, P), large enough to take the
    # value-only fast path (cdist) and the coordinate-wise one (centres broadcast over sets)
    g = torch.Generator().manual_seed(5)
    a, o, t = 64, 3, 400
    x = (torch.randn((a, 1, t, dim), generator=g, dtype=torch.float64) * 3).to(dtype)
    for centre in (torch.randn((a, o, dim), generator=g, dtype=torch.float64),
                   torch.randn((o, dim), generator=g, dtype=torch.float64)):
        sphere = Sphere(centre, torch.rand(centre.shape[:-1], generator=g, dtype=torch.float64) + 0.1).to(dtype=dtype)
        expected = sphere.signed_distance(x)[0]
        got = sphere.distance(x)
        assert got.shape == expected.shape == (a, o, t)
        # the same |x - c| - r summed in another order (cdist expands |x|^2 - 2 x.c + |c|^2):
        # a few roundings of lengths ~10, c x n x eps(dtype) x scale = 50 x eps x 10; validated
        # in float32 (f32)
        assert torch.allclose(got, expected, atol=50 * torch.finfo(dtype).eps * 10, rtol=0)
