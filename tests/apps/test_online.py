"""The real-time loop: rejection of bad observations, continuity, IK safety, and a camera-in-the-loop run."""

from __future__ import annotations

import math
from dataclasses import dataclass

import pytest
import torch

import torchpwlfd as tp
from torchpwlfd.online import OnlineAdaptationLoop, interpolate_joints
from torchpwlfd.orientation import quaternion_exp, quaternion_multiply

DURATION = 3.0
TOOL_DOWN = torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=torch.float64)


def reach_demonstration(arc_height: float = 0.05) -> tp.PoseDemonstration:
    """A minimum-jerk reach in front of the iiwa, tool pointing down and turning 30 degrees, the
    tool rising ``arc_height`` (m) above the straight line half-way."""
    t = torch.linspace(0.0, DURATION, 121, dtype=torch.float64)
    s = t / DURATION
    profile = (10 * s**3 - 15 * s**4 + 6 * s**5).unsqueeze(-1)
    start = torch.tensor([0.55, -0.2, 0.45], dtype=torch.float64)
    end = torch.tensor([0.5, 0.3, 0.38], dtype=torch.float64)
    position = start + profile * (end - start)
    position[:, 2] += arc_height * torch.sin(math.pi * s)
    yaw = torch.zeros(121, 3, dtype=torch.float64)
    yaw[:, 2] = math.radians(30) * profile[:, 0]
    quaternion = quaternion_multiply(quaternion_exp(yaw), TOOL_DOWN.expand(121, 4))
    return tp.PoseDemonstration(t, position, quaternion)


@pytest.fixture(scope="module")
def primitive():
    return tp.PoseMovementPrimitive().fit([reach_demonstration()])


@pytest.fixture(scope="module")
def robot():
    pytest.importorskip("pybullet_data")
    return tp.robots.IIWA()


VIA_TIMES = torch.tensor([1.2, 2.1], dtype=torch.float64)


@dataclass
class Observation:
    position: torch.Tensor
    quaternion: torch.Tensor
    mask: torch.Tensor | None = None


def nominal_vias(primitive, shift=(0.03, -0.02, -0.02)):
    p, q = primitive.predict(VIA_TIMES)
    return p + torch.tensor(shift, dtype=torch.float64), q


def make_loop(primitive, robot, **kwargs) -> OnlineAdaptationLoop:
    return OnlineAdaptationLoop(primitive, robot, VIA_TIMES, **kwargs)


def planned_position_at(tick, t: float) -> torch.Tensor:
    index = int(torch.nonzero((tick.horizon_t - t).abs() < 1e-9)[0])
    return tick.horizon_position[index]


def within_limits(robot, q: torch.Tensor) -> bool:
    return bool(((q >= robot.joint_lower) & (q <= robot.joint_upper)).all())


def test_plan_meets_observed_vias_and_dropped_detections_keep_the_last_value(primitive, robot):
    loop = make_loop(primitive, robot)
    p, q = nominal_vias(primitive)
    first = loop.step(0.0, Observation(p, q))
    assert first.report.has("cold_start") and first.report.ik_ok
    for i, t_v in enumerate(VIA_TIMES.tolist()):
        assert torch.allclose(planned_position_at(first, t_v), p[i], atol=1e-6)
    dropped = loop.step(1 / 30, Observation(p, q, mask=torch.tensor([False, True])))
    assert dropped.report.has("missing")
    assert [e.via_index for e in dropped.report.events if e.kind == "missing"] == [0]
    assert torch.allclose(loop.via_position[0], p[0])
    assert torch.allclose(planned_position_at(dropped, 1.2), p[0], atol=1e-6)
    nothing = loop.step(2 / 30, None)
    assert torch.allclose(planned_position_at(nothing, 1.2), p[0], atol=1e-6)
    assert torch.allclose(planned_position_at(nothing, 2.1), p[1], atol=1e-6)
    assert bool(nothing.report.via_mask.all())


def test_a_marker_jumping_across_the_workspace_is_rejected_and_flagged(primitive, robot):
    loop = make_loop(primitive, robot, confirm_ticks=3)
    p, q = nominal_vias(primitive)
    loop.step(0.0, Observation(p, q))
    jumped = p.clone()
    jumped[1] += torch.tensor([0.0, 0.6, 0.0], dtype=torch.float64)
    ticks = [loop.step(k / 30, Observation(jumped, q)) for k in (1, 2)]
    for tick in ticks:
        assert [(e.kind, e.via_index) for e in tick.report.events] == [("jump_rejected", 1)]
        assert torch.allclose(planned_position_at(tick, 2.1), p[1], atol=1e-6)
    assert torch.equal(loop.via_position[1], p[1])  # the stored observation, untouched: no arithmetic
    # it stays at its new place: accepted on the third consistent tick
    third = loop.step(3 / 30, Observation(jumped, q))
    assert third.report.has("jump_accepted")
    assert torch.equal(loop.via_position[1], jumped[1])  # the observation stored as given

    never = make_loop(primitive, robot, confirm_ticks=None)
    never.step(0.0, Observation(p, q))
    for k in range(1, 6):
        assert never.step(k / 30, Observation(jumped, q)).report.has("jump_rejected")
    assert torch.equal(never.via_position[1], p[1])  # the stored observation, untouched


class SpyPrimitive:
    """The primitive, recording every via-point set it is adapted to."""

    def __init__(self, primitive):
        self.primitive, self.seen = primitive, []
        self.time_range = primitive.gp.time_range

    def predict(self, t):
        return self.primitive.predict(t)

    def adapt(self, vias):
        self.seen.append(vias)
        return self.primitive.adapt(vias)


def test_nan_poses_are_never_used(primitive, robot):
    spy = SpyPrimitive(primitive)
    loop = make_loop(spy, robot)
    p, q = nominal_vias(primitive)
    loop.step(0.0, Observation(p, q))
    bad_p, bad_q = p.clone(), q.clone()
    bad_p[0, 1] = float("nan")
    bad_q[1, 3] = float("nan")
    tick = loop.step(1 / 30, Observation(bad_p, bad_q))
    assert sorted(e.via_index for e in tick.report.events if e.kind == "nan_observation") == [0, 1]
    assert torch.equal(loop.via_position, p)  # the stored observations, untouched
    pushed = loop.step(
        2 / 30, None, current_pose=(torch.tensor([float("nan"), 0.0, 0.4]), TOOL_DOWN),
        current_joints=torch.full((7,), float("nan")),
    )
    assert sum(e.kind == "nan_observation" for e in pushed.report.events) == 2
    for vias in spy.seen:
        assert bool(torch.isfinite(vias.position).all()) and bool(torch.isfinite(vias.quaternion).all())
    assert bool(torch.isfinite(pushed.q_next).all()) and bool(torch.isfinite(pushed.horizon_q).all())


def test_unreachable_via_keeps_the_last_safe_targets_inside_the_limits(primitive, robot):
    loop = make_loop(primitive, robot)
    first = loop.step(0.0, None)  # a safe plan: the learned motion
    assert first.report.ik_ok
    p, q = nominal_vias(primitive)
    far = p.clone()
    far[1] = torch.tensor([1.6, 0.0, 0.4], dtype=torch.float64)  # beyond the arm's reach
    tick = loop.step(1 / 30, Observation(far, q), current_joints=first.q_next)  # first sighting: accepted
    assert tick.report.has("ik_failed") and not tick.report.ik_ok
    assert torch.equal(tick.horizon_q, first.horizon_q)  # still executing the first plan
    expected = interpolate_joints(first.horizon_t, first.horizon_q, torch.tensor(tick.t_next))
    assert torch.allclose(tick.q_next, expected)
    assert within_limits(robot, tick.q_next) and within_limits(robot, tick.horizon_q)
    later = loop.step(2 / 30, None, current_joints=tick.q_next)
    assert later.report.has("ik_failed") and within_limits(robot, later.q_next)
    assert torch.equal(later.horizon_q, first.horizon_q)  # the kept plan itself


def test_push_reanchors_and_ticks_stay_continuous(primitive, robot):
    loop = make_loop(primitive, robot)
    p, q = nominal_vias(primitive)
    ticks = [loop.step(0.0, Observation(p, q))]
    for k in range(1, 6):
        ticks.append(loop.step(k / 30, None, current_joints=ticks[-1].q_next))
    steps = torch.stack([b.q_next - a.q_next for a, b in zip(ticks, ticks[1:])]).abs().max()
    assert float(steps) < 0.05  # rad per tick: no re-plan jump
    t_push = 6 / 30
    planned, planned_q = robot.forward_kinematics(ticks[-1].q_next)
    measured = planned + torch.tensor([0.0, 0.03, 0.0], dtype=torch.float64)
    pushed = loop.step(t_push, None, current_pose=(measured, planned_q), current_joints=ticks[-1].q_next)
    assert pushed.report.has("pushed") and pushed.report.ik_ok
    assert float(pushed.horizon_t[0]) == pytest.approx(t_push)
    assert torch.allclose(pushed.horizon_position[0], measured, atol=1e-6)
    reached, _ = robot.forward_kinematics(pushed.horizon_q[0])
    assert float((reached - measured).norm()) < 2e-3
    # the vias ahead are still met after the push
    assert torch.allclose(planned_position_at(pushed, 1.2), p[0], atol=1e-6)
    assert within_limits(robot, pushed.horizon_q)


def test_report_and_end_of_motion(primitive, robot):
    loop = make_loop(primitive, robot)
    p, q = nominal_vias(primitive)
    tick = loop.step(0.5, Observation(p, q))
    report = tick.report
    assert report.t == 0.5 and tick.t_next == pytest.approx(0.5 + 1 / 30)  # the given time, stored
    assert min(report.adaptation_s, report.ik_s) > 0 and report.detection_s == 0.0  # no image: the constant 0
    assert report.total_s >= report.adaptation_s + report.ik_s
    done = loop.step(DURATION + 0.1, Observation(p, q))
    assert done.report.has("finished")
    assert torch.equal(done.q_next, tick.horizon_q[-1])  # held: a copy of the last plan point
    with pytest.raises(ValueError, match="via_points"):
        loop.step(0.6, Observation(p[:1], q[:1]))
    with pytest.raises(ValueError, match="max_position_jump"):
        make_loop(primitive, robot, max_position_jump=0.0)
    with pytest.raises(ValueError, match="image"):
        loop.step(0.6, image=torch.zeros(4, 4, dtype=torch.uint8))


def test_interpolate_joints_closed_form():
    knots_t = torch.tensor([0.0, 1.0, 3.0], dtype=torch.float64)
    knots_q = torch.tensor([[0.0, 1.0], [1.0, 3.0], [5.0, 3.0]], dtype=torch.float64)
    t = torch.tensor([-1.0, 0.25, 2.0, 4.0], dtype=torch.float64)
    expected = torch.tensor([[0.0, 1.0], [0.25, 1.5], [3.0, 3.0], [5.0, 3.0]], dtype=torch.float64)
    assert torch.allclose(interpolate_joints(knots_t, knots_q, t), expected)


@pytest.mark.slow
def test_camera_in_the_loop_passes_the_final_marker_poses_in_pybullet():
    pytest.importorskip("cv2")
    pytest.importorskip("pybullet")
    from torchpwlfd.benchmarks.online import run_online_benchmark

    result = run_online_benchmark(demonstration=reach_demonstration(), n_markers=2, seed=1)
    assert result["jump_rejections"] >= 1  # the two-frame glitch
    assert result["events"].get("missing", 0) >= 1  # the hidden marker
    assert result["ik_failures"] == 0 and result["targets_within_limits"]
    assert result["replay"]["joint_limit_violations"] == 0
    assert len(result["replay"]["via_position_error_m"]) == 2
    assert max(result["replay"]["via_position_error_m"]) <= 0.01
    assert result["passes_final_markers_within_1cm"]


def test_online_benchmarks_skip_adam_without_its_model_with_a_note():
    from torchpwlfd.benchmarks.online import run_online_benchmarks

    result = run_online_benchmarks(robots=["adam"], adam_urdf_path="/nonexistent/robotDummy.urdf")
    assert "robotDummy.urdf" in result["robots"]["adam"]["skipped"]
    assert "tick_ms" not in result  # no iiwa run: nothing at the top level
    with pytest.raises(ValueError, match="unknown robot"):
        run_online_benchmarks(robots=["ur5"])


@pytest.mark.slow
def test_online_benchmarks_run_the_panda_in_its_reach():
    pytest.importorskip("cv2")
    pytest.importorskip("pybullet")
    from torchpwlfd.benchmarks.online import run_online_benchmarks

    result = run_online_benchmarks(robots=["panda"], quick=True, replay=False)
    panda = result["robots"]["panda"]
    assert panda["robot"] == "panda" and set(panda["tick_ms"]) == {"p50", "p90", "p99", "max"}
    assert panda["ik_failures"] == 0 and panda["targets_within_limits"]


def test_the_anchor_read_from_the_ik_residual_is_the_plans_forward_kinematics(primitive, robot):
    """Each tick starts at a knot of the last plan; its pose there comes from the IK core's final
    residual instead of another FK pass, and must be that FK (a step off the knot falls back to FK)."""
    from torchpwlfd.orientation import geodesic_distance

    loop = OnlineAdaptationLoop(primitive, robot, VIA_TIMES)
    p, q = nominal_vias(primitive)
    checked = 0
    for k in range(12):
        t = k / 30
        if loop._safe is not None and loop._safe.residual is not None:
            for at in (t, t + 0.25 / 30):  # the knot, and between knots
                position, quaternion = loop._planned_pose(at)
                joints = interpolate_joints(loop._safe.t, loop._safe.q, torch.tensor([at], dtype=torch.float64))
                # rounding of p* - e and exp(e)^-1 q* against a 7-joint FK, all of order 1 m / 1 rad
                # (c x n x eps x scale, c n = 100, scale 1). The loop is float64 only, so validated
                # by perturbation: the joints moved by 4 ulps stay inside the same bound
                tolerance = 100 * torch.finfo(torch.float64).eps
                moved = joints * (1 + 4 * torch.finfo(torch.float64).eps * torch.tensor([1.0, -1.0] * 3 + [1.0], dtype=torch.float64))
                for fk_p, fk_q in (robot.forward_kinematics(joints), robot.forward_kinematics(moved)):
                    assert float((position - fk_p[0]).norm()) <= tolerance
                    assert float(geodesic_distance(quaternion, fk_q[0])) <= 10 * tolerance
            checked += 1
        loop.step(t, Observation(p + 0.01 * math.sin(k / 3), q))
    assert checked >= 10
