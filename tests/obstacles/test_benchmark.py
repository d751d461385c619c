"""The obstacle benchmark's scenes keep their stated conditions; the naive reference reports honestly."""

from __future__ import annotations

import math

import pytest
import torch

import torchpwlfd as tp
from torchpwlfd.benchmarks.obstacles import format_obstacles, make_scene, naive_loop
from torchpwlfd.obstacles import signed_distances

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def scene_model():
    t = torch.linspace(0, 2, 200, dtype=torch.float64)
    y = torch.stack([40 * t - 10 * torch.sin(math.pi * t), 15 * torch.sin(math.pi * t / 2) * (2 - t)], -1)
    demo = tp.Demonstration(t, y)
    return tp.GPMovementPrimitive(kernel="matern52").fit([demo]), demo


def test_scenes_meet_their_conditions(scene_model):
    model, demo = scene_model
    grid = torch.linspace(0, 2, 1000, dtype=torch.float64)
    g = torch.Generator().manual_seed(0)
    extent = float((demo.y.amax(0) - demo.y.amin(0)).norm())
    for _ in range(5):
        vias, obstacles, clearance, ext = make_scene(model, demo, 3, g, grid=grid)
        assert ext == pytest.approx(extent) and clearance == pytest.approx(0.02 * extent)
        assert len(obstacles) == 3
        path = model.adapt(vias)(grid)
        for o in obstacles:
            r = float(o.radius)
            assert 0.04 * extent <= r <= 0.10 * extent
            # centred on the obstacle-free path (one of its grid points), far enough from the via-points
            assert float((path - o.center).norm(dim=-1).min()) == 0.0  # the same model.adapt(vias)(grid) the scene copied its centre from
            assert float((vias.y - o.center).norm(dim=-1).min()) > r + 3 * clearance
        moved = (vias.y - demo.y[[0, -1]]).abs()
        assert float(moved.max()) <= 0.10 * extent


def test_naive_loop_reports_what_it_reached(scene_model):
    model, demo = scene_model
    grid = torch.linspace(0, 2, 1000, dtype=torch.float64)
    vias, obstacles, clearance, _ = make_scene(model, demo, 3, torch.Generator().manual_seed(1), grid=grid)
    path, solved, rounds = naive_loop(model, vias, obstacles, clearance, grid)
    phi, _ = signed_distances(obstacles, path)
    assert solved == bool(phi.min() >= clearance)
    assert 0 <= rounds <= 40


def test_format_lists_every_method():
    row = dict(scenes=1, solved_percent=100.0, median_s=1e-3, p99_s=2e-3, accel_ratio_median=1.0, accel_ratio_max=1.0)
    result = dict(shapes=1, scenes_per_shape=1, three_obstacles={"ours": row}, five_obstacles={"ours": row},
                  batched=dict(scenes=2, batched_s=1.0, loop_s=2.0, speedup=2.0, batched_solved_percent=100.0,
                               max_difference=0.0), pose_3d=None)
    text = "\n".join(format_obstacles(result))
    assert "3 obstacles" in text and "x2.0" in text and "1.00 ms" in text
