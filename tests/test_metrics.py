"""Metrics of Table I against hand-computed cases, batch-vs-loop, and bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchpwlfd import metrics

from conftest import rounding_tol


def line(direction, n=101, start=(0.0, 0.0), length=1.0):
    d = torch.tensor(direction, dtype=torch.float64)
    d = d / d.norm()
    s = torch.linspace(0.0, length, n, dtype=torch.float64).unsqueeze(-1)
    return torch.tensor(start, dtype=torch.float64) + s * d


def quarter_circle(n):
    """Unit circle from (1, 0) counter-clockwise to (0, 1): tangent (0, 1) at start, (-1, 0) at end."""
    a = torch.linspace(0.0, math.pi / 2, n, dtype=torch.float64)
    return torch.stack([torch.cos(a), torch.sin(a)], -1)


def test_straight_line_has_cos_one_with_its_own_direction():
    path = line((3.0, 4.0))
    unit = rounding_tol(1.0, n=8)  # normalised differences and their dot products: a few roundings of 1
    assert float(metrics.start_cos(path, [3.0, 4.0])) == pytest.approx(1.0, abs=unit)
    assert float(metrics.end_cos(path, [0.6, 0.8])) == pytest.approx(1.0, abs=unit)
    assert float(metrics.start_cos(path, [-4.0, 3.0])) == pytest.approx(0.0, abs=unit)
    assert float(metrics.end_cos(path, [-3.0, -4.0])) == pytest.approx(-1.0, abs=unit)
    np.testing.assert_allclose(metrics.start_direction(path).numpy(), [0.6, 0.8], rtol=0, atol=unit)


def test_chord_direction_on_a_circle_matches_the_half_angle():
    # The chord from angle 0 to angle phi makes the angle phi/2 with the tangent at 0.
    path = quarter_circle(20001)
    for fraction in (0.02, 0.1, 0.5):
        phi = fraction * math.pi / 2
        assert float(metrics.start_cos(path, [0.0, 1.0], fraction)) == pytest.approx(math.cos(phi / 2), abs=1e-8)
        assert float(metrics.end_cos(path, [-1.0, 0.0], fraction)) == pytest.approx(math.cos(phi / 2), abs=1e-8)


def test_direction_does_not_depend_on_how_the_path_is_sampled():
    dense = quarter_circle(5001)
    a = torch.linspace(0.0, 1.0, 3001, dtype=torch.float64) ** 3 * (math.pi / 2)  # crowded at the start
    uneven = torch.stack([torch.cos(a), torch.sin(a)], -1)
    np.testing.assert_allclose(metrics.start_direction(uneven).numpy(), metrics.start_direction(dense).numpy(), atol=1e-6)
    np.testing.assert_allclose(metrics.end_direction(uneven).numpy(), metrics.end_direction(dense).numpy(), atol=1e-5)


def test_arc_length_and_interpolation_on_a_polyline():
    path = torch.tensor([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [1.0, 2.0]], dtype=torch.float64)  # a repeated point
    np.testing.assert_allclose(metrics.arc_length(path).numpy(), [0.0, 1.0, 1.0, 3.0])
    assert float(metrics.total_arc_length(path)) == 3.0
    np.testing.assert_allclose(metrics.point_at_arc_length(path, 0.5).numpy(), [0.5, 0.0])
    np.testing.assert_allclose(metrics.point_at_arc_length(path, 1.0).numpy(), [1.0, 0.0])
    np.testing.assert_allclose(metrics.point_at_arc_length(path, 2.5).numpy(), [1.0, 1.5])
    np.testing.assert_allclose(metrics.point_at_arc_length(path, 10.0).numpy(), [1.0, 2.0])  # clamped
    np.testing.assert_allclose(metrics.point_at_arc_length(path, -1.0).numpy(), [0.0, 0.0])
    resampled = metrics.resample_by_arc_length(path, 7)
    # cumulative segment lengths up to 3, interpolated: a few roundings of 3 per step
    np.testing.assert_allclose(metrics.arc_length(resampled).numpy(), np.linspace(0, 3, 7), rtol=0, atol=rounding_tol(3.0, n=16))
    # The end chord over half the length runs from (1, 0.5) to (1, 2): straight up.
    np.testing.assert_allclose(metrics.end_direction(path, 0.5).numpy(), [0.0, 1.0], rtol=0, atol=rounding_tol(1.0, n=8))  # normalised


def test_end_dist_and_extent_by_hand():
    path = line((3.0, 4.0), length=5.0)  # (0, 0) -> (3, 4)
    assert float(metrics.end_dist(path, [1.0, 0.0], [3.0, 4.0])) == pytest.approx(1.0)
    assert float(metrics.end_dist(path, [0.0, 0.0], [0.0, 0.0])) == pytest.approx(5.0)
    corner = torch.tensor([[0.0, 0.0], [3.0, 0.0], [3.0, 4.0]], dtype=torch.float64)
    assert float(metrics.trajectory_extent(corner)) == pytest.approx(5.0)
    # max pairwise distance <= extent <= sqrt(D) * max pairwise distance
    square = torch.tensor([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]], dtype=torch.float64)
    assert float(metrics.trajectory_extent(square)) == pytest.approx(math.sqrt(2.0))


@pytest.mark.parametrize("batch", [(), (3,), (2, 3)])
def test_batched_metrics_equal_the_loop(batch):
    g = torch.Generator().manual_seed(3)
    paths = torch.cumsum(torch.randn(*batch, 50, 2, generator=g, dtype=torch.float64), dim=-2)
    directions = torch.randn(*batch, 2, generator=g, dtype=torch.float64)
    starts = torch.randn(*batch, 2, generator=g, dtype=torch.float64)
    ends = torch.randn(*batch, 2, generator=g, dtype=torch.float64)
    flat_p, flat_d = paths.reshape(-1, 50, 2), directions.reshape(-1, 2)
    flat_s, flat_e = starts.reshape(-1, 2), ends.reshape(-1, 2)
    checks = [
        (metrics.start_cos(paths, directions), lambda i: metrics.start_cos(flat_p[i], flat_d[i])),
        (metrics.end_cos(paths, directions), lambda i: metrics.end_cos(flat_p[i], flat_d[i])),
        (metrics.end_dist(paths, starts, ends), lambda i: metrics.end_dist(flat_p[i], flat_s[i], flat_e[i])),
        (metrics.trajectory_extent(paths), lambda i: metrics.trajectory_extent(flat_p[i])),
        (metrics.total_arc_length(paths), lambda i: metrics.total_arc_length(flat_p[i])),
    ]
    for batched, single in checks:
        assert batched.shape == batch
        loop = torch.stack([single(i) for i in range(flat_p.shape[0])]).reshape(batch)
        # the same sums over the 50 samples, batched or one by one: each a 50-term rounding of its size
        torch.testing.assert_close(batched, loop, rtol=0, atol=rounding_tol(loop.abs().max() + 1.0, n=50, paths=2))


def test_float32_input_keeps_its_dtype():
    path = line((1.0, 1.0)).to(torch.float32)
    assert metrics.start_direction(path).dtype == torch.float32
    assert metrics.end_dist(path, [0.0, 0.0], [0.0, 0.0]).dtype == torch.float32


def test_bad_input_raises_naming_the_argument():
    with pytest.raises(ValueError, match="trajectory"):
        metrics.start_cos(torch.zeros(1, 2), [1.0, 0.0])
    with pytest.raises(ValueError, match="zero arc length"):
        metrics.start_direction(torch.zeros(5, 2))
    with pytest.raises(ValueError, match="fraction"):
        metrics.end_direction(line((1.0, 0.0)), fraction=0.0)
    with pytest.raises(TypeError, match="fraction"):
        metrics.end_direction(line((1.0, 0.0)), fraction=True)
    with pytest.raises(ValueError, match="trajectory"):
        metrics.trajectory_extent(torch.tensor([[0.0, float("nan")], [1.0, 1.0]]))
    with pytest.raises(ValueError, match="start"):
        metrics.end_dist(line((1.0, 0.0)), [0.0, 0.0, 0.0], [0.0, 0.0])
    with pytest.raises(ValueError, match="u and v"):
        metrics.start_cos(line((1.0, 0.0)), [0.0, 0.0])
    with pytest.raises(TypeError, match="n_points"):
        metrics.resample_by_arc_length(line((1.0, 0.0)), 2.5)
    with pytest.raises(TypeError, match="trajectory"):
        metrics.arc_length("not a path")
