"""The 3-D part of the obstacle benchmark: the tool link's reach (closed form on a one-sphere
link), the lowered scenes, the PyBullet replay and its report lines."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest
import torch

import torchpwlfd as tp
from torchpwlfd.obstacles import Sphere
from torchpwlfd.benchmarks.obstacles import _format_pose_replays, _pose_scene, bench_pose, tool_link_reach

pytestmark = pytest.mark.usefixtures("one_torch_thread")

# Bullet's convex distances are accurate to about 1e-4 m at these sizes; 200 Fibonacci directions
# miss the best one by at most ~0.13 rad, which under-estimates a 2 cm offset by < 2e-4 m
REACH_TOL = 1e-3


def test_tool_link_reach_of_an_offset_sphere(tmp_path):
    """A link that is a sphere of radius r whose centre is d from the tool point reaches r + d."""
    pytest.importorskip("pybullet")
    urdf = tmp_path / "probe.urdf"
    urdf.write_text(
        '<?xml version="1.0"?><robot name="probe"><link name="base"/>'
        '<link name="tip"><collision><origin xyz="0.02 0 0.01"/><geometry><sphere radius="0.05"/></geometry>'
        '</collision></link><joint name="fix" type="fixed"><parent link="base"/><child link="tip"/>'
        '<origin xyz="0 0 0.3"/></joint></robot>')
    arm = SimpleNamespace(urdf_path=str(urdf), end_effector_link="tip", tool_position=torch.zeros(3, dtype=torch.float64),
                          tool_quaternion=torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=torch.float64))
    assert tool_link_reach(arm) == pytest.approx(0.05 + math.hypot(0.02, 0.01), abs=REACH_TOL)
    # a tool point moved onto the sphere's centre: the reach is the radius
    arm.tool_position = torch.tensor([0.02, 0.0, 0.01], dtype=torch.float64)
    assert tool_link_reach(arm) == pytest.approx(0.05, abs=REACH_TOL)


def test_lowered_obstacles_reach_into_the_path_from_below():
    t = torch.linspace(0, 2, 100, dtype=torch.float64)
    position = torch.stack([0.5 + 0.1 * t, 0.2 * t, 0.3 + 0.02 * torch.sin(t)], -1)
    quaternion = torch.tensor([[0.0, 1.0, 0.0, 0.0]], dtype=torch.float64).expand(100, 4)
    demo = tp.PoseDemonstration(t, position, quaternion)
    model = tp.PoseMovementPrimitive(kernel="matern52").fit([demo])
    grid = torch.linspace(0, 2, 300, dtype=torch.float64)
    extent = float((position.amax(0) - position.amin(0)).norm())
    for seed in range(3):
        _, upright = _pose_scene(model, demo, grid, extent, 0.01, torch.Generator().manual_seed(seed))
        _, lowered = _pose_scene(model, demo, grid, extent, 0.01, torch.Generator().manual_seed(seed), below=True)
        assert [type(o) for o in upright] == [type(o) for o in lowered] and lowered
        for up, low in zip(upright, lowered):
            if isinstance(up, Sphere):
                size, centre = float(up.radius), up.center
                # its top straight above the path point by size / 4; the path point inside
                top = centre + torch.tensor([0.0, 0.0, 0.25 * size], dtype=torch.float64)
                assert abs(float(low.signed_distance(top.reshape(1, 3))[0])) < 1e-12  # a few roundings of ~1 m coordinates
                assert float(low.signed_distance(centre.reshape(1, 3))[0]) < 0
            else:
                size, centre = float(up.half_extents[0]), up.position
                # straight below the path point, its highest corner size / 4 above the point's height
                signs = torch.tensor([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], dtype=torch.float64)
                corners = low.position + (signs * low.half_extents) @ low.rotation.T
                torch.testing.assert_close(low.position[:2], centre[:2], atol=0, rtol=0)
                assert float(corners[:, 2].max()) == pytest.approx(float(centre[2]) + 0.25 * size, abs=1e-12)


def test_format_lists_each_replayed_setting():
    replay = dict(replayed=4, collision_percent=25.0, tool_link_collision_percent=0.0, other_links_collision_percent=25.0,
                  tool_link_min_distance_m=0.0123, other_links_min_distance_m=-0.002)
    p = {"tool_point": dict(scenes=4, solved_percent=100.0, clearance="2 % of the extent", pybullet=replay),
         "tool_link": dict(scenes=4, solved_percent=75.0, clearance="x", pybullet=dict(replay, replayed=0))}
    (line,) = _format_pose_replays(p)
    assert "tool_point" in line and "collisions 25 %" in line and "tool link 0 %" in line and "12.3 mm" in line
    assert "-2.0 mm" in line


@pytest.mark.slow
def test_quick_pose_benchmark_replays_in_pybullet(shared_data):
    pytest.importorskip("pybullet")
    if not list((shared_data / "iiwa").glob("obstacle_*.csv")):
        pytest.skip("no iiwa obstacle_*.csv recordings")
    result = bench_pose(n_scenes_per_demo=1, replay_every=10)
    assert 0.03 < result["tool_link_reach_m"] < 0.1  # the iiwa's flange link: a few centimetres
    for setting in ("tool_point", "tool_link", "tool_link_below"):
        r = result[setting]
        solved = round(r["scenes"] * r["solved_percent"] / 100)
        assert r["pybullet"]["replayed"] == solved
        if solved:
            b = r["pybullet"]
            assert 0 <= b["collision_percent"] <= 100 and b["ik_reachable_min"] > 0
            assert (b["collision_percent"] > 0) == bool(b["colliding_links"])
    assert result["scenes"] == result["tool_point"]["scenes"]  # the flat keys are the tool-point setting's
