"""Closed forms behind the whole-arm distances (torchpwlfd.obstacles.arm_distance): a box's and a
sphere's closest points on segments against dense sampling and the bracketing search, the
result independent of the batch around it, and the stretched arm's reach against random postures."""

from __future__ import annotations

import math

import pytest
import torch

import torchpwlfd as tp
from torchpwlfd.obstacles import Box, Sphere

pytestmark = pytest.mark.usefixtures("one_torch_thread")

EPS = torch.finfo(torch.float64).eps
N_DENSE = 20001  # samples of each segment for the oracle


DTYPES = pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["f64", "f32"])


def _segments(seed: int, n: int = 600, dtype: torch.dtype = torch.float64):
    """Random segments `(1, n, 3)` around a pillar, a quarter crossing it, some parallel to its faces
    (one coordinate of ``b - a`` zeroed in its frame), some of no length; drawn in float64, then
    cast to ``dtype`` (the float32 runs validate the eps-based bounds)."""
    g = torch.Generator().manual_seed(seed)
    box = Box(torch.tensor([[0.03, 0.02, 0.1]], dtype=torch.float64), torch.tensor([[0.4, 0.0, 0.5]], dtype=torch.float64),
              torch.tensor([[0.0, 0.0, math.sin(0.4), math.cos(0.4)]], dtype=torch.float64))
    a = torch.rand(1, n, 3, generator=g, dtype=torch.float64) * 0.3 + torch.tensor([0.25, -0.15, 0.35], dtype=torch.float64)
    d_local = (torch.rand(1, n, 3, generator=g, dtype=torch.float64) - 0.5) * 0.4
    d_local[0, : n // 6, 0] = 0.0  # parallel to the x faces
    d_local[0, n // 6: n // 3, :2] = 0.0  # along the pillar's axis
    d_local[0, -10:] = 0.0  # points
    b = a + d_local @ box.rotation[0].T
    return box.to(dtype=dtype), a.to(dtype), b.to(dtype)


def _dense_minimum(obstacle, a, b):
    """The smallest signed distance over ``N_DENSE`` evenly spaced points of each segment and the spacing (m)."""
    s = torch.linspace(0.0, 1.0, N_DENSE, dtype=a.dtype)
    best = torch.full(a.shape[:-1], math.inf, dtype=a.dtype)
    for chunk in s.split(2001):
        points = a.unsqueeze(-2) + chunk[:, None] * (b - a).unsqueeze(-2)  # (1, X, S, 3)
        phi, _ = obstacle.signed_distance(points.reshape(1, -1, 3))
        best = torch.minimum(best, phi.reshape(*a.shape[:-1], -1).amin(-1))
    return best, (b - a).norm(dim=-1) / (N_DENSE - 1)


@DTYPES
@pytest.mark.parametrize("seed", [0, 1])
def test_box_closest_points_are_the_minimum_along_the_segment(seed, dtype):
    """The 49-candidate closed form against dense sampling: never above the sampled minimum (it is
    the minimum), never below it by more than a 1-Lipschitz function can dip between samples;
    its point has its value and its normal is the box's gradient there (outside the box)."""
    from torchpwlfd.obstacles.arm_distance import _TIE, _closest_on_segments

    box, a, b = _segments(seed, dtype=dtype)
    EPS = torch.finfo(dtype).eps  # noqa: N806 - the bounds below at this dtype's eps
    phi, point, normal = _closest_on_segments(box, a, b)
    dense, spacing = _dense_minimum(box, a, b)
    assert bool((phi < 0).any()) and bool((phi > 0).any())  # both cases are tested
    # the same box distance at a sample as at the minimiser: rounding of metre-scale coordinates, 16 eps m
    assert bool((phi <= dense + 16 * EPS).all())
    assert bool((phi >= dense - 0.5 * spacing - 16 * EPS).all())
    at_point, grad = box.signed_distance(point)
    # the point is the first candidate within the tie tolerance of the minimum (1e-9 of a ~1 m scale),
    # plus the rounding of the two evaluations of the box distance (16 eps m, as above): float32
    # showed the term (3.7e-9 to 1.5e-8 m beyond 2 x _TIE); in float64 it adds 3.6e-15 m
    assert bool(((at_point - phi).abs() <= _TIE * 2.0 + 16 * EPS).all())
    outside = at_point > 1e-6  # off the medial axis, where faces tie (1e-6 m: far above the tie tolerance)
    # the outward offset over its length: rounding of ~1 m coordinates (16 eps m) over a length of phi
    error = (normal - grad).abs().amax(-1)[outside]
    assert bool((error <= 16 * EPS / at_point[outside]).all())
    assert torch.allclose(normal.norm(dim=-1), torch.ones_like(phi), atol=16 * EPS, rtol=0)


def test_box_closest_points_improve_on_the_bracket_search():
    """Never above the bracketing search's value (exact, not to 5e-7 of the segment), and within its accuracy."""
    from torchpwlfd.obstacles.arm_distance import _bracket_search, _closest_on_segments, _segment_value

    box, a, b = _segments(2)
    phi, _, _ = _closest_on_segments(box, a, b)
    value = _segment_value(box, a, b - a)
    s = _bracket_search(value, torch.zeros_like(a[..., 0]))
    searched = value(torch.stack([s, torch.zeros_like(s), torch.ones_like(s)], -1)).amin(-1)
    assert bool((phi <= searched + 16 * EPS).all())  # rounding of metre-scale coordinates
    # the search's point is within (2/16)^7 / 2 of the segment (< 0.35 m) from the minimiser, 1-Lipschitz
    assert float((searched - phi).max()) <= 0.5 * (2 / 16) ** 7 * 0.35 + 16 * EPS


@DTYPES
def test_sphere_closest_points_are_the_projection(dtype):
    """A sphere's closest point against dense sampling and its own signed distance at that point."""
    from torchpwlfd.obstacles.arm_distance import _closest_on_segments

    _, a, b = _segments(3, dtype=dtype)
    EPS = torch.finfo(dtype).eps  # noqa: N806 - the bounds below at this dtype's eps
    sphere = Sphere(torch.tensor([[0.4, 0.0, 0.5]], dtype=dtype), torch.tensor([0.04], dtype=dtype))
    phi, point, normal = _closest_on_segments(sphere, a, b)
    dense, spacing = _dense_minimum(sphere, a, b)
    assert bool((phi <= dense + 16 * EPS).all())  # rounding of metre-scale coordinates
    assert bool((phi >= dense - 0.5 * spacing - 16 * EPS).all())
    at_point, grad = sphere.signed_distance(point)
    assert torch.allclose(phi, at_point, atol=16 * EPS, rtol=0) and torch.allclose(normal, grad, atol=16 * EPS, rtol=0)


@DTYPES
@pytest.mark.parametrize("kind", ["box", "sphere"])
def test_closest_points_do_not_depend_on_the_batch(kind, dtype):
    """Each segment alone and all of them at once: the same values and points to rounding, and the
    same minimiser where several tie (gathers and elementwise arithmetic, no matrix product whose
    blocking follows the batch; ties broken by a tolerance, not by rounding)."""
    from torchpwlfd.obstacles.arm_distance import _closest_on_segments

    box, a, b = _segments(4, n=120, dtype=dtype)
    EPS = torch.finfo(dtype).eps  # noqa: N806 - the bounds below at this dtype's eps
    obstacle = box if kind == "box" else Sphere(box.position, torch.tensor([0.04], dtype=dtype))
    phi, point, normal = _closest_on_segments(obstacle, a, b)
    alone = [_closest_on_segments(obstacle, a[:, i:i + 1], b[:, i:i + 1]) for i in range(a.shape[1])]
    phi_1, point_1, normal_1 = (torch.cat([one[k] for one in alone], 1) for k in range(3))
    # one frame change and a few operations on ~1 m coordinates in another order: 16 eps m
    assert torch.allclose(phi, phi_1, atol=16 * EPS, rtol=0) and torch.allclose(point, point_1, atol=16 * EPS, rtol=0)
    # a normal is an offset over its length |phi| (outside) or a face (inside, the same one)
    assert bool(((normal - normal_1).abs().amax(-1) <= 16 * EPS / phi.abs().clamp_min(16 * EPS)).all())


def test_stretched_reach_bounds_every_posture():
    """``reach_scale``: 2 / a reach no capsule end exceeds from the first joint's origin at any
    posture, and which the stretched iiwa (its rest posture, straight up) attains."""
    pytest.importorskip("pybullet_data")
    from torchpwlfd.obstacles.arm import _ArmGroups
    from torchpwlfd.obstacles.arm_distance import ArmKinematics, _default_geometry

    for arm, straight_at_rest in ((tp.robots.IIWA(), True), (tp.robots.panda(), False)):
        kin = ArmKinematics.of(arm, _default_geometry(arm), torch.float64, torch.device("cpu"))
        reach = 2.0 / _ArmGroups(kin, [], torch.Size([1]), 0.02).reach_scale(arm.rest_posture.to(torch.float64))
        lower, upper = arm.sample_range()
        q = lower + (upper - lower) * torch.rand(200, arm.n_joints, generator=torch.Generator().manual_seed(7), dtype=torch.float64)
        a, b, _, o = kin.capsules(q)
        far = (torch.cat([a, b], 1) - o[:, :1]).norm(dim=-1).max()
        assert float(far) <= reach + 64 * EPS  # sums of ~10 metre-scale lengths: rounding
        if straight_at_rest:
            a, b, _, o = kin.capsules(arm.rest_posture.to(torch.float64).reshape(1, -1))
            straight = (torch.cat([a, b], 1) - o[:, :1]).norm(dim=-1).max()
            # attained to 1 mm: the straight iiwa's tool capsule end sits ~0.1 mm off its line of joint origins
            assert 0.0 <= reach - float(straight) <= 1e-3


@pytest.mark.parametrize("kind", ["box", "sphere"])
def test_values_alone_are_the_values_with_gradients(kind):
    """``_distances(..., gradient=False)`` (the check grid's judge) takes the values-only path: the
    same closest capsules and the same distances as the path that also makes points and normals."""
    pytest.importorskip("pybullet_data")
    from torchpwlfd.obstacles.arm_distance import ArmKinematics, _default_geometry, _distances

    arm = tp.robots.panda()
    kin = ArmKinematics.of(arm, _default_geometry(arm), torch.float64, torch.device("cpu"))
    lower, upper = arm.sample_range()
    q = lower + (upper - lower) * torch.rand(1, 300, arm.n_joints, generator=torch.Generator().manual_seed(8), dtype=torch.float64)
    a, b, _, _ = kin.capsules(q[0, :1])
    centre = 0.5 * (a[0, 4] + b[0, 4])  # against a middle link at the first posture
    obstacle = Box(torch.tensor([[0.03, 0.02, 0.1]], dtype=torch.float64), centre.unsqueeze(0)) if kind == "box" else \
        Sphere(centre.unsqueeze(0), torch.tensor([0.05], dtype=torch.float64))
    obstacle = obstacle.expand_flat(torch.Size([1]))  # the flat batch (A,) of _distances
    phi, grad, link = _distances(kin, [obstacle], q, cutoff=0.09)
    phi_v, grad_v, link_v = _distances(kin, [obstacle], q, cutoff=0.09, gradient=False)
    assert grad_v is None and grad.shape == (1, 1, 300, arm.n_joints)
    assert bool((phi < 0.09).any()) and bool((phi >= 0.09).any())  # exact and bounded capsules both
    # the same arithmetic on the same inputs, the normals left out: equal to the bit
    assert torch.equal(phi, phi_v) and torch.equal(link, link_v)  # the same distance arithmetic on the same inputs, normals skipped
