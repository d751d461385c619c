"""End to end: learn a pose primitive from a demonstration, adapt it to two moved and turned
via-poses, turn the adapted poses into iiwa joint targets, replay them in PyBullet."""

from __future__ import annotations

import math

import pytest
import torch

import torchpwlfd as tp
from torchpwlfd.orientation import geodesic_distance, quaternion_exp, quaternion_multiply, quaternion_to_matrix

pybullet = pytest.importorskip("pybullet")

SHIFT_M = 0.10
TURN_RAD = math.radians(30)
# Distance from joint 2 (the shoulder, 0.36 m above the base) to the wrist centre (joint 6) at full
# stretch: 0.42 m (joint 2 -> 4) + 0.40 m (joint 4 -> 6) in pybullet_data's kuka_iiwa/model.urdf.
ARM_REACH_M = 0.82
SHOULDER_HEIGHT_M = 0.36
FLANGE_TO_WRIST_M = 0.081


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def wrist_distance_from_shoulder(demo, base_position):
    """`(N,)` m: the wrist centre lies 0.081 m behind the flange along the flange's z axis."""
    wrist = demo.position - FLANGE_TO_WRIST_M * quaternion_to_matrix(demo.quaternion)[..., :, 2]
    shoulder = torch.tensor(base_position, dtype=torch.float64) + torch.tensor([0.0, 0.0, SHOULDER_HEIGHT_M])
    return (wrist - shoulder).norm(dim=-1)


def moved_via_poses(pmodel, demo):
    """Two via-poses at 30 % and 70 % of the demonstration: the learned mean pose moved 10 cm
    (up; sideways-forward) and turned 30 degrees (about the world z axis; about the world x axis)."""
    t_v = demo.t[0] + torch.tensor([0.3, 0.7], dtype=torch.float64) * demo.duration
    p_prior, q_prior = pmodel.predict(t_v)
    shift = SHIFT_M * torch.tensor([[0.0, 0.0, 1.0], [1 / math.sqrt(2), -1 / math.sqrt(2), 0.0]], dtype=torch.float64)
    turn = TURN_RAD * torch.tensor([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]], dtype=torch.float64)
    q_v = quaternion_multiply(quaternion_exp(turn), q_prior)
    return t_v, p_prior, q_prior, p_prior + shift, q_v


def learn_adapt_solve_replay(demo, robot):
    pmodel = tp.PoseMovementPrimitive().fit([demo])
    t_v, p_prior, q_prior, p_v, q_v = moved_via_poses(pmodel, demo)
    vias = tp.PoseViaPoints(t=t_v, position=p_v, quaternion=q_v)
    pos, quat = pmodel.adapt(vias)(demo.t)
    ik = robot.inverse_kinematics(pos, quat, times=demo.t)
    report = tp.sim.check_in_pybullet(robot, ik.q, position=pos, quaternion=quat, times=demo.t, via_points=vias)
    return ik, report, (t_v, p_prior, q_prior, p_v, q_v)


def assert_executable(robot, ik, report, vias):
    t_v, p_prior, q_prior, p_v, q_v = vias
    assert ik.all_reachable, ik
    assert ik.velocity_ok
    assert robot.within_limits(ik.q).all()
    assert report.max_position_error_m <= 5e-3
    assert report.max_orientation_error_rad <= 0.05
    assert report.joint_limit_violations == []
    assert report.collisions == []
    assert report.via_points_reached.all()
    assert report.ok
    # the simulated arm really went to the moved via-poses, 10 cm and 30 degrees off the learned mean
    assert (report.via_point_position_error <= 5e-3).all()
    assert (report.via_point_orientation_error <= 0.05).all()
    index = torch.searchsorted(report.times, t_v).clamp(max=report.times.numel() - 1)
    moved = (report.simulated_position[index] - p_prior).norm(dim=-1)
    turned = geodesic_distance(report.simulated_quaternion[index], q_prior)
    assert (moved > SHIFT_M - 0.01).all() and (turned > TURN_RAD - 0.05).all()


def test_real_iiwa_demonstration_adapted_and_replayed(shared_data):
    """obstacle_2.csv: a real kinesthetic iiwa recording (1179 samples, non-uniform time).

    Its positions are 0.74-0.91 m in front of the recording robot's base with the flange pointing
    down, which puts the wrist centre 0.81-0.92 m from the shoulder of pybullet_data's iiwa at the
    world origin, beyond its 0.82 m reach (the recording robot had another base or tool). The
    robot is therefore placed 0.2 m further forward (base at x = 0.2 m): wrist distances
    0.63-0.72 m, which leaves room for the 10 cm via-point moves.
    """
    demo = tp.data.load_pose_csv(shared_data / "iiwa" / "obstacle_2.csv")
    assert demo.n_samples > 1000
    assert wrist_distance_from_shoulder(demo, (0.0, 0.0, 0.0)).max() > ARM_REACH_M + 0.05
    base = (0.2, 0.0, 0.0)
    assert wrist_distance_from_shoulder(demo, base).max() < ARM_REACH_M - 0.09
    robot = tp.robots.IIWA(base_position=base)
    ik, report, vias = learn_adapt_solve_replay(demo, robot)
    assert report.simulated_position.shape == (demo.n_samples, 3)
    assert_executable(robot, ik, report, vias)


def test_shipped_recording_adapted_and_replayed():
    """The same pipeline on the recorder's shipped asset (no shared data needed)."""
    demo = tp.data.load_pose_csv(tp.sim.DEFAULT_DEMONSTRATION_CSV)
    assert demo.n_samples == 505
    robot = tp.robots.IIWA()
    ik, report, vias = learn_adapt_solve_replay(demo, robot)
    assert_executable(robot, ik, report, vias)
