"""Rerun shows obstacles and the clearance: primitives against closed forms, and the entities
written to an .rrd offline (read back with Rerun's own reader)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchpwlfd.obstacles import Box, Capsule, Sphere, signed_distances
from torchpwlfd.orientation import quaternion_to_matrix
from torchpwlfd.viz.obstacle_geometry import primitives, rotation_z_to

# quaternion <-> matrix round trips in float64 (primitives() casts to float64 whatever the input)
# on shapes up to 3 m: a quaternion from a matrix and the matrix back (~10 roundings each), a
# 3-term rotation and a shift: c x n x eps x scale = 16 x 4 x eps x 3 m = 4.3e-14 m. Validated by
# perturbation (the path is float64 only): the capsule and box tests rerun on inputs moved by
# 4 ulps; a capsule pointing the wrong way or a grow added twice is >= 1e-2 m off.
ROUND_TRIP_TOL = 16 * 4 * float(np.finfo(np.float64).eps) * 3.0


def _ulps(x: torch.Tensor, seed: int, k: int = 4) -> torch.Tensor:
    """``x`` with each entry moved by up to ``k`` ulps."""
    g = torch.Generator().manual_seed(seed)
    return x * (1 + k * float(np.finfo(np.float64).eps) * (2 * torch.rand(x.shape, generator=g, dtype=x.dtype) - 1))


def _rotate(quaternion_xyzw: np.ndarray, v: np.ndarray) -> np.ndarray:
    return (quaternion_to_matrix(torch.from_numpy(quaternion_xyzw)) @ torch.from_numpy(v).unsqueeze(-1)).squeeze(-1).numpy()


@pytest.mark.parametrize("moved", [False, True], ids=["exact", "ulps"])
def test_capsule_runs_from_a_to_b(moved):
    a = torch.tensor([[0.1, 0.2, 0.3], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    b = torch.tensor([[0.4, -0.2, 0.9], [1.0, 0.0, -2.0], [0.0, 0.0, 3.0]], dtype=torch.float64)  # one along -z, one along +z
    if moved:  # the validation of ROUND_TRIP_TOL: inputs a few roundings away
        a, b = _ulps(a, 1), _ulps(b, 2)
    kind, args = primitives(Capsule(a, b, torch.tensor([0.05, 0.1, 0.2], dtype=torch.float64)), grow=0.01)
    assert kind == "capsules"
    # Rerun's capsule: from its translation along its local +z for its length
    tips = args["translations"] + _rotate(args["quaternions"], np.array([0.0, 0.0, 1.0])) * args["lengths"][:, None]
    np.testing.assert_allclose(tips, b.numpy(), atol=ROUND_TRIP_TOL)
    np.testing.assert_allclose(args["radii"], [0.06, 0.11, 0.21], atol=ROUND_TRIP_TOL)
    np.testing.assert_allclose(np.linalg.norm(rotation_z_to(np.zeros((1, 3))), axis=-1), 1.0)


@pytest.mark.parametrize("moved", [False, True], ids=["exact", "ulps"])
def test_box_and_sphere_keep_their_pose_and_size(moved):
    q = torch.tensor([0.2, -0.3, 0.4, 0.8], dtype=torch.float64)
    q = _ulps(q, 3) if moved else q  # the validation of ROUND_TRIP_TOL: a quaternion a few roundings away
    box = Box([0.1, 0.2, 0.3], [1.0, 2.0, 3.0], q / q.norm())
    kind, args = primitives(box, grow=0.05)
    assert kind == "boxes"
    np.testing.assert_allclose(args["half_sizes"], [[0.15, 0.25, 0.35]], atol=ROUND_TRIP_TOL)
    rotation = quaternion_to_matrix(torch.from_numpy(args["quaternions"][0]))
    torch.testing.assert_close(rotation, box.rotation, atol=ROUND_TRIP_TOL, rtol=0)
    kind, args = primitives(Sphere(torch.zeros(2, 3, dtype=torch.float64), torch.tensor([1.0, 2.0], dtype=torch.float64)))
    assert kind == "ellipsoids" and args["centers"].shape == (2, 3)
    np.testing.assert_allclose(args["half_sizes"], [[1.0] * 3, [2.0] * 3])


def test_2d_shapes_lie_flat_on_the_plane():
    kind, args = primitives(Box([1.0, 0.5], [3.0, 4.0], angle=math.pi / 6))
    assert kind == "boxes" and args["centers"].tolist() == [[3.0, 4.0, 0.0]]  # copied, z = 0 appended: no arithmetic
    corner = args["centers"][0] + _rotate(args["quaternions"][0], args["half_sizes"][0] * np.array([1.0, 1.0, 0.0]))
    c, s = math.cos(math.pi / 6), math.sin(math.pi / 6)
    np.testing.assert_allclose(corner, [3.0 + c * 1.0 - s * 0.5, 4.0 + s * 1.0 + c * 0.5, 0.0], atol=ROUND_TRIP_TOL)
    assert args["half_sizes"][0, 2] < 1e-2 * args["half_sizes"][0, :2].min()
    kind, args = primitives(Sphere([1.0, 2.0], 0.5))
    assert args["centers"].tolist() == [[1.0, 2.0, 0.0]] and args["half_sizes"][0, 2] < 1e-2  # copied: no arithmetic


def test_bad_primitive_input():
    with pytest.raises(TypeError, match="Sphere, Box or Capsule"):
        primitives(((0.1, 0.1, 0.1), (0, 0, 0), (0, 0, 0, 1)))
    with pytest.raises(ValueError, match="clearance"):
        primitives(Sphere([0.0, 0.0, 0.0], 1.0), grow=-0.1)


# ---------------------------------------------------------------------------------- recording
@pytest.fixture
def rerun_sdk():
    return pytest.importorskip("rerun.chunk")


def test_rrd_holds_obstacles_and_clearance(tmp_path, rerun_sdk):
    from torchpwlfd.viz.rerun import Recording, read_rrd

    t = torch.linspace(0, 1, 50, dtype=torch.float64)
    path = torch.stack([torch.stack([t, 0.3 * torch.sin(math.pi * t), 0.1 * t], -1),
                        torch.stack([t, -0.2 * t, 0.0 * t], -1)])  # (2, 50, 3)
    obstacles = [Sphere([0.5, 0.3, 0.05], 0.1), Box([0.05, 0.05, 0.05], [0.8, -0.1, 0.0]),
                 Capsule([0.2, -0.3, 0.0], [0.2, -0.3, 0.4], 0.05)]
    rec = Recording("test-obstacles", dim=3)
    rec.log_trajectory("adapted", t, path)
    rec.log_obstacles(obstacles, clearance=0.02)
    distance = rec.log_clearance(t, path, obstacles, 0.02)
    saved = rec.save(tmp_path / "obstacles.rrd")
    rec.close()

    # the returned clearance is the closed-form minimum over the obstacles
    expected = signed_distances(obstacles, path)[0].amin(-2)
    assert distance.shape == (2, 50) and torch.equal(distance, expected)  # log_clearance runs the same signed_distances(...).amin(-2) on the same path
    index = read_rrd(saved)
    kinds = {"world/obstacles/0": "Ellipsoids3D", "world/obstacles/1": "Boxes3D", "world/obstacles/2": "Capsules3D"}
    for entity, archetype in kinds.items():
        assert index[entity].static and any(c.startswith(archetype) for c in index[entity].components), index[entity]
        assert index[entity + "/clearance"].static
    for b in range(2):
        assert index[f"world/adapted/{b}/clearance"].static
        assert any(c.startswith("LineStrips3D") for c in index[f"world/adapted/{b}/clearance"].components)
        assert index[f"clearance/adapted/{b}"].n_times() == 50
    assert index["clearance/required"].n_times() == 50


def test_moving_obstacles_on_the_step_timeline(tmp_path, rerun_sdk):
    from torchpwlfd.viz.rerun import Recording, read_rrd

    rec = Recording("test-moving", dim=2)
    t = torch.linspace(0, 1, 20, dtype=torch.float64)
    path = torch.stack([t, 0 * t], -1)
    for k in range(3):
        obstacle = Sphere([0.2 + 0.3 * k, 0.0], 0.05)
        rec.log_obstacles(obstacle, clearance=0.01, step=k)
        rec.log_clearance(t, path, obstacle, 0.01, step=k)
    saved = rec.save(tmp_path / "moving.rrd")
    rec.close()
    index = read_rrd(saved)
    assert index["world/obstacles/0"].n_times("step") == 3 and not index["world/obstacles/0"].static
    assert index["clearance/adapted"].n_times("step") == 3


def test_bad_recording_input(rerun_sdk):
    from torchpwlfd.viz.rerun import Recording

    rec = Recording("test-bad", dim=2)
    t = torch.linspace(0, 1, 10, dtype=torch.float64)
    with pytest.raises(ValueError, match="3-D but this recording"):
        rec.log_obstacles([Sphere([0.0, 0.0, 0.0], 1.0)])
    with pytest.raises(TypeError, match=r"obstacles\[0\]"):
        rec.log_obstacles([42])
    with pytest.raises(ValueError, match="clearance"):
        rec.log_clearance(t, torch.zeros(10, 2), [Sphere([0.0, 0.0], 1.0)], -1.0)
    with pytest.raises(ValueError, match="path"):
        rec.log_clearance(t, torch.zeros(10, 3), [Sphere([0.0, 0.0], 1.0)], 0.1)
    with pytest.raises(ValueError, match="t"):
        rec.log_clearance(t[:5], torch.zeros(10, 2), [Sphere([0.0, 0.0], 1.0)], 0.1)


def test_the_obstacle_scene_figure_keys_what_it_draws():
    """The README's 2-D obstacle figure: start and goal of the adapted path marked, mm on both
    axes, and the legend exactly the labelled artists (discs and clearance among them)."""
    pytest.importorskip("matplotlib")
    from types import SimpleNamespace

    from torchpwlfd.benchmarks.obstacles_figure import scene_figure

    s = torch.linspace(0.0, 1.0, 50, dtype=torch.float64)
    ours = torch.stack([10 * s, 5 * torch.sin(math.pi * s)], -1)
    paths = (ours - 1.0, ours - 0.5, ours)
    report = SimpleNamespace(iterations=torch.tensor(2), min_clearance=torch.tensor(0.6))
    fig = scene_figure(paths, ours[[0, -1]], [Sphere([5.0, 1.0], 1.0)], 0.5, report, "Sshape")
    ax = fig.axes[0]
    drawn = {a.get_label() for a in [*ax.lines, *ax.collections, *ax.patches] if not a.get_label().startswith("_")}
    texts = [t.get_text() for t in ax.get_legend().get_texts()]
    assert len(texts) == len(set(texts)) and set(texts) == drawn
    assert {"obstacles", "clearance 0.50 mm", "start", "goal", "via-points"} <= set(texts)
    ends = {c.get_label(): c.get_offsets() for c in ax.collections if c.get_label() in ("start", "goal")}
    np.testing.assert_array_equal(ends["start"], ours[[0]].numpy())  # the same numbers, copied
    np.testing.assert_array_equal(ends["goal"], ours[[-1]].numpy())  # the same numbers, copied
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("x [mm]", "y [mm]")
