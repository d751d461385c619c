"""The online loop with a moving obstacle: no commanded target ever collides."""

from __future__ import annotations

import math

import pytest
import torch

import torchpwlfd as tp
from torchpwlfd.obstacles import Sphere, signed_distances
from torchpwlfd.online import OnlineAdaptationLoop

# the demonstration, the robot fixture and the observation are the ones of the loop's own tests
from test_online import DURATION, VIA_TIMES, Observation, reach_demonstration, robot  # noqa: F401,E402

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def primitive():
    return tp.PoseMovementPrimitive().fit([reach_demonstration(arc_height=0.0)])  # a straight reach


def _sweep(primitive, robot, aware: bool) -> tuple[float, int, int]:
    """Run the reach while a sphere rises through the path where the tool is at t = 1.5 s, at
    that time. Returns the smallest signed distance of a commanded target and the tick counts
    (all, blocked)."""
    clearance, radius = 0.01, 0.03
    loop = OnlineAdaptationLoop(primitive, robot, VIA_TIMES, clearance=clearance)
    p, q = primitive.predict(VIA_TIMES)
    vias = Observation(p + torch.tensor([0.02, 0.0, 0.0], dtype=torch.float64), q)
    meet = primitive.predict(torch.tensor([1.5], dtype=torch.float64))[0][0]
    velocity = torch.tensor([0.0, 0.0, 0.1], dtype=torch.float64)  # m/s
    start = meet - 1.5 * velocity
    worst, ticks, blocked = math.inf, 0, 0
    t = 0.0
    while t < DURATION - 1e-9:
        obstacle = Sphere(start + velocity * t, radius)
        tick = loop.step(t, vias, obstacles=[obstacle] if aware else None)
        position, _ = robot.forward_kinematics(tick.q_next.unsqueeze(0))
        phi, _ = signed_distances([obstacle], position.reshape(1, 1, 3))
        worst = min(worst, float(phi.min()))
        ticks += 1
        blocked += tick.report.has("obstacle_blocked")
        t += loop.control_period
    return worst, ticks, blocked


def test_a_moving_obstacle_never_yields_a_colliding_target(primitive, robot):
    clearance, ik_tolerance = 0.01, 2e-3
    worst_unaware, _, _ = _sweep(primitive, robot, aware=False)
    assert worst_unaware < 0  # without obstacle updates the targets run into it
    worst, ticks, blocked = _sweep(primitive, robot, aware=True)
    # the commanded target is the plan's pose at t_next up to the IK position tolerance
    assert worst >= clearance - ik_tolerance
    assert ticks >= 80 and blocked < ticks // 2  # it plans around, it does not just stop


def test_set_obstacles_validates(primitive, robot):
    loop = OnlineAdaptationLoop(primitive, robot, VIA_TIMES)
    with pytest.raises(ValueError, match="obstacles"):
        loop.set_obstacles([Sphere([0.0, 0.0], 0.1)])
    with pytest.raises(ValueError, match="clearance"):
        loop.set_obstacles([], clearance=-0.1)
