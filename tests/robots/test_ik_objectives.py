"""Inverse kinematics of the position alone and of the position and one tool axis
(torchpwlfd.robots.ik_targets): the 5-joint SO-100 / SO-101 of example-robot-data, the iiwa and
the Panda; the reached positions and axes are checked by a float64 forward kinematics written here
from the URDF text (an oracle independent of the library's chain); the unit hint of an
unreachable solve."""

from __future__ import annotations

import importlib.metadata
import logging
import math
import xml.etree.ElementTree as ElementTree
from pathlib import Path

import numpy as np
import pytest
import torch

import torchpwlfd as tp
from conftest import eps, rounding_tol, solve_tol
from torchpwlfd.orientation import quaternion_to_matrix
from torchpwlfd.robots import ik_targets

pytestmark = pytest.mark.usefixtures("one_torch_thread")

SO_ARMS = {"so100": "gripper", "so101": "gripper_frame_link"}  # URDF -> the tool link


def so_arm_urdf(name: str) -> Path:
    """The SO-100/SO-101 URDF of the example-robot-data wheel (BSD-3), located through its metadata."""
    try:
        distribution = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError:
        pytest.skip("example-robot-data is not installed (pip install example-robot-data)")
    path = Path(str(distribution.locate_file(
        f"cmeel.prefix/share/example-robot-data/robots/so_arm_description/urdf/{name}.urdf")))
    if not path.is_file():
        pytest.skip(f"example-robot-data {distribution.version} has no {name}.urdf")
    return path


def arm_named(name: str) -> tp.robots.Arm:
    if name in SO_ARMS:
        return tp.robots.Arm.from_urdf(so_arm_urdf(name), SO_ARMS[name])
    return tp.robots.IIWA() if name == "iiwa" else tp.robots.panda()


# --- an independent forward kinematics from the URDF text -------------------------------------
def _rpy(r: float, p: float, y: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx  # URDF: fixed-axis roll, pitch, yaw


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k  # Rodrigues


def urdf_tool_pose(urdf: Path, end_link: str, joints: list[str], q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World rotation `(3, 3)` and position `(3,)` of ``end_link`` at ``q`` (revolute joints), composed
    joint by joint from the <origin> and <axis> text of the URDF, in numpy float64."""
    root = ElementTree.parse(urdf).getroot()
    by_child = {j.find("child").get("link"): j for j in root.findall("joint")}
    chain, link = [], end_link
    while link in by_child:
        chain.append(by_child[link])
        link = by_child[link].find("parent").get("link")
    R, p = np.eye(3), np.zeros(3)
    for joint in reversed(chain):
        origin = joint.find("origin")
        xyz = [float(v) for v in (origin.get("xyz", "0 0 0") if origin is not None else "0 0 0").split()]
        rpy = [float(v) for v in (origin.get("rpy", "0 0 0") if origin is not None else "0 0 0").split()]
        p, R = p + R @ np.array(xyz), R @ _rpy(*rpy)
        if joint.get("type") != "fixed":
            axis = np.array([float(v) for v in joint.find("axis").get("xyz").split()])
            R = R @ _rotation(axis / np.linalg.norm(axis), float(q[joints.index(joint.get("name"))]))
    return R, p


def random_in_limits(arm, n: int, seed: int, margin: float = 0.05) -> torch.Tensor:
    """`(n, J)` configurations drawn uniformly inside the joint ranges, ``margin`` of each range away from its ends."""
    lower, upper = arm.sample_range()
    generator = torch.Generator().manual_seed(seed)
    u = margin + (1 - 2 * margin) * torch.rand(n, arm.n_joints, generator=generator, dtype=torch.float64)
    return lower + (upper - lower) * u


# --- position only ----------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["so100", "so101", "iiwa", "panda"])
def test_position_only_reaches_forward_kinematics_positions(name):
    arm = arm_named(name)
    q_true = random_in_limits(arm, 16, seed=1)
    position, _ = arm.forward_kinematics(q_true)
    result = arm.inverse_kinematics(position.unsqueeze(1), None)
    assert result.objective == "position" and result.all_reachable and bool(arm.within_limits(result.q).all())
    assert bool(result.orientation_error.isnan().all())  # not constrained
    assert "orientation free" in repr(result)
    if name in SO_ARMS:  # the reached positions, by the URDF-text oracle
        urdf = so_arm_urdf(name)
        for k in range(q_true.shape[0]):
            _, reached = urdf_tool_pose(urdf, arm.end_link, arm.joint_names, result.q[k, 0].numpy())
            # the oracle and the library round differently: J composed transforms of a ~0.5 m arm,
            # rounding_tol(reach, n = 4 J) each, two paths
            bound = result.position_tolerance + rounding_tol(ik_targets.reach(arm), n=4 * arm.n_joints, paths=2)
            assert float(np.linalg.norm(reached - position[k].numpy())) <= bound


def test_full_pose_on_five_joints_names_the_objectives_it_can_hold():
    arm = arm_named("so100")
    position, quaternion = arm.forward_kinematics(arm.rest_posture.unsqueeze(0))
    with pytest.raises(ValueError, match=r"full pose .* needs at least 6; pass quaternion=None .* tool_axis="):
        arm.inverse_kinematics(position.unsqueeze(1), quaternion.unsqueeze(1))
    with pytest.raises(ValueError, match="track: .* full pose .* quaternion=None"):
        arm.track(arm.rest_posture.unsqueeze(0), position, quaternion)


# --- position and tool axis -------------------------------------------------------------------
@pytest.mark.parametrize("name,axis", [("so100", (0.0, 1.0, 0.0)), ("so100", (1.0, 0.0, 0.0)),
                                       ("so101", (0.0, 0.0, 1.0)), ("iiwa", (0.0, 0.0, 1.0)),
                                       ("panda", (1.0, 0.0, 0.0))])
def test_position_and_axis_reach_forward_kinematics_targets(name, axis):
    arm = arm_named(name)
    q_true = random_in_limits(arm, 12, seed=2)
    position, quaternion = arm.forward_kinematics(q_true)
    tool_axis = torch.tensor(axis, dtype=torch.float64)
    direction = quaternion_to_matrix(quaternion) @ tool_axis
    # a square problem (5 residuals, 5 joints) inside tight limits has several isolated branches:
    # more restarts than the default find one of them from every start (16 left 3 of 64 SO-100
    # targets at a local minimum, 64 none)
    result = arm.inverse_kinematics(position.unsqueeze(1), None, tool_axis=axis, axis_direction=direction.unsqueeze(1),
                                    n_restarts=64)
    assert result.objective == "position+axis" and result.all_reachable
    # the reported errors are those of the arm's rotation matrix (not of its quaternion: while the
    # chain's static transforms come from a float32 parse of the URDF, R is orthonormal to ~1e-7
    # only, and the nearest quaternion's axis differs by that much), in another batch layout: a
    # few roundings of 1 m / 1 rad
    R, reached_p, _ = arm.pose_and_jacobian(result.q[:, 0], with_jacobian=False)
    reached_axis = R @ tool_axis
    angle = torch.atan2(torch.linalg.cross(reached_axis, direction).norm(dim=-1), (reached_axis * direction).sum(-1))
    torch.testing.assert_close(result.position_error[:, 0], (reached_p - position).norm(dim=-1), atol=rounding_tol(1.0, n=16), rtol=0)
    torch.testing.assert_close(result.orientation_error[:, 0], angle, atol=rounding_tol(math.pi, n=16), rtol=0)
    if name in SO_ARMS:
        urdf = so_arm_urdf(name)
        for k in range(q_true.shape[0]):
            R, p = urdf_tool_pose(urdf, arm.end_link, arm.joint_names, result.q[k, 0].numpy())
            cos = float(np.clip((R @ np.array(axis)) @ direction[k].numpy(), -1.0, 1.0))
            # as in the position test; the angle of two unit vectors from their dot product loses
            # half the digits near 0: sqrt(2 * rounding) on top of the tolerance
            bound = rounding_tol(ik_targets.reach(arm), n=4 * arm.n_joints, paths=2)
            assert float(np.linalg.norm(p - position[k].numpy())) <= result.position_tolerance + bound
            assert math.acos(cos) <= result.orientation_tolerance + math.sqrt(2 * rounding_tol(1.0, n=4 * arm.n_joints, paths=2))


def test_axis_residual_jacobian_by_central_differences():
    """At an aligned axis the residual is zero and its derivative along any joint direction is -J
    (the reached quantity's Jacobian): central differences, error O(h^2)."""
    arm = arm_named("iiwa")
    q = random_in_limits(arm, 1, seed=5)
    tool_axis = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    position, quaternion = arm.forward_kinematics(q)
    direction = quaternion_to_matrix(quaternion) @ tool_axis
    assert float(direction[0, 2].abs()) > 1e-2  # away from the basis construction's seam a_z = 0
    objective = ik_targets.AxisObjective(arm, tool_axis)
    e, J = objective.pose_error(q, position, direction)
    assert float(e.abs().max()) <= rounding_tol(1.0, n=4 * arm.n_joints)
    h = 1e-5
    generator = torch.Generator().manual_seed(6)
    for _ in range(3):
        delta = torch.randn(1, arm.n_joints, generator=generator, dtype=torch.float64)
        delta = delta / delta.norm()
        plus, _ = objective.pose_error(q + h * delta, position, direction, with_jacobian=False)
        minus, _ = objective.pose_error(q - h * delta, position, direction, with_jacobian=False)
        difference = (plus - minus) / (2 * h)
        # truncation h^2/6 |e'''| with |e'''| <= reach (J rotations of lever arms up to the reach)
        # plus the rounding of the two residuals, eps / h
        bound = h * h / 6 * ik_targets.reach(arm) * arm.n_joints ** 3 + 16 * eps() / h
        torch.testing.assert_close(difference, -(J @ delta.unsqueeze(-1)).squeeze(-1), atol=bound, rtol=0)


def test_perpendicular_basis_is_orthonormal_and_perpendicular():
    generator = torch.Generator().manual_seed(8)
    a = torch.randn(200, 3, generator=generator, dtype=torch.float64)
    a = torch.cat([a, torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, 1e-9, -1.0]], dtype=torch.float64)])
    a = a / a.norm(dim=-1, keepdim=True)
    B = ik_targets.perpendicular_basis(a)
    eye = torch.eye(2, dtype=torch.float64).expand(a.shape[0], 2, 2)
    # a few products of 3 unit terms: rounding_tol(1, n=8)
    torch.testing.assert_close(B.transpose(-1, -2) @ B, eye, atol=rounding_tol(1.0, n=8), rtol=0)
    torch.testing.assert_close((a.unsqueeze(-1) * B).sum(-2), torch.zeros(a.shape[0], 2, dtype=torch.float64),
                               atol=rounding_tol(1.0, n=8), rtol=0)


# --- batch, track, online, bad input ----------------------------------------------------------
def _paths(arm, B: int, T: int, seed: int) -> torch.Tensor:
    start = random_in_limits(arm, B, seed=seed, margin=0.25).unsqueeze(1)
    s = torch.linspace(0, 1, T, dtype=torch.float64).reshape(1, -1, 1)
    return arm.clamp(start + 0.3 * torch.sin(2 * math.pi * s))


@pytest.mark.parametrize("name", ["so100", "iiwa"])
def test_batch_equals_loop(name):
    arm = arm_named(name)
    q_path = _paths(arm, 3, 10, seed=9)
    position, quaternion = arm.forward_kinematics(q_path)
    tool_axis = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    direction = quaternion_to_matrix(quaternion) @ tool_axis
    for options in ({}, {"tool_axis": tool_axis, "axis_direction": direction}):
        whole = arm.inverse_kinematics(position, None, **options)
        loop = [arm.inverse_kinematics(position[b], None, **{k: (v[b] if k == "axis_direction" else v)
                                                             for k, v in options.items()}) for b in range(3)]
        assert whole.all_reachable
        q_loop = torch.stack([r.q for r in loop])
        # the same arithmetic per problem; batched small solves may round differently: each of the
        # at most 50 + 20 steps of a problem (refinement, restarts) moves q by a backward-stable
        # m x m solve, solve_tol(cond(J J^T + mu I), |q|, n=m, paths=2), cond at the solutions
        flat_q, flat_p = whole.q.reshape(-1, arm.n_joints), position.reshape(-1, 3)
        if options:
            _, J = ik_targets.AxisObjective(arm, tool_axis).pose_error(flat_q, flat_p, direction.reshape(-1, 3))
        else:
            _, J = ik_targets.PositionObjective(arm).pose_error(flat_q, flat_p, flat_p[:, :0])
        cond = torch.linalg.cond(J @ J.transpose(-1, -2) + 1e-6 * torch.eye(J.shape[1], dtype=torch.float64)).max()
        tol = 70 * solve_tol(cond, whole.q.abs().max(), n=J.shape[1], paths=2)
        torch.testing.assert_close(q_loop, whole.q, atol=tol, rtol=0)
        torch.testing.assert_close(torch.stack([r.position_error for r in loop]), whole.position_error,
                                   atol=rounding_tol(1.0, n=16) + tol * float(J.abs().max()), rtol=0)


def test_track_position_only_and_with_an_axis():
    arm = arm_named("so100")
    q_true = random_in_limits(arm, 6, seed=10, margin=0.2)
    position, quaternion = arm.forward_kinematics(q_true)
    same, p_err, r_err = arm.track(q_true, position, None)
    assert torch.equal(same, q_true)  # within 0.1x the tolerance already: not moved at all (no step runs)
    assert bool(r_err.isnan().all())
    generator = torch.Generator().manual_seed(11)
    start = arm.clamp(q_true + 0.01 * torch.randn(6, 5, generator=generator, dtype=torch.float64))
    q, p_err, _ = arm.track(start, position, None, iterations=6)
    assert float(p_err.max()) <= 1e-4  # 0.1x the default tolerance
    axis = torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64)
    direction = quaternion_to_matrix(quaternion) @ axis
    q, p_err, r_err, e = arm.track(start, position, None, iterations=8, tool_axis=axis, axis_direction=direction,
                                   return_residual=True)
    assert e.shape == (6, 5) and float(p_err.max()) <= 1e-4 and float(r_err.max()) <= 1e-3


def test_seven_joints_position_only_still_pulls_toward_the_rest_posture():
    panda = arm_named("panda")
    q_path = _paths(panda, 2, 40, seed=12)
    position, _ = panda.forward_kinematics(q_path)
    q0 = panda.clamp(q_path[:, 0] + 0.3)
    free = panda.inverse_kinematics(position, None, q0=q0, null_space_gain=0.0)
    pulled = panda.inverse_kinematics(position, None, q0=q0, null_space_gain=0.05)
    assert free.all_reachable and pulled.all_reachable
    distance = lambda r: float((r.q - panda.rest_posture).norm(dim=-1).mean())  # noqa: E731
    assert distance(pulled) < distance(free)


def test_bad_objective_input_names_the_argument():
    arm = arm_named("iiwa")
    position, quaternion = arm.forward_kinematics(arm.rest_posture.expand(1, 2, 7))
    with pytest.raises(ValueError, match="tool_axis .* and axis_direction .* go together"):
        arm.inverse_kinematics(position, None, tool_axis=[0, 0, 1])
    with pytest.raises(ValueError, match="not both"):
        arm.inverse_kinematics(position, quaternion, tool_axis=[0, 0, 1], axis_direction=position)
    with pytest.raises(ValueError, match="tool_axis must be a non-zero direction"):
        arm.inverse_kinematics(position, None, tool_axis=[0, 0, 0], axis_direction=position)
    with pytest.raises(ValueError, match=r"tool_axis must have shape \(3,\)"):
        arm.inverse_kinematics(position, None, tool_axis=[0, 1], axis_direction=position)
    with pytest.raises(ValueError, match=r"axis_direction must have shape \(\*B, T, 3\) = \(1, 2, 3\)"):
        arm.inverse_kinematics(position, None, tool_axis=[0, 0, 1], axis_direction=position[0])
    with pytest.raises(ValueError, match="axis_direction must hold non-zero directions"):
        arm.inverse_kinematics(position, None, tool_axis=[0, 0, 1], axis_direction=torch.zeros_like(position))


# --- the unit hint ----------------------------------------------------------------------------
def test_reach_bounds_every_configuration():
    arm = arm_named("iiwa")
    position, _ = arm.forward_kinematics(random_in_limits(arm, 500, seed=13, margin=0.0))
    assert float((position - arm.base_position).norm(dim=-1).max()) <= ik_targets.reach(arm)
    # the iiwa's links in the pybullet_data model: 0.36 + 0.42 + 0.4 m between the shoulder,
    # elbow, wrist and flange, plus the flange offsets; stretched out straight it reaches them all
    stretched, _ = arm.forward_kinematics(torch.zeros(1, 7, dtype=torch.float64))
    torch.testing.assert_close(float(stretched.norm()), ik_targets.reach(arm), atol=rounding_tol(1.3, n=28), rtol=0)


def test_millimetres_fitted_as_metres_are_named(caplog):
    arm = arm_named("iiwa")
    q_path = _paths(arm, 1, 5, seed=14)
    position, quaternion = arm.forward_kinematics(q_path)
    with caplog.at_level(logging.WARNING, logger="torchpwlfd.robots.ik"):
        result = arm.inverse_kinematics(position * 1000.0, quaternion, n_restarts=2, max_iterations=5)
    assert not result.reachable.any()
    message = " ".join(record.getMessage() for record in caplog.records)
    assert "5 of 5 poses are unreachable" in message and "not millimetres" in message and "its reach" in message
    caplog.clear()
    beyond = position + torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)  # out of reach, but in metres
    with caplog.at_level(logging.WARNING, logger="torchpwlfd.robots.ik"):
        arm.inverse_kinematics(beyond, None, n_restarts=2, max_iterations=5)
    message = " ".join(record.getMessage() for record in caplog.records)
    assert "unreachable" in message and "millimetres" not in message
