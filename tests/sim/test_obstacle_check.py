"""check_in_pybullet(..., obstacles=...) with torchpwlfd.obstacles shapes: contacts per link and
obstacle, the closest approach (getClosestPoints) and the per-sample minimum distance."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import torchpwlfd as tp
from torchpwlfd.obstacles import Box, Capsule, Sphere

pytest.importorskip("pybullet")

pytestmark = pytest.mark.usefixtures("one_torch_thread")

# Bullet's GJK/EPA distances between convex hulls and spheres are accurate to about 1e-4 m at
# these sizes (tests/obstacles/test_pybullet.py measures it against the closed forms)
BULLET_DISTANCE_TOL = 1e-3


@pytest.fixture(scope="module")
def robot():
    return tp.robots.IIWA()


@pytest.fixture(scope="module")
def motion(robot):
    path = tp.sim.minimum_jerk_path([[0.0, 0.6, 0.0, -1.3, 0.0, 1.1, 0.0], [0.6, 0.9, 0.2, -1.0, -0.2, 1.2, 0.4]], 1.0)
    times = torch.linspace(0, 1.0, 60, dtype=torch.float64)
    q = torch.tensor(np.stack([path(float(t)) for t in times]))
    position, _ = robot.forward_kinematics(q)
    return q, times, position


def test_a_sphere_on_the_tool_path_collides_and_moved_away_does_not(robot, motion):
    q, times, position = motion
    on_path = Sphere(position[30], 0.04)
    report = tp.sim.check_in_pybullet(robot, q, times=times, obstacles=[on_path])
    hits = report.obstacle_collisions
    assert hits and {c.other for c in hits} == {"sphere0"}
    assert "lbr_iiwa_link_7" in {c.link for c in hits}
    assert all(c.min_distance <= 0 for c in hits) and not report.ok
    (closest,) = report.obstacle_distances
    assert closest.obstacle == "sphere0" and closest.min_distance < 0
    assert closest.tool_link_min_distance < 0 and 0 <= closest.time <= 1.0

    away = Sphere(position[30] + torch.tensor([0.0, 0.0, 0.6], dtype=torch.float64), 0.04)
    clear = tp.sim.check_in_pybullet(robot, q, times=times, obstacles=away)
    assert clear.collisions == [] and clear.ok
    (closest,) = clear.obstacle_distances
    assert 0 < closest.min_distance < 0.6
    assert closest.min_distance == min(closest.link_min_distance.values())  # a min selects one of the same floats: exact
    assert closest.min_distance == min(closest.tool_link_min_distance, closest.other_links_min_distance)  # a min of the same floats
    assert clear.min_obstacle_distance.shape == (60,)
    # sampled at the physics steps nearest the sample times: never below the minimum over all steps
    assert float(clear.min_obstacle_distance.min()) >= closest.min_distance
    assert clear.min_obstacle_distance_m == closest.min_distance  # the same PyBullet distance, selected by min


def test_the_closest_distance_follows_the_sphere_radius_exactly(robot, motion):
    """Distance to a sphere = distance to its centre minus its radius (closed form): shrinking the
    radius by delta (the arm far enough that nothing touches) adds delta to every distance."""
    q, times, position = motion
    centre = position[30] + torch.tensor([0.25, 0.0, -0.2], dtype=torch.float64)
    big = tp.sim.check_in_pybullet(robot, q, times=times, obstacles=[Sphere(centre, 0.10)])
    small = tp.sim.check_in_pybullet(robot, q, times=times, obstacles=[Sphere(centre, 0.06)])
    assert big.collisions == [] and small.collisions == []
    (b,), (s,) = big.obstacle_distances, small.obstacle_distances
    assert s.min_distance - b.min_distance == pytest.approx(0.04, abs=BULLET_DISTANCE_TOL)
    assert s.link == b.link
    both = torch.stack([big.min_obstacle_distance, small.min_obstacle_distance])
    torch.testing.assert_close(both[1] - both[0], torch.full_like(both[0], 0.04), atol=BULLET_DISTANCE_TOL, rtol=0)
    # the tool point lies on (or in) the tool link's geometry, so that link is at most as far as
    # the closed-form signed distance of the sphere at the simulated tool position
    phi, _ = Sphere(centre, 0.06).signed_distance(small.simulated_position)
    assert s.tool_link_min_distance <= float(phi.min()) + BULLET_DISTANCE_TOL


def test_a_box_at_the_elbow_is_hit_by_other_links_not_the_tool(robot, motion):
    q, times, _ = motion
    # the 4th link's frame (the elbow) from PyBullet's own forward kinematics at mid-motion
    import pybullet as p

    client = p.connect(p.DIRECT)
    try:
        body = p.loadURDF(robot.urdf_path, useFixedBase=True, physicsClientId=client)
        for j in range(7):
            p.resetJointState(body, j, float(q[30, j]), physicsClientId=client)
        elbow = torch.tensor(p.getLinkState(body, 3, physicsClientId=client)[4], dtype=torch.float64)
    finally:
        p.disconnect(client)
    box = Box([0.05, 0.05, 0.05], elbow, [0.0, 0.0, 0.0, 1.0])
    report = tp.sim.check_in_pybullet(robot, q, times=times, obstacles=[box, Capsule([3.0, 0, 0], [3.0, 0, 1.0], 0.1)])
    hit = {c.link for c in report.obstacle_collisions if c.other == "box0"}
    assert hit and "lbr_iiwa_link_7" not in hit
    elbow_box, far_capsule = report.obstacle_distances
    assert elbow_box.other_links_min_distance < 0 < elbow_box.tool_link_min_distance
    assert far_capsule.obstacle == "capsule1" and far_capsule.min_distance > 1.0
    assert not any(c.other == "capsule1" for c in report.obstacle_collisions)


def test_without_obstacles_the_distance_is_infinite_and_batches_stack(robot, motion):
    q, times, position = motion
    alone = tp.sim.check_in_pybullet(robot, q[:20], times=times[:20])
    assert alone.obstacle_distances == [] and math.isinf(alone.min_obstacle_distance_m)
    assert bool(torch.isinf(alone.min_obstacle_distance).all())
    far = Sphere(position[10] + torch.tensor([0.0, 0.0, 5.0], dtype=torch.float64), 0.05)
    batch = tp.sim.check_in_pybullet(robot, torch.stack([q[:20], q[:20].flip(0)]), times=times[:20], obstacles=[far],
                                     obstacle_query_distance=0.5)
    # beyond the query distance: not resolved, reported as inf rather than a wrong number
    assert batch.min_obstacle_distance.shape == (2, 20) and bool(torch.isinf(batch.min_obstacle_distance).all())
    assert [d.link for _, d in batch.obstacle_distances] == ["", ""]


@pytest.mark.parametrize(
    "obstacles, error, match",
    [
        ([Sphere(torch.zeros(2, 3), torch.ones(2))], ValueError, r"obstacles\[0\].*one 3-D obstacle"),
        ([Sphere([0.0, 0.0], 1.0)], ValueError, r"obstacles\[0\].*one 3-D obstacle"),
        (3.0, TypeError, "obstacles must be"),
        ([Box([0.1, 0.1, 0.1], [2.0, 0, 0]), object()], TypeError, r"obstacles\[1\]"),
    ],
)
def test_bad_obstacles_raise(robot, motion, obstacles, error, match):
    q, times, _ = motion
    with pytest.raises(error, match=match):
        tp.sim.check_in_pybullet(robot, q[:5], times=times[:5], obstacles=obstacles)


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), "far"])
def test_bad_query_distance_raises(robot, motion, bad):
    q, times, _ = motion
    with pytest.raises(ValueError, match="obstacle_query_distance"):
        tp.sim.check_in_pybullet(robot, q[:5], times=times[:5], obstacle_query_distance=bad)
