"""The whole-arm obstacle model of an arm whose chain has a mimic joint: its capsules against the
float64 evaluation of the URDF text (the mimic joint following its master, a finger beside the
chain held at its nearest limit) and its gradient in the arm's joints against central differences."""

from __future__ import annotations

import math

import pytest
import torch

import torchpwlfd as tp
from .test_arm import assert_capsules_match_the_oracle
from torchpwlfd.obstacles import LinkGeometry, Sphere, arm_signed_distances

pytestmark = pytest.mark.usefixtures("one_torch_thread")

# j2 (in the chain, between j1 and j3) mimics j1; the finger's prismatic joint beside the chain is
# held at its lower limit 0.01 m (0 is outside its range)
MIMIC_URDF = """<?xml version="1.0"?>
<robot name="mimic_arm">
  <link name="base"><collision><geometry><box size="0.2 0.2 0.1"/></geometry></collision></link>
  <link name="l1"><collision><origin xyz="0 0 0.15"/><geometry><cylinder radius="0.04" length="0.3"/></geometry></collision></link>
  <link name="l2"><collision><origin xyz="0.125 0 0" rpy="0 1.5707963267948966 0"/>
    <geometry><cylinder radius="0.03" length="0.25"/></geometry></collision></link>
  <link name="l3"><collision><origin xyz="0.1 0 0" rpy="0 1.5707963267948966 0"/>
    <geometry><cylinder radius="0.025" length="0.2"/></geometry></collision></link>
  <link name="finger"><collision><geometry><box size="0.02 0.02 0.06"/></geometry></collision></link>
  <link name="tool"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><origin xyz="0 0 0.05"/><axis xyz="0 0 1"/>
    <limit lower="-2.5" upper="2.5" effort="10" velocity="1"/></joint>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/><origin xyz="0 0 0.3" rpy="0.1 0 0"/>
    <axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="10" velocity="1"/><mimic joint="j1" multiplier="-0.7" offset="0.2"/></joint>
  <joint name="j3" type="revolute"><parent link="l2"/><child link="l3"/><origin xyz="0.25 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2" upper="2" effort="10" velocity="1"/></joint>
  <joint name="tool_fixed" type="fixed"><parent link="l3"/><child link="tool"/><origin xyz="0.2 0 0"/></joint>
  <joint name="finger_joint" type="prismatic"><parent link="l3"/><child link="finger"/><origin xyz="0.2 0.02 0"/>
    <axis xyz="0 1 0"/><limit lower="0.01" upper="0.04" effort="10" velocity="1"/></joint>
</robot>
"""


@pytest.fixture(scope="module")
def mimic_arm(tmp_path_factory):
    path = tmp_path_factory.mktemp("mimic") / "mimic_arm.urdf"
    path.write_text(MIMIC_URDF)
    arm = tp.robots.Arm.from_urdf(path, "tool", base_position=[0.1, -0.2, 0.3],
                                  base_quaternion=[0.0, 0.0, math.sin(0.4), math.cos(0.4)])
    assert arm.joint_names == ["j1", "j3"] and [m[:2] for m in arm.mimic_joints] == [("j2", "j1")]
    return arm


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_capsules_follow_the_mimic_joint(mimic_arm, dtype):
    """Every capsule, the chain joints' axes and origins (j2's included) against the oracle, to the
    derived bound of the presets' test (float32: the same formula at float32's eps)."""
    assert_capsules_match_the_oracle(mimic_arm, dtype, n=16)


@pytest.mark.parametrize("link", ["l2", "l3"])
def test_gradient_in_the_arm_joints_includes_the_mimic_joint(mimic_arm, link):
    """A capsule on ``link`` near a sphere: ``d phi / d j1`` carries j2's motion (``-0.7`` times its
    column), checked against central differences of the distance in the arm's joints."""
    geometry = LinkGeometry([link], torch.tensor([[0.02, 0.0, -0.05]], dtype=torch.float64),
                            torch.tensor([[0.0, 0.01, 0.06]], dtype=torch.float64), torch.tensor([0.03], dtype=torch.float64))
    sphere = Sphere(torch.tensor([0.35, 0.05, 0.75], dtype=torch.float64), 0.06)
    g = torch.Generator().manual_seed(3)
    lower, upper = mimic_arm.joint_lower, mimic_arm.joint_upper
    q = (lower + (upper - lower) * torch.rand(24, 2, generator=g, dtype=torch.float64)) * 0.6
    phi, grad = arm_signed_distances(mimic_arm, q, sphere, geometry)
    # h = 1e-5 rad: truncation h^2 |phi'''| / 6 (|phi'''| < 1e2 m/rad^3 for levers < 0.7 m, distances > 2 cm)
    # plus rounding eps |phi| / h ~ 2e-11: below 1e-8 (measured 5e-11)
    h = 1e-5
    fd = torch.stack([(arm_signed_distances(mimic_arm, q + h * e, sphere, geometry)[0]
                       - arm_signed_distances(mimic_arm, q - h * e, sphere, geometry)[0]) / (2 * h)
                      for e in torch.eye(2, dtype=torch.float64)], -1)
    assert float(phi.min()) > 0.02, float(phi.min())
    assert torch.allclose(grad, fd, atol=1e-8, rtol=0), float((grad - fd).abs().max())
    if link == "l2":
        assert bool((grad[..., 1] == 0).all())  # j3 does not move l2
