"""tests for torchpwlfd/robots: the iiwa chain (FK against PyBullet), Jacobian, batched IK."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import pytest
import torch

import torchpwlfd as tp
from torchpwlfd.orientation import geodesic_distance, quaternion_multiply

from conftest import rounding_tol

pybullet = pytest.importorskip("pybullet")


pytestmark = pytest.mark.usefixtures("one_torch_thread")


BASE_POSITION = (0.3, -0.2, 0.1)
BASE_QUATERNION = (0.0, 0.0, math.sin(0.35), math.cos(0.35))  # 0.7 rad about z
TOOL_POSITION = (0.01, -0.02, 0.12)
TOOL_QUATERNION = (math.sin(0.2), 0.0, 0.0, math.cos(0.2))  # 0.4 rad about x


@pytest.fixture(scope="module")
def robot():
    return tp.robots.IIWA()


@pytest.fixture(scope="module")
def tooled():
    return tp.robots.IIWA(
        base_position=BASE_POSITION,
        base_quaternion=BASE_QUATERNION,
        tool_position=TOOL_POSITION,
        tool_quaternion=TOOL_QUATERNION,
    )


def random_configurations(robot, n, generator, margin=0.1):
    lower, upper = robot.joint_lower + margin, robot.joint_upper - margin
    return lower + (upper - lower) * torch.rand(n, 7, generator=generator, dtype=torch.float64)


def smooth_joint_trajectories(robot, B, T, generator):
    """Smooth joint paths away from the shoulder/elbow/wrist singularities (q2, q4, q6 != 0)."""
    s = torch.linspace(0, 1, T, dtype=torch.float64).unsqueeze(-1)
    sign = torch.where(torch.rand(B, 1, 7, generator=generator) < 0.5, -1.0, 1.0).double()
    start = (0.5 + 0.7 * torch.rand(B, 1, 7, generator=generator, dtype=torch.float64)) * sign
    start[..., [0, 2, 4, 6]] = 2.4 * (torch.rand(B, 1, 4, generator=generator, dtype=torch.float64) - 0.5)
    amplitude = 0.3 * torch.rand(B, 1, 7, generator=generator, dtype=torch.float64)
    return start + amplitude * torch.sin(2 * math.pi * s)


# --------------------------------------------------------------------------------- model
def test_limits_are_read_from_the_urdf(robot):
    root = ET.parse(robot.urdf_path).getroot()
    joints = {j.get("name"): j.find("limit") for j in root.iter("joint") if j.get("type") == "revolute"}
    assert robot.joint_names == [f"lbr_iiwa_joint_{i}" for i in range(1, 8)]
    for i, name in enumerate(robot.joint_names):
        limit = joints[name]
        assert float(robot.joint_lower[i]) == float(limit.get("lower"))  # the same URDF text parsed: exact
        assert float(robot.joint_upper[i]) == float(limit.get("upper"))  # parsed text
        assert float(robot.velocity_limit[i]) == float(limit.get("velocity"))  # parsed text
        assert float(robot.effort_limit[i]) == float(limit.get("effort"))  # parsed text
    assert robot.urdf_path.endswith("kuka_iiwa/model.urdf")


def test_forward_kinematics_matches_pybullet_link_frame(tooled, robot):
    generator = torch.Generator().manual_seed(1)
    q = random_configurations(robot, 25, generator, margin=0.0)
    client = pybullet.connect(pybullet.DIRECT)
    try:
        for model in (robot, tooled):
            body = pybullet.loadURDF(
                model.urdf_path,
                basePosition=model.base_position.tolist(),
                baseOrientation=model.base_quaternion.tolist(),
                useFixedBase=True,
                physicsClientId=client,
            )
            position, quaternion = model.forward_kinematics(q)
            for k in range(q.shape[0]):
                for j in range(7):
                    pybullet.resetJointState(body, j, float(q[k, j]), physicsClientId=client)
                state = pybullet.getLinkState(body, 6, computeForwardKinematics=True, physicsClientId=client)
                # indices 4, 5: the URDF link frame (0, 1 would be the inertial frame)
                p_ref, q_ref = pybullet.multiplyTransforms(
                    state[4], state[5], model.tool_position.tolist(), model.tool_quaternion.tolist()
                )
                p_ref = torch.tensor(p_ref, dtype=torch.float64)
                q_ref = torch.tensor(q_ref, dtype=torch.float64)
                assert (position[k] - p_ref).norm() < 1e-6
                assert geodesic_distance(quaternion[k], q_ref) < 1e-6
    finally:
        pybullet.disconnect(client)


def test_forward_kinematics_shapes_dtype_and_tool_composition(robot, tooled):
    generator = torch.Generator().manual_seed(2)
    q = random_configurations(robot, 24, generator).reshape(2, 3, 4, 7)
    q_before = q.clone()
    position, quaternion = tooled.forward_kinematics(q)
    assert position.shape == (2, 3, 4, 3) and quaternion.shape == (2, 3, 4, 4)
    assert torch.equal(q, q_before)  # input untouched: compared with its copy
    torch.testing.assert_close(quaternion.norm(dim=-1), torch.ones(2, 3, 4, dtype=torch.float64))
    # Independent composition: world = base * flange * tool, with the default robot's flange pose.
    # FK runs in float64 whatever the dtype, so the bound is validated by perturbation: the same
    # comparison on q moved by 4 ulps (the second pass).
    moved = q * (1 + 4 * float(torch.finfo(torch.float64).eps) * (2 * torch.rand(q.shape, generator=generator, dtype=q.dtype) - 1))
    for q_in, (position, quaternion) in ((q, (position, quaternion)), (moved, tooled.forward_kinematics(moved))):
        flange_p, flange_q = robot.forward_kinematics(q_in)
        base_q = torch.tensor(BASE_QUATERNION, dtype=torch.float64)
        tool_q = torch.tensor(TOOL_QUATERNION, dtype=torch.float64)
        R_base = tp.orientation.quaternion_to_matrix(base_q)
        R_flange = tp.orientation.quaternion_to_matrix(flange_q)
        expected_p = torch.tensor(BASE_POSITION, dtype=torch.float64) + (
            R_base @ (flange_p + (R_flange @ torch.tensor(TOOL_POSITION, dtype=torch.float64)))[..., None]
        ).squeeze(-1)
        expected_q = quaternion_multiply(quaternion_multiply(base_q, flange_q), tool_q)
        # pytorch-kinematics' chain of ~10 rigid transforms vs three composed here: roundings of the reach (~1 m)
        torch.testing.assert_close(position, expected_p, atol=rounding_tol(expected_p.abs().max() + 1.0, n=8 * 10, paths=2), rtol=0)
        assert geodesic_distance(quaternion, expected_q).max() < 1e-9
    position, quaternion = tooled.forward_kinematics(q)
    # float32 in -> float32 out
    p32, q32 = tooled.forward_kinematics(q.float())
    assert p32.dtype == torch.float32 and q32.dtype == torch.float32
    assert (p32.double() - position).abs().max() < 1e-6


def test_jacobian_matches_finite_differences(tooled):
    generator = torch.Generator().manual_seed(3)
    q = random_configurations(tooled, 5, generator)
    J = tooled.jacobian(q)
    assert J.shape == (5, 6, 7)
    h = 1e-6
    for j in range(7):
        dq = torch.zeros(7, dtype=torch.float64)
        dq[j] = h
        p_plus, q_plus = tooled.forward_kinematics(q + dq)
        p_minus, q_minus = tooled.forward_kinematics(q - dq)
        linear = (p_plus - p_minus) / (2 * h)
        # world-frame angular velocity: log(q_plus q_minus^-1) / 2h
        angular = tp.orientation.quaternion_log(
            quaternion_multiply(q_plus, tp.orientation.quaternion_inverse(q_minus))
        ) / (2 * h)
        torch.testing.assert_close(J[:, :3, j], linear, atol=1e-7, rtol=0)
        torch.testing.assert_close(J[:, 3:, j], angular, atol=1e-7, rtol=0)


def test_module_buffers_move_with_to(tooled):
    robot32 = tp.robots.IIWA(base_position=BASE_POSITION).to(torch.float32)
    names = {name for name, _ in robot32.named_buffers()}
    assert {"joint_lower", "joint_upper", "velocity_limit", "base_position", "tool_quaternion"} <= names
    assert all(b.dtype == torch.float32 for b in robot32.buffers())
    q = torch.zeros(7, dtype=torch.float64)
    p64, _ = tp.robots.IIWA(base_position=BASE_POSITION).forward_kinematics(q)
    p32, _ = robot32.forward_kinematics(q)
    assert (p32 - p64).abs().max() < 1e-6


# ------------------------------------------------------------------------------------- IK
def test_ik_round_trip_on_random_configurations(tooled):
    generator = torch.Generator().manual_seed(4)
    q_true = random_configurations(tooled, 40, generator)
    position, quaternion = tooled.forward_kinematics(q_true)
    result = tooled.inverse_kinematics(position.unsqueeze(1), quaternion.unsqueeze(1))
    assert result.q.shape == (40, 1, 7)
    assert result.reachable.all()
    # residuals measured independently from FK of the returned targets
    p_reached, q_reached = tooled.forward_kinematics(result.q)
    assert (p_reached - position.unsqueeze(1)).norm(dim=-1).max() < 1e-4
    assert geodesic_distance(q_reached, quaternion.unsqueeze(1)).max() < 1e-3
    assert result.position_error.max() < 1e-4 and result.orientation_error.max() < 1e-3
    assert tooled.within_limits(result.q).all()


def test_ik_trajectory_is_continuous(robot):
    generator = torch.Generator().manual_seed(5)
    q_true = smooth_joint_trajectories(robot, 4, 150, generator)
    position, quaternion = robot.forward_kinematics(q_true)
    source_step = float((q_true[:, 1:] - q_true[:, :-1]).abs().max())
    for q0 in (None, q_true[:, 0]):
        result = robot.inverse_kinematics(position, quaternion, q0=q0)
        assert result.reachable.all()
        assert result.position_error.max() < 1e-4 and result.orientation_error.max() < 1e-3
        steps = (result.q[:, 1:] - result.q[:, :-1]).abs().amax(-1)
        torch.testing.assert_close(result.max_joint_step, steps.amax(-1))
        # a branch switch (elbow/wrist flip) would be a jump of ~0.5-3 rad between neighbours
        assert result.max_joint_step.max() < 3 * source_step
        assert robot.within_limits(result.q).all()
    # starting from the source's first configuration, the first solution is that configuration
    torch.testing.assert_close(result.q[:, 0], q_true[:, 0], atol=1e-6, rtol=0)


def test_ik_flags_unreachable_poses_and_keeps_limits(robot):
    generator = torch.Generator().manual_seed(6)
    q_true = smooth_joint_trajectories(robot, 1, 30, generator)[0]
    position, quaternion = robot.forward_kinematics(q_true)
    far = position.clone()
    far[10:15] = torch.tensor([3.0, 0.0, 0.5], dtype=torch.float64)  # 3 m away: out of reach
    result = robot.inverse_kinematics(far, quaternion)
    assert not result.reachable[10:15].any()
    assert (result.position_error[10:15] > 1.5).all()
    assert result.reachable[:10].all() and result.reachable[15:].all()
    assert not result.all_reachable and not result.ok
    assert robot.within_limits(result.q).all()
    single = robot.inverse_kinematics(torch.tensor([[3.0, 0.0, 0.0]]), quaternion[:1].float())
    assert not single.reachable.any() and single.q.dtype == torch.float32
    assert robot.within_limits(single.q).all()


def test_ik_batched_equals_looped(tooled):
    generator = torch.Generator().manual_seed(7)
    q_true = smooth_joint_trajectories(tooled, 6, 40, generator)
    position, quaternion = tooled.forward_kinematics(q_true)
    position, quaternion = position.reshape(2, 3, 40, 3), quaternion.reshape(2, 3, 40, 4)
    batched = tooled.inverse_kinematics(position, quaternion)
    assert batched.q.shape == (2, 3, 40, 7) and batched.reachable.shape == (2, 3, 40)
    for i in range(2):
        for j in range(3):
            single = tooled.inverse_kinematics(position[i, j], quaternion[i, j])  # empty batch shape
            assert single.q.shape == (40, 7)
            assert (single.q - batched.q[i, j]).abs().max() < 1e-9
            assert (single.position_error - batched.position_error[i, j]).abs().max() < 1e-9


def test_ik_velocity_report(robot):
    generator = torch.Generator().manual_seed(8)
    q_true = smooth_joint_trajectories(robot, 1, 50, generator)[0]
    position, quaternion = robot.forward_kinematics(q_true)
    slow = torch.linspace(0, 5.0, 50, dtype=torch.float64)
    result = robot.inverse_kinematics(position, quaternion, times=slow)
    expected = (result.q[1:] - result.q[:-1]) / (slow[1:] - slow[:-1]).unsqueeze(-1)
    torch.testing.assert_close(result.joint_velocity, expected)
    assert result.velocity_ok and result.ok
    # the same motion in 5 ms: far beyond the URDF's 10 rad/s
    fast = robot.inverse_kinematics(position, quaternion, times=slow / 1000)
    assert fast.velocity_ok is False and not fast.ok
    assert fast.velocity_violations.shape == (49,)
    assert torch.equal(fast.velocity_violations, (fast.joint_velocity.abs() > 10.0).any(-1))  # booleans: the same comparison on the same velocities
    assert robot.inverse_kinematics(position, quaternion).velocity_ok is None
    # a user's (stricter) velocity limits replace the URDF's
    strict = tp.robots.IIWA(velocity_limit=[1e-3] * 7)
    assert strict.inverse_kinematics(position, quaternion, times=slow).velocity_ok is False
    with pytest.raises(ValueError, match="velocity_limit"):
        tp.robots.IIWA(velocity_limit=[1.0] * 6 + [0.0])


def test_ik_does_not_modify_inputs(robot):
    position, quaternion = robot.forward_kinematics(torch.tensor([[0.3, 0.8, 0.0, -1.2, 0.0, 1.0, 0.0]]))
    p0, q0 = position.clone(), quaternion.clone()
    robot.inverse_kinematics(position, quaternion, q0=torch.zeros(7))
    assert torch.equal(position, p0) and torch.equal(quaternion, q0)  # inputs untouched: compared with their copies


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(quaternion=torch.tensor([[0.0, 0.0, 0.0, 2.0]])), "quaternion"),
        (dict(quaternion=torch.tensor([[0.0, 0.0, 0.0, 0.0]])), "quaternion"),
        (dict(position=torch.tensor([0.5, 0.0, 0.5])), "position"),
        (dict(position=torch.tensor([[0.5, 0.0]])), "position"),
        (dict(quaternion=torch.tensor([[0.0, 0.0, 1.0]])), "quaternion"),
        (dict(position=torch.tensor([[float("nan"), 0.0, 0.5]])), "position"),
        (dict(q0=torch.zeros(6)), "q0"),
        (dict(times=torch.tensor([0.0, 1.0])), "times"),
        (dict(position_tolerance=0.0), "tolerance"),
    ],
)
def test_ik_bad_input(robot, kwargs, match):
    args = dict(position=torch.tensor([[0.5, 0.0, 0.5]]), quaternion=torch.tensor([[0.0, 1.0, 0.0, 0.0]]))
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        robot.inverse_kinematics(**args)


def test_bad_robot_and_fk_input(robot):
    with pytest.raises(ValueError, match="q"):
        robot.forward_kinematics(torch.zeros(3, 6))
    with pytest.raises(TypeError, match="q"):
        robot.forward_kinematics("zero")
    with pytest.raises(ValueError, match="base_quaternion"):
        tp.robots.IIWA(base_quaternion=(0.0, 0.0, 0.0, 0.5))
    with pytest.raises(ValueError, match="tool_position"):
        tp.robots.IIWA(tool_position=(0.0, 0.1))
