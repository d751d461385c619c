"""check_in_pybullet and record_demonstration for any Arm: a real iiwa pose demonstration adapted
and replayed on the iiwa and the Panda, ADAM, the robot's own other parts as collisions."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch

import torchpwlfd as tp
from torchpwlfd.orientation import geodesic_distance, quaternion_exp, quaternion_multiply

pybullet = pytest.importorskip("pybullet")
pytestmark = pytest.mark.usefixtures("one_torch_thread")

SHARED = Path(__file__).resolve().parents[2].parent / "shared"
ADAM_URDF = SHARED / "robots" / "adam" / "robotDummy.urdf"
SHIFT_M, TURN_RAD = 0.10, math.radians(30)


@pytest.fixture(scope="module")
def obstacle_demo():
    path = SHARED / "data" / "iiwa" / "obstacle_2.csv"
    if not path.is_file():
        pytest.skip(f"real demonstration data not found at {path}")
    demo = tp.data.load_pose_csv(path)
    model = tp.PoseMovementPrimitive().fit([demo])
    # two via-poses at 30 % and 70 %: the learned mean moved 10 cm (up; sideways-forward), turned 30 degrees
    t_v = demo.t[0] + torch.tensor([0.3, 0.7], dtype=torch.float64) * demo.duration
    p_prior, q_prior = model.predict(t_v)
    shift = SHIFT_M * torch.tensor([[0.0, 0.0, 1.0], [1 / math.sqrt(2), -1 / math.sqrt(2), 0.0]], dtype=torch.float64)
    turn = TURN_RAD * torch.tensor([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]], dtype=torch.float64)
    vias = tp.PoseViaPoints(t=t_v, position=p_prior + shift, quaternion=quaternion_multiply(quaternion_exp(turn), q_prior))
    position, quaternion = model.adapt(vias)(demo.t)
    return demo, vias, position, quaternion, p_prior, q_prior


@pytest.mark.parametrize("name", ["iiwa", "panda"])
def test_real_pose_demonstration_adapted_and_replayed(obstacle_demo, name):
    """obstacle_2.csv (1179 samples, non-uniform time) is 0.74-0.91 m in front of the recording
    robot's base, hand pointing down: beyond both arms' reach from the origin. The iiwa's base goes
    0.2 m forward, the Panda's (shorter reach) 0.3 m. The Panda's path passes near a wrist
    singularity where its joint 7 turns at up to 1.2x its 2.61 rad/s limit at the demonstrated
    speed, so it replays the same path on a clock slowed by 1.5."""
    demo, vias, position, quaternion, p_prior, q_prior = obstacle_demo
    if name == "iiwa":
        arm, slow = tp.robots.IIWA(base_position=(0.2, 0.0, 0.0)), 1.0
    else:
        arm, slow = tp.robots.panda(base_position=(0.3, 0.0, 0.0)), 1.5
    times = demo.t * slow
    vias = tp.PoseViaPoints(t=vias.t * slow, position=vias.position, quaternion=vias.quaternion)
    ik = arm.inverse_kinematics(position, quaternion, times=times)
    assert ik.all_reachable and ik.velocity_ok, ik
    report = tp.sim.check_in_pybullet(arm, ik.q, position=position, quaternion=quaternion, times=times, via_points=vias)
    assert report.max_position_error_m <= 5e-3 and report.max_orientation_error_rad <= 0.05, report
    assert report.joint_limit_violations == [] and report.collisions == [], report.collisions
    assert bool(report.via_points_reached.all()) and report.ok
    # the simulated hand really went 10 cm / 30 degrees away from the learned mean at the via times
    index = torch.searchsorted(report.times, vias.t)
    assert bool(((report.simulated_position[index] - p_prior).norm(dim=-1) > SHIFT_M - 0.01).all())
    assert bool((geodesic_distance(report.simulated_quaternion[index], q_prior) > TURN_RAD - 0.05).all())


def test_panda_at_rest_has_no_self_collision_and_holds_its_fingers():
    panda = tp.robots.panda()
    t = torch.linspace(0, 1, 25, dtype=torch.float64)
    q = panda.clamp(panda.rest_posture + 0.3 * torch.sin(math.pi * t).unsqueeze(-1))
    report = tp.sim.check_in_pybullet(panda, q, times=t)
    assert report.self_collisions == [] and report.ok, report
    # the tool frame is panda_grasptarget: simulated and commanded poses agree to tracking accuracy
    assert report.max_position_error_m < 5e-3
    assert set(report.links_without_collision) == {"panda_link8", "panda_grasptarget"}


def test_recording_on_the_panda_matches_forward_kinematics():
    panda = tp.robots.panda()
    waypoints = torch.stack([panda.rest_posture, panda.clamp(panda.rest_posture + 0.4)])
    demo, joints = tp.sim.record_demonstration(panda, waypoints, duration=1.0, rate_hz=60.0, return_joint_positions=True)
    assert joints.shape == (61, 7) and demo.position.shape == (61, 3)
    position, quaternion = panda.forward_kinematics(joints)
    # PyBullet's link state and pytorch-kinematics compose the same URDF (float32 origins): 1e-6
    assert float((position - demo.position).norm(dim=-1).max()) < 1e-6
    assert float(geodesic_distance(quaternion, demo.quaternion).max()) < 1e-6
    with pytest.raises(ValueError, match="J = 7"):
        tp.sim.record_demonstration(panda, lambda t: [0.0] * 6, duration=0.1, rate_hz=60.0)
    with pytest.raises(ValueError, match=r"q must have shape \(\*B, T, J\) with J = 7"):
        tp.sim.check_in_pybullet(panda, torch.zeros(10, 6, dtype=torch.float64))


def test_adam_right_arm_replayed_without_meshes():
    if not ADAM_URDF.is_file():
        pytest.skip(f"the ADAM model is not at {ADAM_URDF}")
    arm = tp.robots.adam("right", ADAM_URDF)
    times = torch.linspace(0, 2, 60, dtype=torch.float64)
    start = torch.tensor([0.0, -1.2, 1.5, -1.0, -1.5, 0.0], dtype=torch.float64)
    q_path = start + 0.4 * torch.sin(math.pi * times / 2).unsqueeze(-1)
    position, quaternion = arm.forward_kinematics(q_path)
    ik = arm.inverse_kinematics(position, quaternion, q0=start, times=times)
    assert ik.ok
    report = tp.sim.check_in_pybullet(arm, ik.q, position=position, quaternion=quaternion, times=times)
    assert report.max_position_error_m <= 5e-3 and report.max_orientation_error_rad <= 0.05
    assert report.joint_limit_violations == [] and report.collisions == []
    # no mesh could be found, so the arm's links cannot collide and the report says so
    assert "rb1_right_arm_forearm_link" in report.links_without_collision


# Two arms on one base: "mover" turns about z (a 0.5 m box link), "statue" is a second, static arm
# whose box stands 0.4 m away at 90 degrees; a fixed "cap" overlaps the mover's link on purpose.
TWO_ARMS_URDF = """<?xml version="1.0"?>
<robot name="two_arms">
  <link name="base"><collision><geometry><box size="0.1 0.1 0.1"/></geometry></collision></link>
  <link name="mover_link1"><collision><origin xyz="0 0 0.2"/><geometry><box size="0.04 0.04 0.04"/></geometry></collision></link>
  <link name="mover_link2"><collision><origin xyz="0.25 0 0"/><geometry><box size="0.5 0.04 0.04"/></geometry></collision></link>
  <link name="cap"><collision><origin xyz="0.25 0 0"/><geometry><box size="0.1 0.06 0.06"/></geometry></collision></link>
  <link name="tool"/>
  <link name="statue_link"><collision><geometry><box size="0.1 0.1 0.3"/></geometry></collision></link>
  <joint name="mover_j1" type="revolute"><parent link="base"/><child link="mover_link1"/><origin xyz="0 0 0.05"/>
    <axis xyz="0 0 1"/><limit lower="-3" upper="3" velocity="2" effort="100"/></joint>
  <joint name="mover_j2" type="revolute"><parent link="mover_link1"/><child link="mover_link2"/><origin xyz="0 0 0.3"/>
    <axis xyz="0 0 1"/><limit lower="-3" upper="3" velocity="2" effort="100"/></joint>
  <joint name="cap_fixed" type="fixed"><parent link="mover_link2"/><child link="cap"/></joint>
  <joint name="tool_fixed" type="fixed"><parent link="mover_link2"/><child link="tool"/><origin xyz="0.5 0 0"/></joint>
  <joint name="statue_j" type="revolute"><parent link="base"/><child link="statue_link"/><origin xyz="0 0.4 0.35"/>
    <axis xyz="0 0 1"/><limit lower="-1" upper="1" velocity="1" effort="100"/></joint>
</robot>
"""


def test_the_robots_other_parts_count_as_collisions(tmp_path):
    path = tmp_path / "two_arms.urdf"
    path.write_text(TWO_ARMS_URDF)
    arm = tp.robots.Arm.from_urdf(path, "tool")
    assert arm.joint_names == ["mover_j1", "mover_j2"]
    t = torch.linspace(0, 1, 40, dtype=torch.float64)
    # mover_link2 sweeps from pointing along +x (clear) to +y, through the statue's box
    q = torch.stack([torch.zeros_like(t), 0.5 * math.pi * t], -1)
    report = tp.sim.check_in_pybullet(arm, q, times=t)
    hits = {(c.link, c.other_link) for c in report.self_collisions}
    assert ("mover_link2", "statue_link") in hits or ("statue_link", "mover_link2") in hits
    # links rigidly attached (cap on mover_link2) or one joint apart never count
    assert not any({"cap", "mover_link2"} == {a, b} for a, b in hits)
    assert not any({"mover_link1", "mover_link2"} == {a, b} for a, b in hits)
    assert not report.ok
    clear = tp.sim.check_in_pybullet(arm, torch.stack([torch.zeros_like(t), -0.5 * t], -1), times=t)
    assert clear.collisions == [] and clear.ok
