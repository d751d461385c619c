"""The 3-D part of the obstacle benchmark: the tool link's reach (closed form on a one-sphere
link), the lowered scenes, the scenes redrawn clear of the arm, the PyBullet replay of both routes
(tool point, whole arm) and its report lines."""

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
EPS = torch.finfo(torch.float64).eps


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
                # a few roundings of ~1 m coordinates: c x n x eps x scale = 16 eps (the shift by
                # 0.75 size, a 3-term norm, the radius), scale 1 m. The scene is drawn in float64
                # only, so validated by perturbation (measured): top moved by 4 ulps gives at most
                # 0.9 eps (unmoved: 0.16 eps). A sphere lowered by the wrong fraction is >= 1e-3 m off.
                assert abs(float(low.signed_distance(top.reshape(1, 3))[0])) <= 16 * EPS
                assert float(low.signed_distance(centre.reshape(1, 3))[0]) < 0
            else:
                size, centre = float(up.half_extents[0]), up.position
                # straight below the path point, its highest corner size / 4 above the point's height
                signs = torch.tensor([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], dtype=torch.float64)
                corners = low.position + (signs * low.half_extents) @ low.rotation.T
                torch.testing.assert_close(low.position[:2], centre[:2], atol=0, rtol=0)  # only z is moved: x, y copied
                # the 3-term sum |R_z| h subtracted and the corner rebuilt from it (c x n x eps x scale
                # = 16 eps, scale 1 m); validated by perturbation (float64-only scene): position and
                # half extents moved by 4 ulps give at most 0.75 eps (unmoved: 0.25 eps)
                assert float(corners[:, 2].max()) == pytest.approx(float(centre[2]) + 0.25 * size, abs=16 * EPS)


def _line_demo():
    t = torch.linspace(0, 2, 100, dtype=torch.float64)
    position = torch.stack([0.5 + 0.1 * t, 0.2 * t, 0.3 + 0.02 * torch.sin(t)], -1)
    quaternion = torch.tensor([[0.0, 1.0, 0.0, 0.0]], dtype=torch.float64).expand(100, 4)
    demo = tp.PoseDemonstration(t, position, quaternion)
    return demo, tp.PoseMovementPrimitive(kernel="matern52").fit([demo])


def _same(a, b) -> bool:
    return type(a) is type(b) and all(torch.equal(x, y) for x, y in zip(vars(a).values(), vars(b).values())  # the same draws from the same seed
                                      if isinstance(x, torch.Tensor))


def test_redrawn_scenes_keep_the_draws_of_an_accepting_test_and_pass_the_test():
    demo, model = _line_demo()
    grid = torch.linspace(0, 2, 300, dtype=torch.float64)
    extent = float((demo.position.amax(0) - demo.position.amin(0)).norm())
    for seed in range(3):
        pv, plain = _pose_scene(model, demo, grid, extent, 0.01, torch.Generator().manual_seed(seed))
        # a test that accepts everything consumes the same random numbers: the tool-point scenes
        pv_all, accepted = _pose_scene(model, demo, grid, extent, 0.01, torch.Generator().manual_seed(seed),
                                       keep_clear=lambda pv: (lambda o: True))
        torch.testing.assert_close(pv_all.position, pv.position, atol=0, rtol=0)  # the same draws, the same arithmetic
        assert len(accepted) == len(plain) == 2 and all(_same(a, b) for a, b in zip(accepted, plain))
        # a test that rejects the first draw of each kind: other obstacles, every one passing it
        seen = []

        def second_onwards(pv):
            def accept(o):
                seen.append(o)
                return len(seen) % 2 == 0
            return accept

        _, redrawn = _pose_scene(model, demo, grid, extent, 0.01, torch.Generator().manual_seed(seed), keep_clear=second_onwards)
        assert [type(o) for o in redrawn] == [type(o) for o in plain] and not any(_same(a, b) for a, b in zip(redrawn, plain))
        assert all(any(o is s for s in seen[1::2]) for o in redrawn)
        # nothing passes: the obstacle is left out after `tries` draws
        _, none = _pose_scene(model, demo, grid, extent, 0.01, torch.Generator().manual_seed(seed),
                              keep_clear=lambda pv: (lambda o: False), tries=4)
        assert none == []


def test_format_lists_each_replayed_setting():
    replay = dict(replayed=4, collision_percent=25.0, tool_link_collision_percent=0.0, other_links_collision_percent=25.0,
                  tool_link_min_distance_m=0.0123, other_links_min_distance_m=-0.002)
    p = {"tool_point": dict(scenes=4, solved_percent=100.0, clearance="2 % of the extent", pybullet=replay),
         "tool_link": dict(scenes=4, solved_percent=75.0, clearance="x", pybullet=dict(replay, replayed=0))}
    (line,) = _format_pose_replays(p)
    assert "tool_point" in line and "collisions 25 %" in line and "tool link 0 %" in line and "12.3 mm" in line
    assert "-2.0 mm" in line
    p["tool_point"]["whole_arm"] = dict(blocked_at_via_scenes=3, scenes=1, solved_percent=100.0, median_s=0.5, p99_s=0.7,
                                        via_error_max_m=1e-15, via_error_max_rad=2e-15, iterations_median=2, iterations_max=5,
                                        pybullet=dict(replay, replayed=1))
    tool, arm = _format_pose_replays(p)
    assert tool == line and "whole arm" in arm and "3 with the arm at a via-pose" in arm and "of 1" in arm
    assert "500.00 ms" in arm and "iterations 2 median / 5 max" in arm and "PyBullet replay of 1" in arm


@pytest.mark.slow
def test_quick_pose_benchmark_replays_in_pybullet(shared_data):
    pytest.importorskip("pybullet")
    if not list((shared_data / "iiwa").glob("obstacle_*.csv")):
        pytest.skip("no iiwa obstacle_*.csv recordings")
    result = bench_pose(n_scenes_per_demo=1, replay_every=10)
    assert 0.03 < result["tool_link_reach_m"] < 0.1  # the iiwa's flange link: a few centimetres
    assert result["joint_demo_ik_reached_min"] > 0.9  # the recordings as joints: (nearly) every pose reached
    for setting in ("tool_point", "tool_link", "tool_link_below", "arm_clear"):
        r = result[setting]
        solved = round(r["scenes"] * r["solved_percent"] / 100)
        assert r["pybullet"]["replayed"] == solved
        if solved:
            b = r["pybullet"]
            assert 0 <= b["collision_percent"] <= 100 and b["ik_reachable_min"] > 0
            assert (b["collision_percent"] > 0) == bool(b["colliding_links"])
    assert result["scenes"] == result["tool_point"]["scenes"]  # the flat keys are the tool-point setting's
    for setting in ("tool_point", "arm_clear"):  # the whole-arm route on the same scenes
        r, a = result[setting], result[setting]["whole_arm"]
        assert a["scenes"] + a["blocked_at_via_scenes"] == r["scenes"]
        solved = round(a["scenes"] * a["solved_percent"] / 100)
        assert a["pybullet"]["replayed"] == solved
        if a["scenes"]:
            # via-poses met as the IK of the via-poses meets them: far inside its 1 mm / 0.01 rad tolerance
            assert a["via_error_max_m"] < 1e-3 and a["via_error_max_rad"] < 1e-2
        if a["scenes"]:
            assert 0 <= a["iterations_median"] <= a["iterations_max"]
        if solved:
            assert a["min_clearance_min_m"] >= 0.0
            # a solved whole-arm scene keeps every capsule clear: no link touches an obstacle in PyBullet
            assert a["pybullet"]["collision_percent"] == 0 and a["pybullet"]["colliding_links"] == []
    # scenes drawn clear of the arm at the via-poses never raise at a via-pose
    assert result["arm_clear"]["whole_arm"]["blocked_at_via_scenes"] == 0
