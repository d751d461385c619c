"""The online loop with a moving obstacle: no commanded target ever collides."""

from __future__ import annotations

import math

import pytest
import torch

import torchpwlfd as tp
from torchpwlfd.obstacles import Sphere, signed_distances
from torchpwlfd.online import OnlineAdaptationLoop
from torchpwlfd.orientation import quaternion_exp, quaternion_multiply

pytestmark = pytest.mark.usefixtures("one_torch_thread")

DURATION = 3.0
TOOL_DOWN = torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=torch.float64)
VIA_TIMES = torch.tensor([1.2, 2.1], dtype=torch.float64)


def reach_demonstration() -> tp.PoseDemonstration:
    """A minimum-jerk reach in front of the iiwa, tool pointing down and turning 30 degrees."""
    t = torch.linspace(0.0, DURATION, 121, dtype=torch.float64)
    s = t / DURATION
    profile = (10 * s**3 - 15 * s**4 + 6 * s**5).unsqueeze(-1)
    start = torch.tensor([0.55, -0.2, 0.45], dtype=torch.float64)
    end = torch.tensor([0.5, 0.3, 0.38], dtype=torch.float64)
    position = start + profile * (end - start)
    yaw = torch.zeros(121, 3, dtype=torch.float64)
    yaw[:, 2] = math.radians(30) * profile[:, 0]
    quaternion = quaternion_multiply(quaternion_exp(yaw), TOOL_DOWN.expand(121, 4))
    return tp.PoseDemonstration(t, position, quaternion)


@pytest.fixture(scope="module")
def primitive():
    return tp.PoseMovementPrimitive().fit([reach_demonstration()])


@pytest.fixture(scope="module")
def robot():
    pytest.importorskip("pybullet_data")
    return tp.robots.IIWA()


class _Vias:
    def __init__(self, position, quaternion):
        self.position, self.quaternion = position, quaternion


def _sweep(primitive, robot, aware: bool) -> tuple[float, int, int]:
    """Run the reach while a sphere rises through the path where the tool is at t = 1.5 s, at
    that time. Returns the smallest signed distance of a commanded target and the tick counts
    (all, blocked)."""
    clearance, radius = 0.01, 0.03
    loop = OnlineAdaptationLoop(primitive, robot, VIA_TIMES, clearance=clearance)
    p, q = primitive.predict(VIA_TIMES)
    vias = _Vias(p + torch.tensor([0.02, 0.0, 0.0], dtype=torch.float64), q)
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
