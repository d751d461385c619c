"""Inverse kinematics at the edge of a 6-DoF arm's workspace, against a closed-form reach.

The arm is written here: base yaw, shoulder and elbow pitch (links L1, L2), a spherical wrist
(three axes through one point W) and a tool D beyond W along the last link. W is then fixed by the
tool pose alone, ``W = p - D z`` (``z`` the tool's third axis), and a tool pose is exactly
reachable only if ``|W - S| <= L1 + L2`` (S the shoulder point): an oracle for the IK report.
Just beyond that reach, a tool tilted by a fraction of the orientation tolerance brings W back in;
the IK must find such a pose within both tolerances (it used to converge to the whole gap as
position error), and must flag what no pose within the tolerances reaches.
"""

from __future__ import annotations

import math

import pytest
import torch

import torchpwlfd as tp
from torchpwlfd.orientation import quaternion_to_matrix

pytestmark = pytest.mark.usefixtures("one_torch_thread")

H, L1, L2, D = 0.1, 0.25, 0.2, 0.2  # m: shoulder height, upper arm, forearm, wrist to tool
TOL = (1e-3, 1e-2)  # m, rad: inverse_kinematics' default tolerances
# No pose within TOL reaches a target whose W lies beyond L1 + L2 by more than this (m): the tool
# point may be TOL[0] off, and a tilt of TOL[1] moves W by at most D * TOL[1].
PROVABLY_OUT = TOL[0] + D * TOL[1]
# pytorch-kinematics parses the URDF's numbers in float32: lengths off by up to 2^-24 relative,
# the chain's 0.65 m by ~4e-8 m; a bound of 1e-7 m keeps that apart from any real gap (>= 1e-3 m)
URDF_ROUNDING = 1e-7

JOINTS = [  # name, axis, origin of the joint in its parent link (m)
    ("yaw", "0 0 1", f"0 0 {H}"),
    ("shoulder", "0 1 0", "0 0 0"),
    ("elbow", "0 1 0", f"0 0 {L1}"),
    ("wrist_pitch", "0 1 0", f"0 0 {L2}"),
    ("wrist_yaw", "0 0 1", "0 0 0"),
    ("wrist_roll", "1 0 0", "0 0 0"),
]


def _urdf() -> str:
    links = "".join(f'<link name="link_{i}"/>' for i in range(len(JOINTS) + 1)) + '<link name="tool"/>'
    joints = "".join(
        f'<joint name="{name}" type="revolute"><parent link="link_{i}"/><child link="link_{i + 1}"/>'
        f'<origin xyz="{origin}" rpy="0 0 0"/><axis xyz="{axis}"/>'
        f'<limit lower="-3.14159" upper="3.14159" effort="10" velocity="3"/></joint>'
        for i, (name, axis, origin) in enumerate(JOINTS)
    )
    tool = (
        f'<joint name="tool_joint" type="fixed"><parent link="link_{len(JOINTS)}"/><child link="tool"/>'
        f'<origin xyz="0 0 {D}" rpy="0 0 0"/></joint>'
    )
    return f'<?xml version="1.0"?><robot name="boundary_arm">{links}{joints}{tool}</robot>'


@pytest.fixture(scope="module")
def arm(tmp_path_factory):
    path = tmp_path_factory.mktemp("boundary_arm") / "arm.urdf"
    path.write_text(_urdf())
    return tp.robots.Arm.from_urdf(path, "tool")


def targets_beyond_reach(gap: torch.Tensor):
    """Tool poses whose W lies ``gap (T,)`` m beyond the reach, straight out along +x from S, the
    tool pointing up (perpendicular to the arm, so a tilt moves W along the arm)."""
    shoulder = torch.tensor([0.0, 0.0, H], dtype=torch.float64)
    x, z = torch.tensor([1.0, 0, 0], dtype=torch.float64), torch.tensor([0.0, 0, 1], dtype=torch.float64)
    wrist = shoulder + (L1 + L2 + gap).unsqueeze(-1) * x
    position = wrist + D * z
    quaternion = torch.tensor([0.0, 0, 0, 1], dtype=torch.float64).expand(gap.shape[0], 4)
    return position, quaternion


def wrist_gap(position: torch.Tensor, quaternion: torch.Tensor) -> torch.Tensor:
    """How far (m) the wrist point of tool poses ``(T, 3)``, ``(T, 4)`` lies beyond the reach."""
    shoulder = torch.tensor([0.0, 0.0, H], dtype=torch.float64)
    wrist = position - D * quaternion_to_matrix(quaternion)[..., :, 2]
    return (wrist - shoulder).norm(dim=-1) - (L1 + L2)


def test_the_closed_form_reach_matches_the_arm(arm):
    # stretched along +x, tool up: W at exactly L1 + L2 from S
    q = torch.tensor([[0.0, math.pi / 2, 0.0, -math.pi / 2, 0.0, 0.0]], dtype=torch.float64)
    position, quaternion = arm.forward_kinematics(q)
    expected_p, expected_q = targets_beyond_reach(torch.zeros(1, dtype=torch.float64))
    assert float((position - expected_p).abs().max()) <= URDF_ROUNDING
    assert float(tp.orientation.geodesic_distance(quaternion, expected_q).max()) <= 1e-7  # sqrt(eps): the geodesic near 0, rad
    # random configurations never put W beyond the reach
    g = torch.Generator().manual_seed(0)
    q = (torch.rand(2000, 6, generator=g, dtype=torch.float64) - 0.5) * 2 * math.pi
    assert float(wrist_gap(*arm.forward_kinematics(q)).max()) <= URDF_ROUNDING


def test_poses_just_beyond_reach_are_reached_within_the_tolerances(arm):
    # W 1.2 to 2 mm beyond the reach: no exact solution, but a tilt of ~4 mrad (4 x gap / D x 0.2,
    # the least squares in tolerances) with ~0.3 mm position error is within both tolerances
    gap = torch.linspace(1.2e-3, 2e-3, 5, dtype=torch.float64)
    position, quaternion = targets_beyond_reach(gap)
    q0 = torch.tensor([0.0, 1.2, 0.4, -1.6, 0.1, -0.1], dtype=torch.float64)
    ik = arm.inverse_kinematics(position, quaternion, q0=q0)
    assert ik.all_reachable, ik
    assert float(ik.position_error.max()) <= TOL[0] and float(ik.orientation_error.max()) <= TOL[1]
    # the reached poses themselves stay within the reach: error bounded below by the gap
    reached_p, reached_q = arm.forward_kinematics(ik.q)
    assert float(wrist_gap(reached_p, reached_q).max()) <= URDF_ROUNDING
    # the triangle inequality: the tool point's error plus W's move by the tilt cover the gap
    assert bool((ik.position_error + D * ik.orientation_error >= gap - URDF_ROUNDING).all())


def test_a_trajectory_through_the_reach_is_flagged_exactly_where_no_pose_within_tolerance_exists(arm):
    gap = torch.linspace(-10e-3, 10e-3, 41, dtype=torch.float64)
    position, quaternion = targets_beyond_reach(gap)
    q0 = torch.tensor([0.0, 1.2, 0.4, -1.6, 0.1, -0.1], dtype=torch.float64)
    ik = arm.inverse_kinematics(position, quaternion, q0=q0)
    inside, just_beyond, out = gap <= 0, (gap > 0) & (gap <= 2e-3), gap > PROVABLY_OUT
    assert bool(ik.reachable[inside].all())
    assert bool(ik.reachable[just_beyond].all())
    assert not bool(ik.reachable[out].any())
    assert bool((ik.position_error + D * ik.orientation_error >= gap.clamp(min=0) - URDF_ROUNDING).all())


def test_the_retry_within_tolerance_gives_a_batch_what_it_gives_each_trajectory(arm):
    gaps = torch.stack([
        torch.linspace(-4e-3, 2e-3, 13, dtype=torch.float64),
        torch.linspace(2e-3, 0.5e-3, 13, dtype=torch.float64),
    ])
    targets = [targets_beyond_reach(g) for g in gaps]
    position, quaternion = torch.stack([t[0] for t in targets]), torch.stack([t[1] for t in targets])
    q0 = torch.tensor([0.0, 1.2, 0.4, -1.6, 0.1, -0.1], dtype=torch.float64)
    batch = arm.inverse_kinematics(position, quaternion, q0=q0)
    assert batch.all_reachable
    for i in range(2):
        alone = arm.inverse_kinematics(position[i], quaternion[i], q0=q0)
        assert torch.equal(alone.reachable, batch.reachable[i])  # boolean verdicts, not floats: the same decision per trajectory
        # the same iterations on the same numbers; batched LAPACK may round differently, and the
        # near-singular steps at the reach amplify that by up to ~1/sigma_min ~ 1e3
        assert float((alone.q - batch.q[i]).abs().max()) <= 1e-9
