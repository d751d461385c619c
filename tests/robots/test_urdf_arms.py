"""Public arm descriptions of ten makers: forward kinematics against an independent float64
evaluation of the URDF text, the Jacobian against finite differences, IK round trips, mimic joints.

Sources: pybullet_data (KUKA iiwa, Franka Panda, UFactory xArm 6) and the ``example-robot-data``
package (BSD-3, pure data: UR5, Kinova Jaco 2, Rethink Baxter, Willow Garage PR2, PAL TIAGo,
UFactory xArm 7, Unitree Z1, SO-101), plus the ADAM model of ../shared where present. Each skips
cleanly without its source.
"""

from __future__ import annotations

import importlib.metadata
import math
import os
from pathlib import Path

import numpy as np
import pytest
import torch

import torchpwlfd as tp
from urdf_oracle import oracle_fk  # the float64 evaluation of the URDF text (tests/urdf_oracle.py)

pytestmark = pytest.mark.usefixtures("one_torch_thread")

EPS64 = float(np.finfo(np.float64).eps)
EPS32 = float(np.finfo(np.float32).eps)
ADAM_URDF = Path(__file__).resolve().parents[2].parent / "shared" / "robots" / "adam" / "robotDummy.urdf"


def example_robot_data(*parts: str) -> str:
    """A file of the example-robot-data package (data only, under its cmeel prefix), or skip."""
    try:
        distribution = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError:
        pytest.skip("example-robot-data is not installed (pip install example-robot-data)")
    path = Path(distribution.locate_file(os.path.join("cmeel.prefix", "share", "example-robot-data", "robots", *parts)))
    if not path.is_file():
        pytest.skip(f"example-robot-data has no {'/'.join(parts)}")
    return str(path)


def pybullet_data(*parts: str) -> str:
    data = pytest.importorskip("pybullet_data")
    return os.path.join(data.getDataPath(), *parts)


def adam() -> str:
    if not ADAM_URDF.is_file():
        pytest.skip(f"the ADAM model is not at {ADAM_URDF}")
    return str(ADAM_URDF)


# name: (source of the URDF path, base_link or None, end_link)
ARMS = {
    "kuka-iiwa": (lambda: pybullet_data("kuka_iiwa", "model.urdf"), None, "lbr_iiwa_link_7"),
    "franka-panda": (lambda: pybullet_data("franka_panda", "panda.urdf"), None, "panda_grasptarget"),
    "ufactory-xarm6": (lambda: pybullet_data("xarm", "xarm6_robot.urdf"), None, "link6"),
    "ur5": (lambda: example_robot_data("ur_description", "urdf", "ur5_robot.urdf"), None, "tool0"),
    "kinova-jaco2": (lambda: example_robot_data("kinova_description", "robots", "kinova.urdf"), None, "j2s6s200_end_effector"),
    "baxter-right": (lambda: example_robot_data("baxter_description", "urdf", "baxter.urdf"), None, "right_gripper"),
    "pr2-right": (lambda: example_robot_data("pr2_description", "urdf", "pr2.urdf"), None, "r_gripper_tool_frame"),
    "tiago": (lambda: example_robot_data("tiago_description", "robots", "tiago.urdf"), None, "arm_tool_link"),
    "ufactory-xarm7": (lambda: example_robot_data("xarm_description", "urdf", "xarm7.urdf"), None, "link_eef"),
    "unitree-z1": (lambda: example_robot_data("z1_description", "urdf", "z1.urdf"), None, "gripperStator"),
    "so101": (lambda: example_robot_data("so_arm_description", "urdf", "so101.urdf"), None, "gripper_frame_link"),
    "adam-right": (adam, None, "R_dummy_link"),
    # a mimic joint in the chain: the PR2 finger tip follows its finger joint
    "pr2-finger-tip": (lambda: example_robot_data("pr2_description", "urdf", "pr2.urdf"), None,
                       "r_gripper_l_finger_tip_link"),
}
FULL_POSE = [name for name in ARMS if name != "so101"]  # >= 6 independent joints


def make(name: str) -> tp.robots.Arm:
    source, base, end = ARMS[name]
    return tp.robots.Arm.from_urdf(source(), end, base_link=base)


# ------------------------------------------------------------------------------------ bounds and samples
def reach(arm: tp.robots.Arm) -> float:
    """Sum of the chain's origin offsets and prismatic ranges (m): a bound on any lever arm."""
    joints = arm.urdf_tree.joints_between(arm.base_link, arm.end_link)
    travel = sum(max(abs(j.lower), abs(j.upper)) for j in joints if j.type == "prismatic")
    return sum(math.hypot(*j.xyz) for j in joints) + travel + 1.0


def random_configurations(arm: tp.robots.Arm, n: int, seed: int, margin: float = 0.1) -> torch.Tensor:
    lower, upper = arm.sample_range()
    width = upper - lower
    lower, upper = lower + margin * width, upper - margin * width
    g = torch.Generator().manual_seed(seed)
    return lower + (upper - lower) * torch.rand(n, arm.n_joints, generator=g, dtype=torch.float64)


def fk_differences(arm: tp.robots.Arm, q: torch.Tensor, dtype=torch.float64) -> tuple[float, float, float]:
    """Largest position (m) and rotation-entry differences of ``arm.kinematics(dtype)`` against
    the oracle in the same dtype, and the bound ``c n eps(dtype) reach`` both must stay under."""
    np_dtype = np.float64 if dtype == torch.float64 else np.float32
    R, p, _ = arm.kinematics(dtype, "cpu")(q.to(dtype), with_jacobian=False)
    position, rotation = 0.0, 0.0
    for row, (R_i, p_i) in enumerate(zip(R.double().numpy(), p.double().numpy())):
        values = dict(zip(arm.joint_names, q[row].tolist()))
        R_o, p_o = oracle_fk(arm.urdf_path, arm.base_link, arm.end_link, values, np_dtype)
        position = max(position, float(np.abs(p_i - p_o).max()))
        rotation = max(rotation, float(np.abs(R_i - R_o).max()))
    n = len(arm.urdf_tree.joints_between(arm.base_link, arm.end_link))
    eps = EPS64 if dtype == torch.float64 else EPS32
    # each of the n origins and n motions adds a few eps of relative error to the rotation and
    # eps x (lever <= reach) to the position, in both evaluations: c n eps reach, c = 8
    return position, rotation, 8 * 2 * n * eps * reach(arm)


@pytest.mark.parametrize("name", list(ARMS))
def test_forward_kinematics_equals_the_float64_evaluation_of_the_urdf(name):
    arm = make(name)
    q = random_configurations(arm, 12, seed=1, margin=0.0)
    position, rotation, bound = fk_differences(arm, q)
    assert bound < 1e-12  # the bound asked for holds for every arm here
    assert position <= bound and rotation <= bound, (position, rotation, bound)
    # the public FK (world frame, quaternion) carries the same pose
    p, quat = arm.forward_kinematics(q)
    R_fk = tp.orientation.quaternion_to_matrix(quat)
    R, p_k, _ = arm.kinematics()(q, with_jacobian=False)
    assert float((p - p_k).abs().max()) <= bound and float((R_fk - R).abs().max()) <= bound


@pytest.mark.parametrize("name", ["ur5", "pr2-right", "pr2-finger-tip", "kuka-iiwa"])
def test_the_same_comparison_in_float32_falls_inside_the_same_formula(name):
    """Where the 1e-12 bound of the float64 test comes from: the same FK and oracle in float32 stay
    inside ``c n eps reach`` at float32's eps."""
    arm = make(name)
    q = random_configurations(arm, 12, seed=2, margin=0.0)
    position, rotation, bound = fk_differences(arm, q, torch.float32)
    assert position <= bound and rotation <= bound, (position, rotation, bound)


@pytest.mark.parametrize("name", ["ur5", "pr2-right", "tiago", "pr2-finger-tip", "so101"])
def test_jacobian_matches_central_differences(name):
    arm = make(name)
    q = random_configurations(arm, 4, seed=3)
    J = arm.jacobian(q)
    h = 1e-6
    for k in range(arm.n_joints):
        step = torch.zeros(arm.n_joints, dtype=torch.float64)
        step[k] = h
        (p_plus, q_plus), (p_minus, q_minus) = arm.forward_kinematics(q + step), arm.forward_kinematics(q - step)
        linear = (p_plus - p_minus) / (2 * h)
        rotation = tp.orientation.quaternion_multiply(q_plus, tp.orientation.quaternion_inverse(q_minus))
        angular = tp.orientation.quaternion_log(rotation) / (2 * h)
        # central differences: h^2 |f'''| ~ 1e-12 plus eps reach / h ~ 1e-9
        torch.testing.assert_close(J[..., :3, k], linear, atol=1e-8, rtol=0)
        torch.testing.assert_close(J[..., 3:, k], angular, atol=1e-8, rtol=0)


@pytest.mark.parametrize("name", FULL_POSE)
def test_ik_round_trip(name):
    """Random in-limit joints -> FK -> IK -> FK reaches the same pose within the tolerances."""
    arm = make(name)
    q_true = random_configurations(arm, 6, seed=4, margin=0.15)
    position, quaternion = arm.forward_kinematics(q_true)
    result = arm.inverse_kinematics(position.unsqueeze(1), quaternion.unsqueeze(1))
    assert result.all_reachable, (result.position_error.max(), result.orientation_error.max())
    reached_p, reached_q = arm.forward_kinematics(result.q[:, 0])
    assert float((reached_p - position).norm(dim=-1).max()) <= result.position_tolerance
    angle = tp.orientation.geodesic_distance(reached_q, quaternion)
    assert float(angle.max()) <= result.orientation_tolerance
    assert bool(arm.within_limits(result.q).all())


def test_prismatic_torso_and_mimic_fingers_beside_the_chain():
    """TIAGo and PR2: the torso's prismatic joint is an arm joint; the gripper's mimic joints beside
    the chain are not, and the chain has none."""
    tiago, pr2 = make("tiago"), make("pr2-right")
    assert tiago.joint_names[0] == "torso_lift_joint" and tiago.joint_types[0] == "prismatic"
    assert tiago.n_joints == 8 and pr2.n_joints == 8 and pr2.joint_types[0] == "prismatic"
    assert pr2.mimic_joints == () and all("gripper" not in name for name in pr2.joint_names)


def test_a_mimic_joint_of_the_chain_follows_its_master():
    arm = make("pr2-finger-tip")
    assert "r_gripper_l_finger_tip_joint" not in arm.joint_names
    assert [m[:2] for m in arm.mimic_joints] == [("r_gripper_l_finger_tip_joint", "r_gripper_l_finger_joint")]
    tree = arm.urdf_tree
    mimic = tree.joint("r_gripper_l_finger_tip_joint").mimic
    assert arm.mimic_joints[0][2:] == (mimic.multiplier, mimic.offset)
    # IK keeps the relation by construction: the arm's joints exclude the mimic joint
    q_true = random_configurations(arm, 4, seed=5, margin=0.2)
    position, _ = arm.forward_kinematics(q_true)
    serial = arm.kinematics()
    chain = serial.chain_positions(q_true)
    master = serial.chain_joint_names.index("r_gripper_l_finger_joint")
    tip = serial.chain_joint_names.index("r_gripper_l_finger_tip_joint")
    torch.testing.assert_close(chain[:, tip], mimic.multiplier * chain[:, master] + mimic.offset, atol=0, rtol=0)
    assert position.shape == (4, 3)


def test_a_chain_through_a_mimic_joint_whose_master_is_beside_it_is_refused_by_name():
    """The PR2's ``r_gripper_l_finger_tip_frame`` hangs below the *right* finger, whose joints mimic
    the left finger joint, which is not in that chain: no arm joint could drive them."""
    source = ARMS["pr2-right"][0]
    with pytest.raises(ValueError, match=r"joint 'r_gripper_r_finger_joint' .* mimics 'r_gripper_l_finger_joint', "
                                         r"which is not in the chain"):
        tp.robots.Arm.from_urdf(source(), "r_gripper_l_finger_tip_frame")


def test_pytorch_kinematics_chain_is_still_available():
    """``Arm.chain`` (a pytorch-kinematics chain for code that wants one) builds for a file its
    own parser refuses (the xArm 6's transmission), from the validated tree."""
    arm = make("ufactory-xarm6")
    chain = arm.chain()
    assert list(chain.get_joint_parameter_names()) == arm.joint_names


def _table() -> None:
    """Print the largest FK differences per chain (ours and pytorch-kinematics' against the oracle)
    over 64 random in-limit configurations: ``python tests/robots/test_urdf_arms.py``."""
    print("| chain | J | ours: position m / rotation | pytorch-kinematics: position m / rotation |")
    print("|---|---|---|---|")
    for name in ARMS:
        try:
            arm = make(name)
        except pytest.skip.Exception as skipped:
            print(f"| {name} | skipped: {skipped} | | |")
            continue
        q = random_configurations(arm, 64, seed=1, margin=0.0)
        position, rotation, _ = fk_differences(arm, q)
        m = arm.chain(torch.float64, "cpu").forward_kinematics(arm.kinematics().chain_positions(q)).get_matrix().numpy()
        pk_position = pk_rotation = 0.0
        for row in range(q.shape[0]):
            R_o, p_o = oracle_fk(arm.urdf_path, arm.base_link, arm.end_link, dict(zip(arm.joint_names, q[row].tolist())))
            pk_position = max(pk_position, float(np.abs(m[row, :3, 3] - p_o).max()))
            pk_rotation = max(pk_rotation, float(np.abs(m[row, :3, :3] - R_o).max()))
        print(f"| {name} | {arm.n_joints} | {position:.1e} / {rotation:.1e} | {pk_position:.1e} / {pk_rotation:.1e} |")


if __name__ == "__main__":
    _table()
