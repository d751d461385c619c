"""URDF failure classes as found in the wild: each loads, or is refused with a ValueError that
names the element and says what to do, before pytorch-kinematics or PyBullet sees the file."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import torchpwlfd as tp

pytestmark = pytest.mark.usefixtures("one_torch_thread")

LINK = '<link name="{0}"/>'
JOINT = ('<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
         '<origin xyz="{xyz}" rpy="{rpy}"/><axis xyz="{axis}"/>'
         '<limit lower="-2" upper="2" velocity="1" effort="1"/>{extra}</joint>')


def joint(name, parent, child, kind="revolute", xyz="0 0 0.1", rpy="0 0 0", axis="0 0 1", extra=""):
    return JOINT.format(name=name, kind=kind, parent=parent, child=child, xyz=xyz, rpy=rpy, axis=axis, extra=extra)


def urdf(links, joints, extra="") -> str:
    return '<?xml version="1.0"?><robot name="r">' + "".join(LINK.format(l) for l in links) + "".join(joints) + extra + "</robot>"


def chain3(**changes) -> str:
    """base -> l1 -> l2 -> l3, three revolute joints; ``changes`` replace one joint's keywords."""
    spec = {"j1": dict(parent="base", child="l1"), "j2": dict(parent="l1", child="l2"), "j3": dict(parent="l2", child="l3")}
    for name, change in changes.items():
        spec[name].update(change)
    return urdf(["base", "l1", "l2", "l3"], [joint(name, **kw) for name, kw in spec.items()])


def load(tmp_path, text: str, end: str = "l3", **kw) -> tp.robots.Arm:
    path = tmp_path / "robot.urdf"
    path.write_text(text)
    return tp.robots.Arm.from_urdf(path, end, **kw)


def test_two_parents_are_refused_before_pybullet(tmp_path):
    """A link with two parent joints built and then crashed PyBullet (SIGSEGV in check_in_pybullet)."""
    text = chain3() .replace("</robot>", joint("j4", "base", "l2") + "</robot>")
    with pytest.raises(ValueError, match=r"link 'l2' is the child of two joints, 'j2' and 'j4'.*remove one"):
        load(tmp_path, text)


def test_missing_parent_link_names_the_joint(tmp_path):
    text = urdf(["base", "l1", "l3"], [joint("j1", "base", "l1"), joint("j2", "l2", "l3")])
    with pytest.raises(ValueError, match=r"joint 'j2': its parent link 'l2' is not a link of the URDF; add <link"):
        load(tmp_path, text)


def test_closed_loop_is_named(tmp_path):
    text = urdf(["base", "a", "b"], [joint("ja", "b", "a"), joint("jb", "a", "b")])
    with pytest.raises(ValueError, match=r"closed loop .*'ja', 'jb'.*cut the loop"):
        load(tmp_path, text, end="a")


def test_two_roots_are_named(tmp_path):
    text = urdf(["base", "l1", "lonely"], [joint("j1", "base", "l1")])
    with pytest.raises(ValueError, match=r"\['base', 'lonely'\] have no parent joint"):
        load(tmp_path, text, end="l1")


@pytest.mark.parametrize("field, value", [("xyz", "nan 0 0"), ("rpy", "0 inf 0"), ("xyz", "0 0"), ("xyz", "a b c")])
def test_non_finite_origins_are_refused(tmp_path, field, value):
    with pytest.raises(ValueError, match=rf"joint 'j2': <origin {field}=.*must be three finite numbers"):
        load(tmp_path, chain3(j2={field: value}))


def test_zero_axis_is_refused_and_others_normalised(tmp_path):
    with pytest.raises(ValueError, match=r"joint 'j3': the axis \(0.0, 0.0, 0.0\) is zero"):
        load(tmp_path, chain3(j3=dict(axis="0 0 0")))
    arm = load(tmp_path, chain3(j3=dict(axis="0 0 2.5")))
    assert arm.urdf_tree.joint("j3").axis == (0.0, 0.0, 1.0)
    reference = load(tmp_path, chain3())
    q = torch.tensor([[0.3, -0.4, 0.9]], dtype=torch.float64)
    # the same unit axis: the same operations on the same data, so the same bits
    assert torch.equal(arm.forward_kinematics(q)[1], reference.forward_kinematics(q)[1])  # same ops, same data (above)


def test_unknown_joint_type_and_bad_limits_are_named(tmp_path):
    with pytest.raises(ValueError, match=r"joint 'j2': unknown type 'hinge'"):
        load(tmp_path, chain3(j2=dict(kind="hinge")))
    text = chain3().replace('lower="-2" upper="2"', 'lower="2" upper="-2"', 1)
    with pytest.raises(ValueError, match=r"joint 'j1': lower limit 2.0 is above the upper limit -2.0"):
        load(tmp_path, text)


def test_mimic_joint_in_the_chain_follows_its_master(tmp_path):
    """The mimic joint is no arm joint; FK, Jacobian and IK keep q_j3 = -0.5 q_j2 + 0.1 (the
    relation IK used to break by 1.69 rad, counting j3 as free)."""
    arm = load(tmp_path, chain3(j3=dict(extra='<mimic joint="j2" multiplier="-0.5" offset="0.1"/>', axis="0 1 0")))
    assert arm.joint_names == ["j1", "j2"] and arm.mimic_joints == (("j3", "j2", -0.5, 0.1),)
    free = load(tmp_path, chain3(j3=dict(axis="0 1 0")))
    q = torch.tensor([[0.3, -0.4]], dtype=torch.float64)
    expected = torch.tensor([[0.3, -0.4, -0.5 * -0.4 + 0.1]], dtype=torch.float64)
    # the free arm at the mimic's value: the same chained products on the same joint values
    assert torch.equal(arm.forward_kinematics(q)[0], free.forward_kinematics(expected)[0])  # exact: -0.5 q is a power-of-two scaling, then the same ops
    J_free = free.jacobian(expected)
    # the mimic column folded into its master's: one multiply-add of unit-scale entries
    torch.testing.assert_close(arm.jacobian(q), torch.stack([J_free[..., 0], J_free[..., 1] - 0.5 * J_free[..., 2]], -1),
                               atol=4 * torch.finfo(torch.float64).eps, rtol=0)


def test_mimic_of_a_joint_outside_the_chain_is_refused_by_name(tmp_path):
    text = urdf(["base", "l1", "l2", "side"], [joint("j1", "base", "l1"), joint("s", "base", "side"),
                                               joint("j2", "l1", "l2", extra='<mimic joint="s"/>')])
    with pytest.raises(ValueError, match=r"joint 'j2' of the chain 'base' -> 'l2' mimics 's', which is not in the chain"):
        load(tmp_path, text, end="l2")


def test_mimic_cycles_and_unknown_masters_are_refused(tmp_path):
    with pytest.raises(ValueError, match=r"<mimic joint='nope'> is not a joint of the URDF"):
        load(tmp_path, chain3(j3=dict(extra='<mimic joint="nope"/>')))
    text = chain3(j2=dict(extra='<mimic joint="j3"/>'), j3=dict(extra='<mimic joint="j2"/>'))
    with pytest.raises(ValueError, match=r"mimic each other in a cycle"):
        load(tmp_path, text)


def test_mimic_fingers_beside_the_chain_are_held(tmp_path):
    text = chain3().replace("</robot>", '<link name="f1"/><link name="f2"/>' + joint("fa", "l3", "f1", kind="prismatic")
                            + joint("fb", "l3", "f2", kind="prismatic", extra='<mimic joint="fa"/>') + "</robot>")
    arm = load(tmp_path, text)
    assert arm.joint_names == ["j1", "j2", "j3"] and arm.mimic_joints == ()


TAGS = """
  <transmission name="t1"><type>transmission_interface/SimpleTransmission</type>
    <joint name="j1"><hardwareInterface>EffortJointInterface</hardwareInterface></joint>
    <actuator name="m1"><mechanicalReduction>reduction</mechanicalReduction></actuator></transmission>
  <gazebo reference="l1"><material>Gazebo/Grey</material><selfCollide>true</selfCollide></gazebo>
  <gazebo><plugin name="ros_control" filename="libgazebo_ros_control.so"/></gazebo>
  <ros2_control name="x" type="system"><hardware><plugin>mock</plugin></hardware></ros2_control>
"""


def test_transmission_gazebo_and_ros2_control_tags_are_ignored(tmp_path):
    """pytorch-kinematics' parser raised ``could not convert string to float: 'reduction'`` here."""
    arm = load(tmp_path, chain3().replace("</robot>", TAGS + "</robot>"))
    assert arm.n_joints == 3
    assert list(arm.chain().get_joint_parameter_names()) == ["j1", "j2", "j3"]


def test_package_dae_meshes_load_and_replay(tmp_path):
    """``package://`` meshes in .dae (PyBullet reads COLLADA): resolved through package_dirs, or
    dropped with a warning; kinematics never needs them."""
    pytest.importorskip("pybullet")
    mesh = ('<visual><geometry><mesh filename="package://pkg/meshes/part.dae"/></geometry></visual>'
            '<collision><geometry><box size="0.02 0.02 0.02"/></geometry></collision>')
    text = chain3().replace('<link name="l2"/>', f'<link name="l2">{mesh}</link>')
    arm = load(tmp_path, text)
    assert arm.pybullet_urdf().missing_meshes == ("package://pkg/meshes/part.dae",)
    q = torch.zeros(5, 3, dtype=torch.float64)
    report = tp.sim.check_in_pybullet(arm, q, times=torch.linspace(0, 1, 5, dtype=torch.float64))
    assert report.max_position_error_m < 1e-3


def test_mimic_joint_follows_its_master_in_pybullet(tmp_path):
    pytest.importorskip("pybullet")
    extra = '<mimic joint="j2" multiplier="-0.5" offset="0.1"/>'
    arm = load(tmp_path, chain3(j3=dict(extra=extra, axis="0 1 0")), tool_position=(0.1, 0.0, 0.0))
    t = torch.linspace(0, 1, 20, dtype=torch.float64)
    q = torch.stack([0.5 * t, -0.8 * t], -1)
    position, quaternion = arm.forward_kinematics(q)
    report = tp.sim.check_in_pybullet(arm, q, position=position, quaternion=quaternion, times=t)
    # PyBullet tracks the motor targets to about a millimetre and a milliradian
    assert report.max_position_error_m < 5e-3 and report.max_orientation_error_rad < 5e-3
    # the contrast: a replay that held the mimic joint at 0 would be off by its 0.1 .. 0.5 rad
    arm.mimic_joints = ()
    held = tp.sim.check_in_pybullet(arm, q, position=position, quaternion=quaternion, times=t)
    assert held.max_orientation_error_rad > 0.09


def test_malformed_tree_never_reaches_pybullet_in_a_subprocess(tmp_path):
    """The two-parent file crashed the interpreter; now the whole path raises a ValueError (run in a
    subprocess so that a crash would fail this test instead of the session)."""
    pytest.importorskip("pybullet")
    path = tmp_path / "two_parents.urdf"
    path.write_text(chain3().replace("</robot>", joint("j4", "base", "l2") + "</robot>"))
    code = (
        "import torch, torchpwlfd as tp\n"
        "try:\n"
        f"    arm = tp.robots.Arm.from_urdf({str(path)!r}, 'l3')\n"
        "    tp.sim.check_in_pybullet(arm, torch.zeros(3, 3, dtype=torch.float64))\n"
        "except ValueError as error:\n"
        "    print('refused:', error)\n"
    )
    root = str(Path(__file__).resolve().parents[2])
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([root] + sys.path))
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, env=env)
    assert done.returncode == 0, done.stderr
    assert "refused:" in done.stdout and "child of two joints" in done.stdout


def test_pybullet_data_xarm6_loads():
    data = pytest.importorskip("pybullet_data")
    arm = tp.robots.Arm.from_urdf(os.path.join(data.getDataPath(), "xarm", "xarm6_robot.urdf"), "link6")
    assert arm.n_joints == 6 and math.isfinite(float(arm.joint_lower.sum()))


def test_floating_joint_beside_the_chain_loads_and_in_the_chain_is_refused(tmp_path):
    text = chain3().replace("</robot>", '<link name="world"/>' + joint("float", "world", "base", kind="floating") + "</robot>")
    arm = load(tmp_path, text, base_link="base")
    assert arm.joint_names == ["j1", "j2", "j3"]
    with pytest.raises(ValueError, match=r"joint 'float' between 'world' and 'l3' is floating.*choose a base_link below it"):
        load(tmp_path, text)
