"""Every preset (iiwa, Panda, ADAM left/right): forward kinematics against PyBullet, IK round trips
at random reachable poses, batch = loop, and ADAM loaded without its meshes."""

from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path

import pytest
import torch

import torchpwlfd as tp
from torchpwlfd.orientation import geodesic_distance

pybullet = pytest.importorskip("pybullet")
pytestmark = pytest.mark.usefixtures("one_torch_thread")

ADAM_URDF = Path(__file__).resolve().parents[2].parent / "shared" / "robots" / "adam" / "robotDummy.urdf"
TURNED = (0.0, 0.0, math.sin(0.35), math.cos(0.35))  # 40 degrees about z


def adam_path() -> Path:
    if not ADAM_URDF.is_file():
        pytest.skip(f"the ADAM model is not at {ADAM_URDF}")
    return ADAM_URDF


def make(name: str) -> tp.robots.Arm:
    if name == "iiwa":
        return tp.robots.IIWA(base_position=(0.2, -0.1, 0.3), base_quaternion=TURNED, tool_position=(0.0, 0.02, 0.1))
    if name == "panda":
        return tp.robots.panda(base_position=(-0.3, 0.2, 0.1), base_quaternion=TURNED)
    return tp.robots.adam(name.split("-")[1], adam_path(), base_position=(0.5, 0.0, 0.0))


PRESETS = ["iiwa", "panda", "adam-right", "adam-left"]


def random_configurations(arm: tp.robots.Arm, n: int, generator: torch.Generator, margin: float = 0.2) -> torch.Tensor:
    """`(n, J)` uniform in the joint ranges shrunk by ``margin`` rad (ADAM's +-2 pi shrunk to +-pi)."""
    lower, upper = arm.sample_range()
    lower, upper = torch.clamp(lower, min=-math.pi) + margin, torch.clamp(upper, max=math.pi) - margin
    return lower + (upper - lower) * torch.rand(n, arm.n_joints, generator=generator, dtype=torch.float64)


def pybullet_tool_poses(arm: tp.robots.Arm, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The tool pose PyBullet computes for each row of ``q (N, J)``: an independent implementation
    of the same URDF (the arm's joints found by name, the tool offset applied by PyBullet)."""
    client = pybullet.connect(pybullet.DIRECT)
    try:
        prepared = arm.pybullet_urdf()
        with tempfile.TemporaryDirectory() as folder:
            path = arm.urdf_path
            if prepared.text is not None:
                path = os.path.join(folder, "robot.urdf")
                Path(path).write_text(prepared.text)
            root_p, root_q = pybullet.multiplyTransforms(
                arm.base_position.tolist(), arm.base_quaternion.tolist(), arm.root_position.tolist(), arm.root_quaternion.tolist()
            )
            body = pybullet.loadURDF(path, root_p, root_q, useFixedBase=True, physicsClientId=client)
        joints, links = {}, {}
        for j in range(pybullet.getNumJoints(body, physicsClientId=client)):
            info = pybullet.getJointInfo(body, j, physicsClientId=client)
            joints[info[1].decode()], links[info[12].decode()] = j, j
        positions, quaternions = [], []
        for row in q.tolist():
            for name, value in zip(arm.joint_names, row):
                pybullet.resetJointState(body, joints[name], value, physicsClientId=client)
            state = pybullet.getLinkState(body, links[arm.end_link], computeForwardKinematics=True, physicsClientId=client)
            position, quaternion = pybullet.multiplyTransforms(
                state[4], state[5], arm.tool_position.tolist(), arm.tool_quaternion.tolist()
            )
            positions.append(position)
            quaternions.append(quaternion)
    finally:
        pybullet.disconnect(physicsClientId=client)
    return torch.tensor(positions, dtype=torch.float64), torch.tensor(quaternions, dtype=torch.float64)


@pytest.mark.parametrize("name", PRESETS)
def test_forward_kinematics_matches_pybullet(name):
    arm = make(name)
    q = random_configurations(arm, 25, torch.Generator().manual_seed(3))
    position, quaternion = arm.forward_kinematics(q)
    expected_p, expected_q = pybullet_tool_poses(arm, q)
    # Both sides compose the same URDF transforms; pytorch-kinematics keeps the URDF origins in
    # float32 (eps32 x ~1.5 m of chain ~ 1e-7 m) and PyBullet's link state is float64: 1e-6 is the bound asked.
    assert float((position - expected_p).norm(dim=-1).max()) < 1e-6
    assert float(geodesic_distance(quaternion, expected_q).max()) < 1e-6


@pytest.mark.parametrize("name", PRESETS)
def test_ik_round_trip_at_random_reachable_poses(name):
    arm = make(name)
    generator = torch.Generator().manual_seed(11)
    q_true = random_configurations(arm, 24, generator)
    position, quaternion = arm.forward_kinematics(q_true)
    result = arm.inverse_kinematics(position.unsqueeze(1), quaternion.unsqueeze(1))
    assert result.q.shape == (24, 1, arm.n_joints)
    assert result.all_reachable, result
    reached_p, reached_q = arm.forward_kinematics(result.q)
    # refined to 1e-3 x the default tolerances (1 mm, 0.01 rad), measured independently by FK
    assert float((reached_p - position.unsqueeze(1)).norm(dim=-1).max()) < 1e-5
    assert float(geodesic_distance(reached_q, quaternion.unsqueeze(1)).max()) < 1e-4
    assert bool(arm.within_limits(result.q).all())


@pytest.mark.parametrize("name", ["iiwa", "panda", "adam-right"])
def test_batched_ik_equals_the_loop(name):
    arm = make(name)
    generator = torch.Generator().manual_seed(5)
    start = random_configurations(arm, 3, generator, margin=0.5)
    s = torch.linspace(0, 1, 40, dtype=torch.float64).reshape(1, -1, 1)
    q_path = arm.clamp(start.unsqueeze(1) + 0.3 * torch.sin(2 * math.pi * s))
    position, quaternion = arm.forward_kinematics(q_path)
    batched = arm.inverse_kinematics(position, quaternion, q0=q_path[:, 0])
    looped = [arm.inverse_kinematics(position[b], quaternion[b], q0=q_path[b, 0]) for b in range(3)]
    assert batched.all_reachable and all(r.all_reachable for r in looped)
    # each trajectory is solved independently of its batch (same restarts, per-problem freezing):
    # only the rounding of batched vs single linear algebra differs, amplified by at most the
    # 50 refinement steps' condition number: far below the 1e-6 m convergence threshold's joint scale
    difference = (batched.q - torch.stack([r.q for r in looped])).abs().max()
    assert float(difference) < 1e-6
    # the empty batch shape: (T, 3) gives (T, J)
    assert looped[0].q.shape == (40, arm.n_joints)


def test_adam_loads_without_meshes_both_arms():
    path = adam_path()
    right, left = tp.robots.adam("right", path), tp.robots.adam("left", path)
    assert right.n_joints == left.n_joints == 6
    assert right.joint_names[0] == "rb1_right_arm_shoulder_pan_joint"
    assert left.end_link == "L_dummy_link"
    torch.testing.assert_close(right.joint_upper, torch.full((6,), 2 * math.pi, dtype=torch.float64))
    prepared = right.pybullet_urdf()
    assert prepared.missing_meshes and all(m.startswith("package://") for m in prepared.missing_meshes)
    # the right hand's pose does not depend on the left arm's joints and vice versa: the two chains share no joint
    assert not set(right.joint_names) & set(left.joint_names)


def test_adam_mounted_on_its_arm_base_equals_the_whole_robot():
    """base_link = the right arm's base link, placed where the whole robot has it: the same tool poses."""
    from torchpwlfd.orientation import quaternion_inverse, quaternion_to_matrix

    path = adam_path()
    whole = tp.robots.adam("right", path)
    unplaced = tp.robots.Arm.from_urdf(path, "R_dummy_link", base_link="rb1_right_arm_base_link")
    # root_position / root_quaternion are the root in the base frame, (R^T, -R^T p); the base's
    # pose in the root (= world) frame is therefore (R, p) = (inverse quaternion, -R root_position)
    base_quaternion = quaternion_inverse(unplaced.root_quaternion)
    base_position = -(quaternion_to_matrix(base_quaternion) @ unplaced.root_position)
    # the model's README: the right arm's base at (0.07, -0.166, 1.202) m (given to 1 mm there)
    torch.testing.assert_close(base_position, torch.tensor([0.07, -0.166, 1.202], dtype=torch.float64), atol=1e-3, rtol=0)
    mounted = tp.robots.Arm.from_urdf(
        path, "R_dummy_link", base_link="rb1_right_arm_base_link",
        base_position=base_position, base_quaternion=base_quaternion,
    )
    assert mounted.joint_names == whole.joint_names
    q = random_configurations(whole, 10, torch.Generator().manual_seed(2))
    p_whole, q_whole = whole.forward_kinematics(q)
    p_mounted, q_mounted = mounted.forward_kinematics(q)
    # the same float32 URDF origins on both sides, composed in a different order
    assert float((p_whole - p_mounted).norm(dim=-1).max()) < 1e-6
    assert float(geodesic_distance(q_whole, q_mounted).max()) < 1e-6
    # and PyBullet, which loads the root link, agrees with the mounted arm
    expected_p, _ = pybullet_tool_poses(mounted, q)
    assert float((p_mounted - expected_p).norm(dim=-1).max()) < 1e-6


def test_adam_without_a_path_says_where_to_get_it():
    with pytest.raises(ValueError, match="urdf_path is required: the ADAM model"):
        tp.robots.adam("right")
    with pytest.raises(ValueError, match="arm must be 'left' or 'right'"):
        tp.robots.adam("middle", "x.urdf")


def test_readme_bring_your_own_arm_runs():
    """The README's "Bring your own arm" example, as written (pybullet_data's Panda)."""
    import re

    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    section = readme.split("## Bring your own arm", 1)[1]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    scope: dict = {}
    exec(compile(code, "README bring-your-own-arm example", "exec"), scope)
    assert scope["ik"].all_reachable
    assert scope["report"].max_position_error_m < 5e-3 and scope["report"].collisions == []


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("name", PRESETS)
def test_serial_kinematics_matches_pytorch_kinematics(name, dtype):
    """The hand-written FK and Jacobian (Arm.kinematics) against pytorch-kinematics' own kernels on
    the same chain, at random in-limit configurations; float32: the validation of the bound."""
    arm = make(name)
    q = random_configurations(arm, 64, torch.Generator().manual_seed(5), margin=0.0).to(dtype)
    chain = arm.chain(dtype, "cpu")
    J_pk, m_pk = chain.jacobian_tensor(q, ret_eef_pose=True)
    R, p, J = arm.kinematics(dtype, "cpu")(q)
    # both compose J + 1 transforms of eps-accurate rotations over links < 1 m, in other orders:
    # c x n x eps(dtype) with c = 64, n = J + 1, cond 1, scale 1 m. Measured at 0.3 to 1.2 % of it
    # in float64 and in float32 alike; a wrong axis or origin is >= 1e-3 off.
    tolerance = 64 * (arm.n_joints + 1) * torch.finfo(dtype).eps
    torch.testing.assert_close(R, m_pk[:, :3, :3], atol=tolerance, rtol=0)
    torch.testing.assert_close(p, m_pk[:, :3, 3], atol=tolerance, rtol=0)
    torch.testing.assert_close(J, J_pk, atol=tolerance, rtol=0)
    R_only, p_only, none = arm.kinematics(dtype, "cpu")(q, with_jacobian=False)
    assert none is None and torch.equal(R_only, R) and torch.equal(p_only, p)  # the same kinematics on the same q, the Jacobian skipped
