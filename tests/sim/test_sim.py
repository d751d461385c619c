"""tests for torchpwlfd/sim: the PyBullet check and the simulated kinesthetic recorder."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
import torch

import torchpwlfd as tp
from torchpwlfd.orientation import geodesic_distance

from conftest import rounding_tol

pybullet = pytest.importorskip("pybullet")


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def robot():
    return tp.robots.IIWA()


@pytest.fixture(scope="module")
def tooled():
    return tp.robots.IIWA(
        base_position=(0.2, 0.1, 0.05),
        base_quaternion=(0.0, 0.0, math.sin(0.3), math.cos(0.3)),
        tool_position=(0.0, 0.0, 0.1),
        tool_quaternion=(0.0, 0.0, math.sin(0.4), math.cos(0.4)),
    )


def reach(T=150, duration=1.5):
    """A smooth joint motion (minimum jerk between two configurations) and its times."""
    path = tp.sim.minimum_jerk_path(
        [[0.0, 0.6, 0.0, -1.3, 0.0, 1.1, 0.0], [0.6, 0.9, 0.2, -1.0, -0.2, 1.2, 0.4]], duration
    )
    times = torch.linspace(0, duration, T, dtype=torch.float64)
    return torch.tensor(np.stack([path(float(t)) for t in times])), times


def test_replay_tracks_commanded_poses(tooled):
    q, times = reach()
    report = tp.sim.check_in_pybullet(tooled, q, times=times)
    assert isinstance(report, tp.sim.SimulationReport)
    assert report.simulated_position.shape == (150, 3) and report.simulated_quaternion.shape == (150, 4)
    assert report.max_position_error_m < 1e-4 and report.max_orientation_error_rad < 1e-4
    assert report.rms_position_error_m <= report.max_position_error_m
    assert report.joint_limit_violations == [] and report.collisions == []
    assert report.ok
    # the simulated pose agrees with pytorch-kinematics' FK of the simulated joints (both are
    # interpolated between 240 Hz physics steps, joints and poses separately: 1e-5 covers that)
    position, quaternion = tooled.forward_kinematics(report.simulated_q)
    assert (position - report.simulated_position).norm(dim=-1).max() < 1e-5
    assert geodesic_distance(quaternion, report.simulated_quaternion).max() < 1e-5


def test_pybullet_default_gains_lag(robot):
    """Why the check uses positionGain = 1: PyBullet's default 0.1 lags by centimetres."""
    q, times = reach()
    stiff = tp.sim.check_in_pybullet(robot, q, times=times)
    default = tp.sim.check_in_pybullet(robot, q, times=times, position_gain=0.1)
    assert default.max_position_error_m > 5e-3
    assert default.max_position_error_m > 100 * stiff.max_position_error_m


def test_commanded_poses_and_via_points(robot):
    q, times = reach()
    position, quaternion = robot.forward_kinematics(q)
    offset = position.clone()
    offset[:, 2] += 0.003  # the commanded path 3 mm above what the targets do
    report = tp.sim.check_in_pybullet(robot, q, offset, quaternion, times=times)
    assert 2.9e-3 < report.max_position_error_m < 3.1e-3
    assert 2.9e-3 < report.rms_position_error_m < 3.1e-3
    assert report.ok  # within the default 5 mm
    assert not tp.sim.check_in_pybullet(robot, q, offset, quaternion, times=times, tolerance=(1e-3, 0.05)).ok

    k = 75
    via = [
        (float(times[k]), position[k], quaternion[k]),  # on the path: reached
        (float(times[k]), position[k] + torch.tensor([0.02, 0.0, 0.0], dtype=torch.float64), quaternion[k]),
        (float(times[-1]), position[-1], torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=torch.float64)),
    ]
    report = tp.sim.check_in_pybullet(robot, q, times=times, via_points=via)
    assert report.via_points_reached.tolist() == [True, False, False]  # booleans
    assert report.via_point_position_error[0] < 1e-4
    assert abs(float(report.via_point_position_error[1]) - 0.02) < 1e-4
    assert not report.ok
    # an object with .t/.position/.quaternion (tp.PoseViaPoints-like), NaN = free orientation
    from types import SimpleNamespace

    vias = SimpleNamespace(
        t=times[[k]], position=position[[k]], quaternion=torch.full((1, 4), float("nan"), dtype=torch.float64)
    )
    report = tp.sim.check_in_pybullet(robot, q, times=times, via_points=vias)
    assert report.via_points_reached.tolist() == [True]  # booleans
    assert torch.isnan(report.via_point_orientation_error).all()


def test_targets_outside_limits_are_flagged(robot):
    q, times = reach()
    q = q.clone()
    q[40:60, 3] = -2.3  # joint 4's limit is -2.094 rad
    report = tp.sim.check_in_pybullet(robot, q, times=times)
    targets = [v for v in report.joint_limit_violations if v.source == "target"]
    assert len(targets) == 1
    violation = targets[0]
    assert violation.joint == 3 and violation.joint_name == "lbr_iiwa_joint_4"
    assert violation.n_samples == 20
    assert abs(violation.excess - (2.3 - 2.09439510239)) < 1e-9  # the limit 2 pi / 3 written to 11 decimals: 3e-12 off
    assert abs(violation.first_time - float(times[40])) < rounding_tol(times[40])  # the sample's time itself
    assert not report.ok


def test_self_collision_of_a_folded_wrist(robot):
    straight = torch.zeros(2, 7, dtype=torch.float64)
    assert tp.sim.check_in_pybullet(robot, straight).collisions == []
    folded = torch.tensor([[0.0, 0.0, 0.0, 0.0, 0.0, 2.09, 0.0]] * 2, dtype=torch.float64)
    report = tp.sim.check_in_pybullet(robot, folded)
    pairs = {(c.kind, c.link, c.other_link) for c in report.self_collisions}
    assert ("self", "lbr_iiwa_link_5", "lbr_iiwa_link_7") in pairs
    assert all(c.min_distance <= 0 for c in report.collisions)
    assert not report.ok


def test_obstacles_box_and_urdf(robot):
    q, times = reach()
    position, _ = robot.forward_kinematics(q)
    middle = position[75]
    box = ((0.05, 0.05, 0.05), middle, (0.0, 0.0, 0.0, 1.0))
    far_box = ((0.05, 0.05, 0.05), (2.0, 2.0, 0.0), (0.0, 0.0, 0.0, 1.0))
    report = tp.sim.check_in_pybullet(robot, q, times=times, obstacles=[far_box, box])
    hits = report.obstacle_collisions
    assert hits and {c.other for c in hits} == {"box1"}
    assert min(c.min_distance for c in hits) < 0
    assert not report.ok
    import pybullet_data

    cube = os.path.join(pybullet_data.getDataPath(), "cube_small.urdf")  # 5 cm cube
    report = tp.sim.check_in_pybullet(robot, q, times=times, obstacles=[(cube, middle, (0.0, 0.0, 0.0, 1.0))])
    assert {c.other for c in report.obstacle_collisions} == {"cube_small.urdf"}
    clear = tp.sim.check_in_pybullet(robot, q, times=times, obstacles=[far_box])
    assert clear.collisions == [] and clear.ok


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["f64", "f32"])
def test_batched_check_equals_single_checks(robot, dtype):
    # float32 (f32): the validation of the rounding bound below, the same formula at eps32
    q, times = reach(T=60, duration=0.6)
    q = q.to(dtype)
    batch = torch.stack([q, q.flip(0)]).reshape(2, 1, 60, 7)
    report = tp.sim.check_in_pybullet(robot, batch, times=times)
    assert isinstance(report, tp.sim.BatchSimulationReport)
    assert report.batch_shape == (2, 1) and len(report) == 2
    assert report.simulated_position.shape == (2, 1, 60, 3)
    assert report.rms_position_error_m.shape == (2, 1)
    for i, single_q in enumerate((q, q.flip(0))):
        single = tp.sim.check_in_pybullet(robot, single_q, times=times)
        # the same PyBullet steps for each member (the world is reset): at most one rounding of the
        # ~1 m positions per physics step (240 Hz) if any state carried over
        steps = int(240 * float(times[-1] - times[0])) + 1
        torch.testing.assert_close(report[i].simulated_position, single.simulated_position, atol=rounding_tol(1.0, dtype, n=steps), rtol=0)
    assert report.ok
    assert report.max_position_error_m == max(r.max_position_error_m for r in report)  # a max selects one of the same floats


def test_float32_and_inputs_untouched(robot):
    q, times = reach(T=30, duration=0.3)
    q32 = q.float()
    before = q32.clone()
    report = tp.sim.check_in_pybullet(robot, q32, times=times)
    assert report.simulated_position.dtype == torch.float32
    assert torch.equal(q32, before)  # input untouched: compared with its copy


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        (dict(q=torch.zeros(1, 7)), ValueError, "q"),
        (dict(q=torch.zeros(5, 6)), ValueError, "q"),
        (dict(q=torch.full((5, 7), float("nan"))), ValueError, "q"),
        (dict(times=torch.tensor([0.0, 0.1, 0.1, 0.2, 0.3])), ValueError, "times"),
        (dict(times=torch.arange(4.0)), ValueError, "times"),
        (dict(position=torch.zeros(5, 3)), ValueError, "quaternion"),
        (dict(position=torch.zeros(5, 3), quaternion=torch.zeros(5, 4)), ValueError, "quaternion"),
        (dict(position=torch.zeros(4, 3), quaternion=torch.tensor([[0.0, 0, 0, 1]] * 4)), ValueError, "position"),
        (dict(via_points=[(9.0, torch.zeros(3), torch.tensor([0.0, 0, 0, 1]))]), ValueError, "via_points.t"),
        (dict(via_points=[(0.01, torch.zeros(3), torch.tensor([0.0, 0, 0, 3]))]), ValueError, "via_points.quaternion"),
        (dict(via_points=3), TypeError, "via_points"),
        (dict(obstacles=[((0.1, 0.1), (0, 0, 0), (0, 0, 0, 1))]), ValueError, "half_extents"),
        (dict(obstacles=[((0.1, 0.1, 0.1), (0, 0, 0), (0, 0, 0, 2))]), ValueError, "quaternion"),
        (dict(obstacles=["/nonexistent/box.urdf"]), ValueError, "obstacles"),
        (dict(obstacles=[42]), TypeError, "obstacles"),
        (dict(tolerance=(0.0, 0.1)), ValueError, "tolerance"),
    ],
)
def test_check_bad_input(robot, kwargs, error, match):
    args = dict(q=torch.zeros(5, 7, dtype=torch.float64))
    args.update(kwargs)
    q = args.pop("q")
    with pytest.raises(error, match=match):
        tp.sim.check_in_pybullet(robot, q, **args)


# ------------------------------------------------------------------------------ recorder
def test_recorder_matches_forward_kinematics(tooled):
    demo, joints = tp.sim.record_demonstration(
        tooled, [[0.0, 0.6, 0.0, -1.3, 0.0, 1.1, 0.0], [0.5, 0.8, 0.1, -1.1, 0.0, 1.2, 0.3]], 1.0, 60.0,
        return_joint_positions=True,
    )
    assert isinstance(demo, tp.PoseDemonstration)
    assert demo.n_samples == 61 and joints.shape == (61, 7)
    torch.testing.assert_close(demo.t, torch.arange(61, dtype=torch.float64) / 60)
    position, quaternion = tooled.forward_kinematics(joints)
    assert (position - demo.position).norm(dim=-1).max() < 1e-6
    assert geodesic_distance(quaternion, demo.quaternion).max() < 1e-5
    # it starts and ends at rest on the waypoints
    torch.testing.assert_close(joints[0], torch.tensor([0.0, 0.6, 0.0, -1.3, 0.0, 1.1, 0.0], dtype=torch.float64), atol=1e-6, rtol=0)
    torch.testing.assert_close(joints[-1], torch.tensor([0.5, 0.8, 0.1, -1.1, 0.0, 1.2, 0.3], dtype=torch.float64), atol=1e-4, rtol=0)


def test_minimum_jerk_path_profile():
    path = tp.sim.minimum_jerk_path([[0.0] * 7, [1.0] * 7], 2.0)
    assert np.allclose(path(0.0), 0.0) and np.allclose(path(2.0), 1.0) and np.allclose(path(1.0), 0.5)
    # minimum jerk: x(t) = 10 s^3 - 15 s^4 + 6 s^5
    assert np.allclose(path(0.5), 10 * 0.25**3 - 15 * 0.25**4 + 6 * 0.25**5)
    via = tp.sim.minimum_jerk_path([[0.0] * 7, [1.0] * 7, [0.0] * 7], 2.0)
    assert np.allclose(via(1.0), 1.0)


def test_shipped_asset_equals_a_fresh_recording():
    path = tp.sim.DEFAULT_DEMONSTRATION_CSV
    assert path.is_file()
    with open(path) as file:
        assert file.readline().strip() == "x,y,z,qx,qy,qz,qw,time"
    table = np.loadtxt(path, delimiter=",", skiprows=1)
    fresh = tp.sim.default_demonstration()
    assert table.shape == (505, 8)
    assert np.allclose(table[:, 7], fresh.t.numpy(), atol=rounding_tol(table[:, 7], n=2), rtol=0)  # repr-printed i x dt
    # the recorder is float64 only: the same clocks compared at float32's eps after a cast each
    assert np.allclose(table[:, 7].astype(np.float32), fresh.t.float().numpy(), atol=rounding_tol(table[:, 7], torch.float32, n=2), rtol=0)
    assert np.abs(table[:, :3] - fresh.position.numpy()).max() < 1e-6
    recorded_q = torch.from_numpy(table[:, 3:7])
    assert geodesic_distance(recorded_q / recorded_q.norm(dim=-1, keepdim=True), fresh.quaternion).max() < 1e-6
    # a reach of ~4 s: moves 0.3-0.6 m, starts and ends at rest
    assert 4.0 <= fresh.duration <= 5.0
    travel = float((fresh.position[-1] - fresh.position[0]).norm())
    assert 0.3 < travel < 0.8
    speed = (fresh.position[1:] - fresh.position[:-1]).norm(dim=-1) / (fresh.t[1:] - fresh.t[:-1])
    assert speed[:2].max() < 0.01 and speed[-2:].max() < 0.01 and speed.max() > 0.15


def test_recorder_bad_input(robot):
    with pytest.raises(ValueError, match="joint limits"):
        tp.sim.record_demonstration(robot, [[0.0] * 7, [0.0, 0.0, 0.0, -2.5, 0.0, 0.0, 0.0]], 1.0)
    with pytest.raises(ValueError, match="rate_hz"):
        tp.sim.record_demonstration(robot, [[0.0] * 7, [0.1] * 7], 1.0, rate_hz=100.0)
    with pytest.raises(ValueError, match="duration"):
        tp.sim.record_demonstration(robot, [[0.0] * 7, [0.1] * 7], 0.0)
    with pytest.raises(ValueError, match="7 joint"):
        tp.sim.record_demonstration(robot, lambda t: np.zeros(6), 1.0)
    with pytest.raises(ValueError, match="waypoints"):
        tp.sim.record_demonstration(robot, [[0.0] * 7], 1.0)
