"""The one IK core (torchpwlfd.robots.ik): the active-set DLS step, the null-space pull, the
warm-started track used by the online loop, velocity reports for 6- and 7-joint arms."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest
import torch

import torchpwlfd as tp
from torchpwlfd.robots import ik

pytestmark = pytest.mark.usefixtures("one_torch_thread")

ADAM_URDF = Path(__file__).resolve().parents[2].parent / "shared" / "robots" / "adam" / "robotDummy.urdf"
BENT = (0.3, 0.7, -0.2, -1.2, 0.4, 0.9, 0.1)  # an iiwa configuration away from singularities and limits


@pytest.fixture(scope="module")
def iiwa():
    return tp.robots.IIWA()


def residual(arm, q, target_p, target_q):
    e, J = arm.pose_error(q, target_p, target_q)
    return e, J


def test_step_at_a_limit_moves_the_other_joints_and_stays_inside(iiwa):
    q = torch.tensor([BENT], dtype=torch.float64)
    q[0, 0] = iiwa.joint_upper[0]
    # a target reached by turning joint 0 further than its limit allows
    beyond = q.clone()
    beyond[0, 0] += 0.2
    target_p, target_q = iiwa.forward_kinematics(beyond)
    step = iiwa.ik_step(q, null_space_gain=0.0)
    e, J = residual(iiwa, q, target_p, target_q)
    moved = ik.dls_step(q, e, J, step)
    assert bool(iiwa.within_limits(moved).all())
    assert float(moved[0, 0]) == float(iiwa.joint_upper[0])  # the blocked joint stays at its limit
    e_after, _ = residual(iiwa, moved, target_p, target_q)
    assert float(e_after.norm()) < float(e.norm())  # the others took over
    assert float((moved[0, 1:] - q[0, 1:]).abs().max()) > 1e-3


def test_null_space_pull_does_not_move_the_tool_to_first_order(iiwa):
    q = torch.tensor([BENT], dtype=torch.float64)
    target_p, target_q = iiwa.forward_kinematics(q + 0.05)
    e, J = residual(iiwa, q, target_p, target_q)
    exact = dataclasses.replace(iiwa.ik_step(q), damping=1e-12, lm_damping=0.0, null_space_gain=0.0, max_step=10.0)
    pulled = dataclasses.replace(exact, null_space_gain=0.5)
    difference = ik.dls_step(q, e, J, pulled) - ik.dls_step(q, e, J, exact)
    # J (I - J^T (J J^T + mu)^-1 J) v = mu (J J^T + mu)^-1 J v: with mu = 1e-12 and the smallest
    # singular value of J here above 0.05, at most 1e-12 / 0.05^2 x |J v| ~ 1e-9 |v|
    assert float((J[0] @ difference[0]).norm()) < 1e-8 * float(difference.norm())
    assert float(difference.norm()) > 1e-3  # the pull does move the joints ...
    rest = iiwa.rest_posture
    assert float(((rest - q[0]) * difference[0]).sum()) > 0  # ... toward the rest posture


def test_null_space_pull_keeps_a_redundant_trajectory_nearer_its_rest_posture():
    panda = tp.robots.panda()
    generator = torch.Generator().manual_seed(4)
    s = torch.linspace(0, 1, 60, dtype=torch.float64).reshape(1, -1, 1)
    start = panda.rest_posture + 0.6 * (torch.rand(2, 1, 7, generator=generator, dtype=torch.float64) - 0.5)
    q_path = panda.clamp(start + 0.2 * torch.sin(2 * math.pi * s))
    position, quaternion = panda.forward_kinematics(q_path)
    q0 = panda.clamp(q_path[:, 0] + 0.3)  # start the self-motion away from the path's posture
    free = panda.inverse_kinematics(position, quaternion, q0=q0, null_space_gain=0.0)
    pulled = panda.inverse_kinematics(position, quaternion, q0=q0, null_space_gain=0.05)
    assert free.all_reachable and pulled.all_reachable
    distance = lambda r: float((r.q - panda.rest_posture).norm(dim=-1).mean())  # noqa: E731
    assert distance(pulled) < distance(free)
    assert float(pulled.max_joint_step.max()) < 0.2  # drifting, not jumping


def test_track_keeps_a_solved_horizon_and_converges_from_a_warm_start(iiwa):
    generator = torch.Generator().manual_seed(7)
    q_true = torch.tensor(BENT, dtype=torch.float64) + 0.3 * torch.rand(12, 7, generator=generator, dtype=torch.float64)
    position, quaternion = iiwa.forward_kinematics(q_true)
    same, p_err, r_err = iiwa.track(q_true, position, quaternion)
    assert torch.equal(same, q_true)  # already within 0.1x the tolerances: not moved at all
    assert float(p_err.max()) < 1e-9
    start = q_true + 0.02 * torch.randn(12, 7, generator=generator, dtype=torch.float64)
    q, p_err, r_err = iiwa.track(start, position, quaternion, iterations=4)
    assert float(p_err.max()) <= 1e-4 and float(r_err.max()) <= 1e-3  # 0.1x the default tolerances
    reached, _ = iiwa.forward_kinematics(q)
    # the reported error is the same FK norm, computed in another batch layout: ~16 eps of 1 m
    # (c x n x eps x scale: a 3-term norm of differences of metre-scale positions, cond 1). FK
    # runs in float64 whatever the dtype, so validated by perturbation (measured): q moved by 1
    # or 4 ulps changes this difference by 0.9 and 1.8 eps, inside 16 eps. An error reported for
    # the wrong step or the wrong target is >= 1e-6 m off.
    torch.testing.assert_close((reached - position).norm(dim=-1), p_err, atol=16 * torch.finfo(torch.float64).eps, rtol=0)
    with pytest.raises(ValueError, match="track: q"):
        iiwa.track(start, position[:3], quaternion)


def test_online_loop_tracks_with_the_arms_core(iiwa, monkeypatch):
    from torchpwlfd.online import OnlineAdaptationLoop

    calls = []
    track = iiwa.track

    def spy(*args, **kwargs):
        calls.append(kwargs)
        return track(*args, **kwargs)

    monkeypatch.setattr(iiwa, "track", spy)
    demo = tp.data.load_pose_csv(tp.sim.DEFAULT_DEMONSTRATION_CSV)
    primitive = tp.PoseMovementPrimitive().fit([demo])
    via_t = torch.tensor([2.0], dtype=torch.float64)
    loop = OnlineAdaptationLoop(primitive, iiwa, via_t, ik_iterations=3)
    p, q = primitive.predict(via_t)
    observed = tp.PoseViaPoints(t=via_t, position=p, quaternion=q)
    loop.step(0.0, observed)
    first = loop.step(1 / 30, observed)
    assert first.report.ik_ok
    assert calls and calls[-1]["iterations"] == 3 and calls[-1]["position_tolerance"] == loop.position_tolerance


@pytest.mark.parametrize("name", ["panda", "adam"])
def test_velocity_report_for_six_and_seven_joints(name):
    if name == "adam":
        if not ADAM_URDF.is_file():
            pytest.skip(f"the ADAM model is not at {ADAM_URDF}")
        arm = tp.robots.adam("right", ADAM_URDF)
        start = torch.tensor([0.0, -1.2, 1.5, -1.0, -1.5, 0.0], dtype=torch.float64)
    else:
        arm = tp.robots.panda()
        start = arm.rest_posture
    times = torch.linspace(0, 1, 30, dtype=torch.float64)
    q_path = arm.clamp(start + 0.3 * torch.sin(math.pi * times).unsqueeze(-1))
    position, quaternion = arm.forward_kinematics(q_path)
    result = arm.inverse_kinematics(position, quaternion, q0=start, times=times)
    assert result.joint_velocity.shape == (29, arm.n_joints)
    assert result.velocity_ok and result.ok
    fast = arm.inverse_kinematics(position, quaternion, q0=start, times=times * 1e-3)
    assert fast.velocity_ok is False and bool(fast.velocity_violations.any())
    if arm.n_joints == 6:
        # no null space: the pull changes nothing
        unpulled = arm.inverse_kinematics(position, quaternion, q0=start, null_space_gain=0.0)
        torch.testing.assert_close(unpulled.q, result.q, atol=0, rtol=0)  # J = 6: ik.solve skips the pull, the same operations on the same data


def test_inference_follows_the_inputs_device_under_a_meta_default():
    panda = tp.robots.panda()
    q = panda.rest_posture.expand(3, 7).clone()
    torch.set_default_device("meta")
    try:
        position, quaternion = panda.forward_kinematics(q)
        result = panda.inverse_kinematics(position.unsqueeze(1), quaternion.unsqueeze(1))
        tracked, _, _ = panda.track(q, position, quaternion)
    finally:
        torch.set_default_device("cpu")
    assert position.device.type == result.q.device.type == tracked.device.type == "cpu"
    assert result.all_reachable


def test_solve_block_by_block_equals_one_batch_and_the_loop(iiwa, monkeypatch):
    """Problems are independent: blocks of any size, one batch and one-by-one give the same joints
    (some problems converge early, some stall at an unreachable target, some at a limit)."""
    generator = torch.Generator().manual_seed(3)
    n = 23
    q_goal = iiwa.clamp(torch.tensor(BENT, dtype=torch.float64) + 0.8 * (torch.rand(n, 7, generator=generator, dtype=torch.float64) - 0.5))
    target_p, target_q = iiwa.forward_kinematics(q_goal)
    target_p[::5] += torch.tensor([2.0, 0.0, 0.0], dtype=torch.float64)  # out of reach: these stall
    start = iiwa.clamp(q_goal + 0.3 * (torch.rand(n, 7, generator=generator, dtype=torch.float64) - 0.5))
    step = iiwa.ik_step(start)
    whole = ik.solve(iiwa, start, target_p, target_q, step, 30, (1e-9, 1e-8))
    monkeypatch.setattr(ik, "SOLVE_BLOCK", 4)
    blocks = ik.solve(iiwa, start, target_p, target_q, step, 30, (1e-9, 1e-8))
    single = [ik.solve(iiwa, start[i:i + 1], target_p[i:i + 1], target_q[i:i + 1], step, 30, (1e-9, 1e-8)) for i in range(n)]
    # the same arithmetic per problem; batched small solves may round differently: 1e3 eps on O(1) joints
    # (c x eps x cond x scale: 30 damped 7 x 7 solves, cond < 1e2 away from the reach). FK runs
    # in float64 whatever the dtype, so validated by perturbation (measured): start and targets
    # moved by 1 or 4 ulps move the joints by 4 and 12 eps at most (stalled ones: 3 eps), inside
    # 1e3 eps. A problem mixed up with its neighbour in a block is >= 1e-3 rad off.
    tolerance = 1e3 * torch.finfo(torch.float64).eps
    torch.testing.assert_close(blocks[0], whole[0], atol=tolerance, rtol=0)
    torch.testing.assert_close(torch.cat([s[0] for s in single]), whole[0], atol=tolerance, rtol=0)
    torch.testing.assert_close(blocks[1], whole[1], atol=tolerance, rtol=0)
