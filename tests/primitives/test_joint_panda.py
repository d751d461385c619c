"""A joint-space primitive on the Franka Panda (tight joint limits): synthetic joint
demonstrations (no data files needed) adapted to a via-pose and to a joint via-point pushed
towards a limit; forward kinematics meets the via-pose, the limits hold by constraint, and the
result replays in PyBullet."""

from __future__ import annotations

import math

import pytest
import torch

import torchpwlfd as tp
from torchpwlfd.orientation import geodesic_distance, quaternion_exp, quaternion_multiply

pytestmark = pytest.mark.usefixtures("one_torch_thread")

DURATION = 4.0
READY = (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785)  # Franka's ready posture (rad)
GOAL = (0.6, -0.3, 0.3, -1.9, 0.2, 1.9, 0.5)


def demonstrations() -> list[tp.Demonstration]:
    """Three minimum-jerk joint motions from the ready posture to near ``GOAL``, 100 Hz."""
    t = torch.linspace(0.0, DURATION, 401, dtype=torch.float64)
    s = (t / DURATION).unsqueeze(-1)
    profile = 10 * s**3 - 15 * s**4 + 6 * s**5
    start, goal = torch.tensor(READY, dtype=torch.float64), torch.tensor(GOAL, dtype=torch.float64)
    return [tp.Demonstration(t, start + profile * (goal + offset - start) + 0.02 * offset * torch.sin(math.pi * s))
            for offset in (-0.03, 0.0, 0.03)]


@pytest.fixture(scope="module")
def panda():
    pytest.importorskip("pybullet_data")
    return tp.robots.panda()


@pytest.fixture(scope="module")
def model(panda):
    return tp.JointMovementPrimitive(panda).fit(demonstrations())


def test_via_pose_on_the_panda_is_met_inside_the_limits_and_replays_in_pybullet(panda, model):
    t_v = torch.tensor([2.0], dtype=torch.float64)
    position, quaternion = model.predict_pose(t_v)
    position = position + torch.tensor([0.04, -0.03, 0.03], dtype=torch.float64)  # 5.8 cm
    turn = quaternion_exp(torch.tensor([[0.0, 0.0, math.radians(15)]], dtype=torch.float64))
    quaternion = quaternion_multiply(turn, quaternion)
    vias = tp.PoseViaPoints(t=t_v, position=position, quaternion=quaternion)
    adapted = model.adapt(vias)
    reached_p, reached_q = adapted.pose(t_v)
    assert float((reached_p - position).norm()) <= 1e-6  # the contract, m
    assert float(geodesic_distance(reached_q, quaternion).max()) <= 1e-5  # the contract, rad
    grid = torch.linspace(0.0, DURATION, 401, dtype=torch.float64)
    q = adapted(grid)
    assert bool(panda.within_limits(q).all())
    report = tp.sim.check_in_pybullet(panda, q, times=grid, via_points=vias)
    assert report.max_position_error_m <= 5e-3 and report.max_orientation_error_rad <= 0.05
    assert report.joint_limit_violations == [] and report.collisions == []
    assert bool(report.via_points_reached.all())


def test_joint_via_point_pushed_towards_a_panda_limit_is_kept_inside(panda, model):
    # joint 3 (the elbow) moves from -2.36 to -1.9 rad; its upper limit is -0.07 rad
    t_v = torch.tensor([1.5], dtype=torch.float64)
    q_v = model.predict(t_v)[0].clone()
    q_v[0, 3] = float(panda.joint_upper[3]) - 0.005
    vias = tp.ViaPoints(t=t_v, y=q_v)
    grid = torch.linspace(0.0, DURATION, 8001, dtype=torch.float64)  # 0.5 ms: finer than the check grid
    plain = model.gp.adapt(vias)(grid)
    assert float(plain[:, 3].max()) > float(panda.joint_upper[3])  # the case this test is about
    adapted = model.adapt(vias)
    q = adapted(grid)
    assert int(adapted.n_limit_points) >= 1
    assert bool(panda.within_limits(q).all())
    # met to cond x eps x scale (joints ~3 rad); the formula's float32 validation:
    # tests/test_joint.py::test_joint_via_point_bound_holds_in_float32
    cond = float(adapted.adapted.condition_number().max())
    assert float((adapted(t_v) - q_v).abs().max()) <= 64 * cond * torch.finfo(torch.float64).eps * 3
