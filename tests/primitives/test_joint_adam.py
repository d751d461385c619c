"""The paper's ADAM experiment: the right arm's three Grasping demonstrations (joint space, 30 Hz,
DTW) learned, adapted to moved and turned via-poses of the hand and checked on ADAM in PyBullet;
the same for a Cartesian pose demonstration that forward kinematics makes of one of them.

Why one and not the DTW mean of all three in Cartesian space: the grasp is at the UR3's reach (the
elbow of every demonstration straightens, crossing zero), and averaging poses there leaves the
demonstrated arm configuration (shoulder pan about 2.2 rad). The pose mean has stretches whose
only inverse-kinematics solutions put the shoulder pan near -1.7 rad (a half turn away), and a
stretch (t = 5.5-6.0 s) with no solution at all; the adapted mean needs the same shoulder swings.
Each demonstration alone is followed on its own configuration. The test below on the DTW mean
checks that inverse kinematics says so: where the joint velocity limits are broken."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import torchpwlfd as tp
from torchpwlfd.orientation import geodesic_distance, quaternion_exp, quaternion_multiply

pytestmark = pytest.mark.usefixtures("one_torch_thread")

RATE_HZ = 30.0
VIA_T = torch.tensor([12.0, 18.0], dtype=torch.float64)  # s: reaching the grasp, and holding it
# The hand moved 5-10 cm towards the robot (the grasp is near the UR3's reach) and turned 15-30 degrees.
SHIFT = torch.tensor([[-0.06, 0.03, 0.04], [-0.05, -0.05, 0.05]], dtype=torch.float64)
TURN = torch.tensor([[0.0, 0.0, math.radians(20)], [math.radians(25), 0.0, 0.0]], dtype=torch.float64)
TRACKING = (5e-3, 0.05)  # m, rad: the experiment's tracking bound


def load_joint_csv(path, rate_hz: float) -> tp.Demonstration:
    """A joint CSV without a time column as a Demonstration at ``rate_hz``."""
    y = np.loadtxt(path, delimiter=",", skiprows=1)
    return tp.Demonstration(torch.arange(len(y), dtype=torch.float64) / rate_hz, torch.from_numpy(y))


@pytest.fixture(scope="module")
def adam(shared_data):
    pytest.importorskip("pybullet")
    urdf = shared_data.parent / "robots" / "adam" / "robotDummy.urdf"
    if not urdf.is_file():
        pytest.skip(f"the ADAM model is not at {urdf}")
    return tp.robots.adam(arm="right", urdf_path=urdf)


@pytest.fixture(scope="module")
def demos(shared_data):
    return [load_joint_csv(shared_data / "joint" / "adam" / f"Grasping_{i}.csv", RATE_HZ) for i in (1, 2, 3)]


@pytest.fixture(scope="module")
def model(adam, demos):
    return tp.JointMovementPrimitive(adam).fit(demos)


def moved_and_turned(position, quaternion):
    moved = position + SHIFT
    turned = quaternion_multiply(quaternion_exp(TURN), quaternion)
    assert bool(((SHIFT.norm(dim=-1) >= 0.05) & (SHIFT.norm(dim=-1) <= 0.1)).all())
    assert bool(((TURN.norm(dim=-1) >= math.radians(15)) & (TURN.norm(dim=-1) <= math.radians(30))).all())
    return moved, turned


def check_on_adam(adam, q, grid, vias):
    report = tp.sim.check_in_pybullet(adam, q, times=grid, via_points=vias, tolerance=TRACKING)
    assert report.max_position_error_m <= TRACKING[0]
    assert report.max_orientation_error_rad <= TRACKING[1]
    assert bool(report.via_points_reached.all())
    assert report.joint_limit_violations == []
    # ADAM's model ships without meshes: its links have no collision geometry, which the report
    # says; where there is geometry, nothing collides
    assert report.collisions == []
    assert "rb1_right_arm_forearm_link" in report.links_without_collision
    return report


def test_joint_demonstrations_adapted_to_moved_and_turned_hand_poses_run_on_adam(adam, model):
    position, quaternion = moved_and_turned(*model.predict_pose(VIA_T))
    vias = tp.PoseViaPoints(t=VIA_T, position=position, quaternion=quaternion)
    adapted = model.adapt(vias)
    reached_p, reached_q = adapted.pose(VIA_T)
    assert float((reached_p - position).norm(dim=-1).max()) <= 1e-6  # the contract, m
    assert float(geodesic_distance(reached_q, quaternion).max()) <= 1e-5  # the contract, rad
    grid = torch.linspace(*model.time_range, 600, dtype=torch.float64)
    q = adapted(grid)
    assert bool(adam.within_limits(q).all())
    check_on_adam(adam, q, grid, vias)


def test_pose_demonstration_from_forward_kinematics_adapted_and_solved_runs_on_adam(adam, demos):
    # Grasping_1 as a Cartesian demonstration. (Grasping_2 and Grasping_3 alone, adapted in
    # Cartesian space to these via-poses, put the hand beyond the UR3's reach from t = 0; the DTW
    # mean of all three leaves the demonstrated arm configuration: see the module docstring and
    # the next test. The joint-space route above has neither problem.)
    demo = demos[0]
    position, quaternion = adam.forward_kinematics(demo.y)
    pose_model = tp.PoseMovementPrimitive().fit([tp.PoseDemonstration(demo.t, position, quaternion)])
    via_p, via_q = moved_and_turned(*pose_model.predict(VIA_T))
    vias = tp.PoseViaPoints(t=VIA_T, position=via_p, quaternion=via_q)
    grid = torch.linspace(*pose_model.time_range, 600, dtype=torch.float64)
    target_p, target_q = pose_model.adapt(vias)(grid)
    # start from the demonstrated arm configuration, so IK stays on the demonstrated branch
    ik = adam.inverse_kinematics(target_p, target_q, q0=demo.y[0], times=grid)
    assert ik.all_reachable
    check_on_adam(adam, ik.q, grid, vias)


def test_dtw_mean_of_the_pose_demonstrations_needs_shoulder_swings_and_the_ik_report_says_where(adam, demos):
    # the FK of all three demonstrations, DTW-aligned, learned and adapted in Cartesian space
    pose_demos = [tp.PoseDemonstration(d.t, *adam.forward_kinematics(d.y)) for d in demos]
    pose_model = tp.PoseMovementPrimitive().fit(pose_demos)
    via_p, via_q = moved_and_turned(*pose_model.predict(VIA_T))
    vias = tp.PoseViaPoints(t=VIA_T, position=via_p, quaternion=via_q)
    grid = torch.linspace(*pose_model.time_range, 600, dtype=torch.float64)
    target_p, target_q = pose_model.adapt(vias)(grid)
    ik = adam.inverse_kinematics(target_p, target_q, q0=demos[0].y[0], times=grid)
    # every pose is reached within the tolerances (some only by tilting the hand a few mrad: they
    # lie up to 1.2 mm beyond the reach of the wrist) ...
    assert ik.all_reachable
    # ... but not on one arm configuration: the shoulder pan swings by more than a quarter turn
    # between two samples, and the report flags exactly those intervals as too fast
    swings = (ik.q[1:, 0] - ik.q[:-1, 0]).abs() > math.pi / 2
    assert bool(swings.any())
    assert not ik.velocity_ok
    assert bool(ik.velocity_violations[swings].all())
    # the configuration it swings to is more than 3 rad of shoulder pan away (3.9 rad, measured)
    assert float(ik.max_joint_step) >= 3.0

def test_online_loop_runs_the_joint_primitive_on_adam(adam, model):
    from torchpwlfd.online import OnlineAdaptationLoop

    position, quaternion = moved_and_turned(*model.predict_pose(VIA_T))

    class Observation:
        def __init__(self, p, q):
            self.position, self.quaternion = p, q

    loop = OnlineAdaptationLoop(model, adam, VIA_T)
    previous = None
    for k in range(10):
        t = 8.0 + k / 30
        # the measured joints: where the last targets sent the arm (6 of them)
        tick = loop.step(t, Observation(position, quaternion), current_joints=previous)
        assert tick.report.ik_ok, tick.report.events
        assert bool(adam.within_limits(tick.horizon_q).all())
        for i, t_v in enumerate(VIA_T.tolist()):
            index = int(torch.nonzero((tick.horizon_t - t_v).abs() < 1e-9)[0])
            assert float((tick.horizon_position[index] - position[i]).norm()) <= loop.position_tolerance
        previous = tick.q_next
