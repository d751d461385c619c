"""check_in_pybullet's self-collision pairs count the chain's mimic joints: a link moved by the
arm's joint and a mimic joint after it is two joints from the robot's static parts."""

from __future__ import annotations

import math

import pytest
import torch

import torchpwlfd as tp

pybullet = pytest.importorskip("pybullet")
pytestmark = pytest.mark.usefixtures("one_torch_thread")

# j1 turns about z; j2 (mimic of j1, multiplier 1) turns "link2" (a 0.5 m box) by as much again,
# so link2 turns by 2 j1 relative to the base; "post" is fixed on the base 0.4 m away at 90 degrees
MIMIC_URDF = """<?xml version="1.0"?>
<robot name="mimic_sweep">
  <link name="base"><collision><geometry><box size="0.1 0.1 0.1"/></geometry></collision></link>
  <link name="link1"><collision><origin xyz="0 0 0.2"/><geometry><box size="0.04 0.04 0.04"/></geometry></collision></link>
  <link name="link2"><collision><origin xyz="0.25 0 0"/><geometry><box size="0.5 0.04 0.04"/></geometry></collision></link>
  <link name="tool"/>
  <link name="post"><collision><geometry><box size="0.1 0.1 0.3"/></geometry></collision></link>
  <joint name="j1" type="revolute"><parent link="base"/><child link="link1"/><origin xyz="0 0 0.05"/>
    <axis xyz="0 0 1"/><limit lower="-1.5" upper="1.5" velocity="2" effort="100"/></joint>
  <joint name="j2" type="revolute"><parent link="link1"/><child link="link2"/><origin xyz="0 0 0.3"/>
    <axis xyz="0 0 1"/><limit lower="-3" upper="3" velocity="4" effort="100"/><mimic joint="j1" multiplier="1"/></joint>
  <joint name="tool_fixed" type="fixed"><parent link="link2"/><child link="tool"/><origin xyz="0.5 0 0"/></joint>
  <joint name="post_fixed" type="fixed"><parent link="base"/><child link="post"/><origin xyz="0 0.4 0.35"/></joint>
</robot>
"""


def test_a_link_below_a_mimic_joint_collides_with_the_static_parts(tmp_path):
    path = tmp_path / "mimic_sweep.urdf"
    path.write_text(MIMIC_URDF)
    arm = tp.robots.Arm.from_urdf(path, "tool")
    assert arm.joint_names == ["j1"] and [m[:2] for m in arm.mimic_joints] == [("j2", "j1")]
    t = torch.linspace(0, 1, 40, dtype=torch.float64)
    # link2 turns by 2 j1: from along +x (clear) to +y, through the post (j1 alone would stop at 45 degrees)
    report = tp.sim.check_in_pybullet(arm, (0.25 * math.pi * t).unsqueeze(-1), times=t)
    hits = {frozenset((c.link, c.other_link)) for c in report.self_collisions}
    assert frozenset(("link2", "post")) in hits, hits
    assert not report.ok
    # link1 and link2 are one joint apart: never a pair
    assert frozenset(("link1", "link2")) not in hits
    clear = tp.sim.check_in_pybullet(arm, (-0.25 * t).unsqueeze(-1), times=t)
    assert clear.collisions == [] and clear.ok, clear
