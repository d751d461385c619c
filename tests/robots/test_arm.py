"""Arm.from_urdf on small hand-written URDFs: closed-form kinematics (revolute, prismatic, fixed
joints), the Jacobian against finite differences, package:// meshes, and bad input."""

from __future__ import annotations

import logging
import math

import pytest
import torch

import torchpwlfd as tp

pytestmark = pytest.mark.usefixtures("one_torch_thread")

# A planar arm: revolute z at the base, a fixed 0.3 m offset, a prismatic joint along x (0..0.2 m),
# a revolute z joint, a fixed 0.1 m tool link. Boxes as collision geometry, one mesh by package://,
# a <material> inside a <collision> (as in pybullet_data's Panda), which urdf_parser_py complains about.
PLANAR_URDF = """<?xml version="1.0"?>
<robot name="planar">
  <material name="grey"><color rgba="0.5 0.5 0.5 1"/></material>
  <link name="base"><collision><geometry><box size="0.1 0.1 0.1"/></geometry><material name="grey"/></collision></link>
  <link name="link1">
    <visual><geometry><mesh filename="package://planar_meshes/meshes/cube.obj"/></geometry></visual>
    <collision><geometry><mesh filename="package://planar_meshes/meshes/cube.obj"/></geometry></collision>
  </link>
  <link name="link1b"/>
  <link name="slider">
    <collision><geometry><mesh filename="package://missing_pkg/meshes/slider.stl"/></geometry></collision>
  </link>
  <link name="link2"><collision><origin xyz="0.05 0 0"/><geometry><box size="0.1 0.02 0.02"/></geometry></collision></link>
  <link name="tool"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="link1"/><origin xyz="0 0 0.05"/>
    <axis xyz="0 0 1"/><limit lower="-2.5" upper="2.5" velocity="1.0" effort="10"/></joint>
  <joint name="f1" type="fixed"><parent link="link1"/><child link="link1b"/><origin xyz="0.3 0 0"/></joint>
  <joint name="slide" type="prismatic"><parent link="link1b"/><child link="slider"/>
    <axis xyz="1 0 0"/><limit lower="0.0" upper="0.2" velocity="0.5" effort="50"/></joint>
  <joint name="j2" type="revolute"><parent link="slider"/><child link="link2"/>
    <axis xyz="0 0 1"/><limit lower="-2.0" upper="2.0" velocity="1.0" effort="10"/></joint>
  <joint name="f2" type="fixed"><parent link="link2"/><child link="tool"/><origin xyz="0.1 0 0"/></joint>
</robot>
"""

CUBE_OBJ = "\n".join(
    [f"v {x} {y} {z}" for x in (-0.02, 0.02) for y in (-0.02, 0.02) for z in (-0.02, 0.02)]
    + ["f 1 2 4 3", "f 5 7 8 6", "f 1 5 6 2", "f 3 4 8 7", "f 1 3 7 5", "f 2 6 8 4"]
) + "\n"


@pytest.fixture()
def planar_files(tmp_path):
    urdf = tmp_path / "robot" / "planar.urdf"
    urdf.parent.mkdir()
    urdf.write_text(PLANAR_URDF)
    meshes = tmp_path / "elsewhere" / "meshes"
    meshes.mkdir(parents=True)
    (meshes / "cube.obj").write_text(CUBE_OBJ)
    return urdf, {"planar_meshes": str(tmp_path / "elsewhere")}


@pytest.fixture()
def planar(planar_files):
    urdf, package_dirs = planar_files
    return tp.robots.Arm.from_urdf(urdf, "tool", package_dirs=package_dirs)


def closed_form_planar(q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Tool position and yaw of the planar arm: p = R(a) [0.3 + d, 0] + R(a + b) [0.1, 0], z = 0.05."""
    a, d, b = q.unbind(-1)
    x = torch.cos(a) * (0.3 + d) + 0.1 * torch.cos(a + b)
    y = torch.sin(a) * (0.3 + d) + 0.1 * torch.sin(a + b)
    return torch.stack([x, y, torch.full_like(x, 0.05)], -1), a + b


def test_planar_chain_joints_limits_and_closed_form_kinematics(planar):
    assert planar.joint_names == ["j1", "slide", "j2"] and planar.n_joints == 3
    assert planar.joint_types == ["revolute", "prismatic", "revolute"]
    torch.testing.assert_close(planar.joint_lower, torch.tensor([-2.5, 0.0, -2.0], dtype=torch.float64))
    torch.testing.assert_close(planar.joint_upper, torch.tensor([2.5, 0.2, 2.0], dtype=torch.float64))
    torch.testing.assert_close(planar.velocity_limit, torch.tensor([1.0, 0.5, 1.0], dtype=torch.float64))
    generator = torch.Generator().manual_seed(1)
    q = planar.joint_lower + (planar.joint_upper - planar.joint_lower) * torch.rand(4, 6, 3, generator=generator, dtype=torch.float64)
    position, quaternion = planar.forward_kinematics(q)
    assert position.shape == (4, 6, 3) and quaternion.shape == (4, 6, 4)
    expected_p, yaw = closed_form_planar(q)
    # pytorch-kinematics stores URDF origins in float32: 0.3 m is off by up to eps32 x 0.4 m ~ 2.4e-8 m
    torch.testing.assert_close(position, expected_p, atol=1e-7, rtol=0)
    # the same rotation up to the quaternion sign: 1 - |<q, q_ref>| of two unit quaternions, each
    # a few roundings of unit-size terms, through a 4-term dot: 2 paths x 4 x n = 4 x eps(dtype)
    # (cond 1, scale 1) = 32 eps; a rotation error d shows as d^2 / 8, so this still catches a
    # yaw wrong by 4e-7 rad (float64). Validated in float32: the same comparison with q in float32
    # (the result cast, the closed form and the dot in float32) at 32 eps32.
    for dtype in (torch.float64, torch.float32):
        _, quaternion = planar.forward_kinematics(q.to(dtype))
        _, yaw = closed_form_planar(q.to(dtype))
        expected_q = torch.stack([torch.zeros_like(yaw), torch.zeros_like(yaw), torch.sin(yaw / 2), torch.cos(yaw / 2)], -1)
        dot = (quaternion * expected_q).sum(-1).abs()
        assert float((1 - dot).abs().max()) <= 32 * torch.finfo(dtype).eps


def test_jacobian_matches_finite_differences_with_a_prismatic_joint(planar):
    q = torch.tensor([0.4, 0.1, -0.7], dtype=torch.float64)
    J = planar.jacobian(q)
    assert J.shape == (6, 3)
    h = 1e-6
    for j in range(3):
        dq = torch.zeros(3, dtype=torch.float64)
        dq[j] = h
        (p_plus, _), (p_minus, _) = planar.forward_kinematics(q + dq), planar.forward_kinematics(q - dq)
        # central differences: error O(h^2) ~ 1e-12 m plus rounding eps / h ~ 1e-10 m/rad
        torch.testing.assert_close(J[:3, j], (p_plus - p_minus) / (2 * h), atol=1e-8, rtol=0)
    # prismatic joint: no angular velocity; revolute z joints: angular velocity along z
    torch.testing.assert_close(J[3:, 1], torch.zeros(3, dtype=torch.float64))
    torch.testing.assert_close(J[3:, 0], torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))


def test_base_and_tool_offsets_compose(planar_files):
    urdf, package_dirs = planar_files
    yaw = 0.3
    base_q = (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
    moved = tp.robots.Arm.from_urdf(
        urdf, "link2", base_position=(1.0, -2.0, 0.5), base_quaternion=base_q, tool_position=(0.1, 0.0, 0.0),
        package_dirs=package_dirs,
    )
    q = torch.tensor([[0.2, 0.05, 0.4]], dtype=torch.float64)
    position, _ = moved.forward_kinematics(q)
    local, _ = closed_form_planar(q)
    rotation = torch.tensor([[math.cos(yaw), -math.sin(yaw), 0.0], [math.sin(yaw), math.cos(yaw), 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    expected = torch.tensor([1.0, -2.0, 0.5], dtype=torch.float64) + local @ rotation.T
    # URDF origins in float32 (see above); the base and tool offsets themselves are float64
    torch.testing.assert_close(position, expected, atol=1e-7, rtol=0)


def test_package_uris_resolved_missing_meshes_dropped_with_one_warning(planar, caplog):
    with caplog.at_level(logging.WARNING, logger="torchpwlfd.robots.urdf"):
        prepared = planar.pybullet_urdf()
        planar.pybullet_urdf()  # computed once: no second warning
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1
    assert "package://missing_pkg/meshes/slider.stl" in warnings[0].getMessage()
    assert prepared.missing_meshes == ("package://missing_pkg/meshes/slider.stl",)
    assert "package://planar_meshes" not in prepared.text and "cube.obj" in prepared.text
    assert "slider" in prepared.links_without_collision and "link1" not in prepared.links_without_collision


def test_simulation_reports_links_without_collision_geometry(planar):
    pytest.importorskip("pybullet")
    t = torch.linspace(0, 1, 30, dtype=torch.float64)
    q = torch.stack([0.5 * t, 0.1 * t, -0.5 * t], -1)
    report = tp.sim.check_in_pybullet(planar, q, times=t)
    assert "slider" in report.links_without_collision and "link2" not in report.links_without_collision
    # the dropped mesh does not stop PyBullet from replaying the arm
    assert report.max_position_error_m < 5e-3 and report.joint_limit_violations == []


def test_material_tags_do_not_reach_stderr(planar_files, capfd):
    """The URDF is parsed by torchpwlfd's own tree parser; pytorch-kinematics' parser (which
    complains about a <material> inside a <collision>) only ever sees the validated tree's links and
    joints, also where a pytorch-kinematics chain is asked for."""
    urdf, package_dirs = planar_files
    arm = tp.robots.Arm.from_urdf(urdf, "tool", package_dirs=package_dirs)
    arm.chain()
    assert "Unknown tag" not in capfd.readouterr().err


def test_bad_input_names_the_argument(planar_files, planar, tmp_path):
    urdf, _ = planar_files
    with pytest.raises(ValueError, match="urdf_path: no URDF file"):
        tp.robots.Arm.from_urdf(tmp_path / "nope.urdf", "tool")
    with pytest.raises(ValueError, match=r"end_link 'hand' is not a link of the URDF; its links are: base, link1"):
        tp.robots.Arm.from_urdf(urdf, "hand")
    with pytest.raises(ValueError, match="base_link 'link2' is not on the path"):
        tp.robots.Arm.from_urdf(urdf, "slider", base_link="link2")
    with pytest.raises(ValueError, match="base_link 'slider': the joints"):
        tp.robots.Arm.from_urdf(urdf, "tool", base_link="slider")
    with pytest.raises(ValueError, match="has no movable joint"):
        tp.robots.Arm.from_urdf(urdf, "base")
    with pytest.raises(TypeError, match="end_link must be a link name"):
        tp.robots.Arm.from_urdf(urdf, 3)
    with pytest.raises(ValueError, match=r"q must have last dimension 3 \(J, the joints"):
        planar.forward_kinematics(torch.zeros(5, 7, dtype=torch.float64))
    with pytest.raises(ValueError, match="full pose .* needs at least 6"):
        planar.inverse_kinematics(torch.zeros(1, 3, dtype=torch.float64), torch.tensor([[0.0, 0.0, 0.0, 1.0]], dtype=torch.float64))
    with pytest.raises(ValueError, match="velocity_limit must be positive"):
        tp.robots.Arm.from_urdf(urdf, "tool", velocity_limit=[1.0, 0.0, 1.0])
    with pytest.raises(ValueError, match=r"rest_posture must have shape \(3,\)"):
        tp.robots.Arm.from_urdf(urdf, "tool", rest_posture=[0.0] * 7)
    not_urdf = tmp_path / "model.sdf"
    not_urdf.write_text("<sdf version='1.6'/>")
    with pytest.raises(ValueError, match="is not a URDF"):
        tp.robots.Arm.from_urdf(not_urdf, "tool")


def test_base_link_fixed_to_the_root_is_an_origin_shift(planar_files):
    urdf, package_dirs = planar_files
    from_root = tp.robots.Arm.from_urdf(urdf, "tool", package_dirs=package_dirs)
    # link1b hangs off link1 (movable), so only the root is a valid base here; a base_link equal to the root
    same = tp.robots.Arm.from_urdf(urdf, "tool", base_link="base", package_dirs=package_dirs)
    q = torch.tensor([[0.1, 0.1, 0.1]], dtype=torch.float64)
    torch.testing.assert_close(same.forward_kinematics(q)[0], from_root.forward_kinematics(q)[0])
    torch.testing.assert_close(same.root_position, torch.zeros(3, dtype=torch.float64))
