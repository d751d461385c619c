"""check_in_pybullet on URDFs whose meshes were dropped (torchpwlfd.sim.trust): the report says it
cannot be trusted and names the links, the default replay is then kinematic, which tracks the
targets to PyBullet's forward-kinematics rounding and still reports limit violations and
collisions; a URDF with its meshes replays as before."""

from __future__ import annotations

import logging
import math
import shutil
import xml.etree.ElementTree as ElementTree
from pathlib import Path

import numpy as np
import pytest
import torch

import torchpwlfd as tp
from conftest import rounding_tol

pybullet = pytest.importorskip("pybullet")
pytestmark = pytest.mark.usefixtures("one_torch_thread")

PHYSICS_STEP = 1.0 / tp.sim.PHYSICS_HZ

# Three revolute joints (z, y, y) with inertials; link2's and link3's collision geometry is a mesh
# (MESH: a file that exists or not), the base and link1 have boxes, the tool frame is massless (an
# explicit zero mass: without <inertial> PyBullet would make it a 1 kg point mass, and the report
# would say so).
ARM_URDF = """<?xml version="1.0"?>
<robot name="three">
  <link name="base"><collision><geometry><box size="0.1 0.1 0.1"/></geometry></collision></link>
  <link name="link1">
    <inertial><origin xyz="0 0 0.1"/><mass value="1.0"/><inertia ixx="0.004" ixy="0" ixz="0" iyy="0.004" iyz="0" izz="0.001"/></inertial>
    <collision><origin xyz="0 0 0.1"/><geometry><box size="0.04 0.04 0.12"/></geometry></collision>
  </link>
  <link name="link2">
    <inertial><origin xyz="0.15 0 0"/><mass value="1.0"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.008" iyz="0" izz="0.008"/></inertial>
    <collision><origin xyz="0.15 0 0"/><geometry><mesh filename="MESH" scale="0.25 0.04 0.04"/></geometry></collision>
  </link>
  <link name="link3">
    <inertial><origin xyz="0.1 0 0"/><mass value="0.5"/><inertia ixx="0.0005" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.002"/></inertial>
    <collision><origin xyz="0.1 0 0"/><geometry><mesh filename="MESH" scale="0.16 0.03 0.03"/></geometry></collision>
  </link>
  <link name="tool"><inertial><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial></link>
  <joint name="j1" type="revolute"><parent link="base"/><child link="link1"/><origin xyz="0 0 0.05"/>
    <axis xyz="0 0 1"/><limit lower="-2.5" upper="2.5" velocity="2" effort="50"/></joint>
  <joint name="j2" type="revolute"><parent link="link1"/><child link="link2"/><origin xyz="0 0 0.2"/>
    <axis xyz="0 1 0"/><limit lower="-1.5" upper="1.5" velocity="2" effort="50"/></joint>
  <joint name="j3" type="revolute"><parent link="link2"/><child link="link3"/><origin xyz="0.3 0 0"/>
    <axis xyz="0 1 0"/><limit lower="-2.0" upper="2.0" velocity="2" effort="20"/></joint>
  <joint name="tool_joint" type="fixed"><parent link="link3"/><child link="tool"/><origin xyz="0.2 0 0"/></joint>
</robot>
"""

# a unit cube centred at the origin, scaled per link above
CUBE_OBJ = "\n".join(
    [f"v {x} {y} {z}" for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)]
    + ["f 1 3 4 2", "f 5 6 8 7", "f 1 2 6 5", "f 3 7 8 4", "f 1 5 7 3", "f 2 4 8 6"]
) + "\n"


def write_arm(folder: Path, with_meshes: bool) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    if with_meshes:
        (folder / "cube.obj").write_text(CUBE_OBJ)
    path = folder / "three.urdf"
    path.write_text(ARM_URDF.replace("MESH", "cube.obj" if with_meshes else "missing/cube.obj"))
    return path


@pytest.fixture(scope="module")
def arms(tmp_path_factory):
    folder = tmp_path_factory.mktemp("arms")
    return {kind: tp.robots.Arm.from_urdf(write_arm(folder / kind, kind == "meshes"), "tool")
            for kind in ("meshes", "dropped")}


def urdf_tool_position(urdf: Path, q: np.ndarray) -> np.ndarray:
    """`(T, 3)`: the tool position composed from the URDF text in numpy float64 (origins without
    rotation, revolute axes), an oracle independent of both PyBullet and the library."""
    root = ElementTree.parse(urdf).getroot()
    out = []
    for row in q:
        R, p, k = np.eye(3), np.zeros(3), 0
        for joint in root.findall("joint"):
            origin = joint.find("origin")
            p = p + R @ np.array([float(v) for v in (origin.get("xyz") if origin is not None else "0 0 0").split()])
            if joint.get("type") == "revolute":
                a = np.array([float(v) for v in joint.find("axis").get("xyz").split()])
                K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
                R = R @ (np.eye(3) + math.sin(row[k]) * K + (1 - math.cos(row[k])) * K @ K)
                k += 1
        out.append(p)
    return np.array(out)


def sweep(arm, T: int = 25, every: int = 4, amplitude: float = 0.6) -> tuple[torch.Tensor, torch.Tensor]:
    """Joint targets on sample times that lie on the physics steps (``every`` steps apart), so the
    report's values at the samples are recorded ones, not interpolated between steps."""
    times = torch.arange(T, dtype=torch.float64) * every * PHYSICS_STEP
    s = torch.sin(math.pi * times / times[-1]).unsqueeze(-1)
    q = torch.tensor([0.2, 0.3, -0.4], dtype=torch.float64) + amplitude * s * torch.tensor([1.0, -0.5, 1.0], dtype=torch.float64)
    return q, times


def test_dropped_meshes_make_the_report_untrusted_and_name_the_links(arms, caplog):
    arm = arms["dropped"]
    q, times = sweep(arm)
    with caplog.at_level(logging.WARNING, logger="torchpwlfd.sim.pybullet_check"):
        report = tp.sim.check_in_pybullet(arm, q, times=times)
    assert not report.trustworthy and report.mode == "kinematic"  # chosen by mode="auto"
    # every moving link without geometry is listed; the massless tool frame is no body to doubt
    assert set(report.links_without_collision) == {"link2", "link3", "tool"}
    assert report.links_with_degenerate_inertia == ("link2", "link3")
    assert len(report.warnings) == 2 and "link2, link3" in report.warnings[0] and "replayed kinematically" in report.warnings[1]
    assert "trustworthy=False" in repr(report) and "mode='kinematic'" in repr(report) and "link3" in repr(report)
    assert any("link2, link3" in record.getMessage() for record in caplog.records)
    forced = tp.sim.check_in_pybullet(arm, q, times=times, mode="dynamic")
    assert forced.mode == "dynamic" and not forced.trustworthy and "mode='kinematic' avoids it" in forced.warnings[1]


def test_kinematic_replay_tracks_the_targets_to_rounding(arms):
    arm = arms["dropped"]
    q, times = sweep(arm)
    oracle = torch.from_numpy(urdf_tool_position(Path(arm.urdf_path), q.numpy()))
    _, quaternion = arm.forward_kinematics(q)
    report = tp.sim.check_in_pybullet(arm, q, position=oracle, quaternion=quaternion, times=times)
    assert report.mode == "kinematic"
    # PyBullet composes the transforms in double but hands link states out in float32
    # (getLinkState gives 0.49750208854675293, a float32, for the oracle's 0.4975020826...): the
    # positions are float32 roundings of values up to the arm's reach (0.75 m), a few roundings
    # with the tool offset applied; the oracle's float64 rounding is far below. The sample times
    # are physics steps, so nothing is interpolated across a step. (There is no float64 path to
    # validate a tighter bound against: this is float32's formula.)
    bound = rounding_tol(0.75, dtype=torch.float32, n=4)
    assert report.max_position_error_m <= bound, report.max_position_error_m
    # the recorded joints are the targets, up to the linear interpolation's rounding at the steps
    # (and PyBullet's float32 hand-out, as for the positions)
    torch.testing.assert_close(report.simulated_q, q, atol=rounding_tol(float(q.abs().max()), dtype=torch.float32, n=4), rtol=0)


def test_kinematic_replay_still_reports_limit_violations_and_collisions(arms):
    dropped, meshes = arms["dropped"], arms["meshes"]
    q, times = sweep(dropped, amplitude=1.5)  # joint 3 reaches -0.4 + 1.5 = 1.1 and joint 1 1.7 ...
    q = q.clone()
    q[10:14, 1] = 1.7  # ... and joint 2 sits 0.2 rad beyond its upper limit 1.5 for four samples
    report = tp.sim.check_in_pybullet(dropped, q, times=times)
    assert report.mode == "kinematic"
    found = {(v.source, v.joint_name): v for v in report.joint_limit_violations}
    assert set(found) == {("target", "j2"), ("simulated", "j2")}
    # kinematically the simulated joint is the target itself (at the physics steps on the samples)
    assert found["simulated", "j2"].worst_value == pytest.approx(1.7, abs=rounding_tol(1.7, dtype=torch.float32, n=4))
    assert found["simulated", "j2"].excess == pytest.approx(0.2, abs=rounding_tol(1.7, dtype=torch.float32, n=4))
    # a box across link1's column: kinematic and dynamic replays of the model with meshes see the
    # same contact, at the same physics steps to within one
    q, times = sweep(meshes)
    # link2 (0.25 m along its x, from (0, 0, 0.25)) sweeps the azimuth q1 = 0.2 .. 0.8 rad level at
    # mid-sweep: a box at azimuth 0.8, 0.15 m out, is hit around the middle of the sweep only
    box = ((0.03, 0.03, 0.03), (0.15 * math.cos(0.8), 0.15 * math.sin(0.8), 0.25), (0.0, 0.0, 0.0, 1.0))
    kinematic = tp.sim.check_in_pybullet(meshes, q, times=times, obstacles=[box], mode="kinematic")
    dynamic = tp.sim.check_in_pybullet(meshes, q, times=times, obstacles=[box], mode="dynamic")
    pairs = lambda r: {(c.link, c.other) for c in r.obstacle_collisions}  # noqa: E731
    assert ("link2", "box0") in pairs(kinematic) and pairs(kinematic) == pairs(dynamic)
    for a, b in zip(sorted(kinematic.obstacle_collisions, key=lambda c: c.link),
                    sorted(dynamic.obstacle_collisions, key=lambda c: c.link)):
        assert abs(a.first_time - b.first_time) <= PHYSICS_STEP * 1.5 and abs(a.n_steps - b.n_steps) <= 2


def test_a_urdf_with_meshes_replays_as_before(arms):
    arm = arms["meshes"]
    q, times = sweep(arm)
    report = tp.sim.check_in_pybullet(arm, q, times=times)
    assert report.trustworthy and report.mode == "dynamic" and report.warnings == ()
    assert report.links_without_collision == ("tool",) and report.links_with_degenerate_inertia == ()
    assert "trustworthy=True" in repr(report)
    explicit = tp.sim.check_in_pybullet(arm, q, times=times, mode="dynamic")
    assert torch.equal(report.simulated_q, explicit.simulated_q)  # the same replay in a fresh world: same ops, same data
    assert report.max_position_error_m <= 5e-3


def test_iiwa_without_its_meshes_names_every_link(tmp_path):
    source = Path(tp.robots.IIWA().urdf_path)
    shutil.copy(source, tmp_path / "model.urdf")  # the meshes/ folder stays behind
    arm = tp.robots.Arm.from_urdf(tmp_path / "model.urdf", "lbr_iiwa_link_7")
    q = arm.clamp(torch.tensor([0.3, 0.7, -0.2, -1.2, 0.4, 0.9, 0.1], dtype=torch.float64).expand(3, 7).clone())
    batch = tp.sim.check_in_pybullet(arm, torch.stack([q, q]))
    names = tuple(f"lbr_iiwa_link_{k}" for k in range(1, 8))
    assert not batch.trustworthy and batch.mode == "kinematic"
    assert batch[0].links_with_degenerate_inertia == names and "trustworthy=False" in repr(batch)
    with_meshes = tp.sim.check_in_pybullet(tp.robots.IIWA(), q)
    assert with_meshes.trustworthy and with_meshes.mode == "dynamic"


def test_an_unknown_mode_is_refused(arms):
    q, times = sweep(arms["meshes"], T=3)
    with pytest.raises(ValueError, match=r"mode must be one of \('auto', 'dynamic', 'kinematic'\), got 'physics'"):
        tp.sim.check_in_pybullet(arms["meshes"], q, times=times, mode="physics")
