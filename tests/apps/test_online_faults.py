"""Faults in the real-time loop: dropped detections, late and out-of-order ticks, markers jumping
across the workspace, IK faults mid-trajectory and unreachable via-poses.

In every case the loop keeps running, flags what happened in the tick's report, and every joint
target it hands out is finite and inside the joint limits.
"""

from __future__ import annotations

import math

import pytest
import torch

from conftest import rounding_tol
from torchpwlfd.online import OnlineAdaptationLoop, interpolate_joints
from torchpwlfd.orientation import geodesic_distance, quaternion_exp, quaternion_multiply

# the demonstration and the fixtures are the ones of the loop's own tests
from .test_online import DURATION, VIA_TIMES, Observation, nominal_vias, primitive, robot  # noqa: F401,E402

PERIOD = 1 / 30


def planned_position_at(tick, t: float) -> torch.Tensor:
    index = int(torch.nonzero((tick.horizon_t - t).abs() < 1e-9)[0])
    return tick.horizon_position[index]


def assert_safe(robot, tick) -> None:
    """Finite joint targets inside the limits, for the next target and the whole executed plan."""
    for q in (tick.q_next, tick.horizon_q):
        assert bool(torch.isfinite(q).all())
        assert bool(((q >= robot.joint_lower) & (q <= robot.joint_upper)).all())


def kinds(tick) -> list[str]:
    return [event.kind for event in tick.report.events]


# ------------------------------------------------------------------ dropped detections
def test_every_marker_dropped_for_many_ticks_keeps_the_last_values(primitive, robot):
    loop = OnlineAdaptationLoop(primitive, robot, VIA_TIMES)
    p, q = nominal_vias(primitive)
    first = loop.step(0.0, Observation(p, q))
    assert_safe(robot, first)
    nan_p, nan_q = torch.full_like(p, float("nan")), torch.full_like(q, float("nan"))
    previous = first
    for k in range(1, 11):
        # alternate the two ways a detection goes missing: NaN rows and a False mask
        obs = Observation(nan_p, nan_q) if k % 2 else Observation(p + 1.0, q, mask=torch.tensor([False, False]))
        tick = loop.step(k * PERIOD, obs, current_joints=previous.q_next)
        assert [(e.kind, e.via_index) for e in tick.report.events] == [("missing", 0), ("missing", 1)]
        assert tick.report.ik_ok and bool(tick.report.via_mask.all())
        assert torch.equal(loop.via_position, p)  # the last accepted values, untouched
        for i, t_v in enumerate(VIA_TIMES.tolist()):
            assert float((planned_position_at(tick, t_v) - p[i]).norm()) < 1e-6
        assert_safe(robot, tick)
        assert float((tick.q_next - previous.q_next).abs().max()) < 0.05  # rad per tick: smooth
        previous = tick


def test_markers_never_seen_leave_the_learned_motion(primitive, robot):
    loop = OnlineAdaptationLoop(primitive, robot, VIA_TIMES)
    nan_p = torch.full((2, 3), float("nan"), dtype=torch.float64)
    nan_q = torch.full((2, 4), float("nan"), dtype=torch.float64)
    tick = loop.step(0.0, Observation(nan_p, nan_q))
    assert kinds(tick) == ["missing", "missing", "cold_start"]
    assert not bool(tick.report.via_mask.any()) and tick.report.ik_ok
    learned, _ = primitive.predict(tick.horizon_t)
    assert float((tick.horizon_position - learned).norm(dim=-1).max()) < 1e-9
    assert_safe(robot, tick)


# ------------------------------------------------------------------ late, repeated, out-of-order ticks
def test_late_repeated_and_out_of_order_ticks(primitive, robot):
    loop = OnlineAdaptationLoop(primitive, robot, VIA_TIMES)
    p, q = nominal_vias(primitive)
    ticks = [loop.step(0.0, Observation(p, q))]
    # a 1.5 s stall (45 periods, past the first via time), the same time twice, a tick from the past,
    # a tick before the start, then on to and past the end
    times = [1.5, 1.5, 1.5 + PERIOD, 1.0, -0.5, 2.5, DURATION - 1e-3, DURATION, DURATION + 10.0]
    for t in times:
        before = ticks[-1]
        tick = loop.step(t, None, current_joints=before.q_next)
        assert_safe(robot, tick)
        t_now = min(max(t, 0.0), DURATION)
        if tick.report.ik_ok and not tick.report.has("finished"):
            # the re-plan starts where the executed plan was: no jump in the commanded pose
            planned = interpolate_joints(before.horizon_t, before.horizon_q, torch.tensor([t_now], dtype=torch.float64))
            start = robot.forward_kinematics(planned)[0][0]
            assert float((tick.horizon_position[0] - start).norm()) < 2e-3
            assert float(tick.horizon_t[0]) == pytest.approx(t_now)
        ticks.append(tick)
    late = ticks[1]
    assert late.report.ik_ok and late.t_next == pytest.approx(1.5 + PERIOD)
    # the via at 1.2 s has passed; the one at 2.1 s is still met
    assert float((planned_position_at(late, 2.1) - p[1]).norm()) < 1e-6
    # a repeated tick re-plans from the same state: the same targets to well within the IK
    # tolerance (no bit-for-bit claim: the two ticks' solves need not round alike)
    assert float((ticks[2].q_next - ticks[1].q_next).abs().max()) < 1e-6
    assert ticks[-2].report.has("finished") and ticks[-1].report.has("finished")
    assert torch.equal(ticks[-1].q_next, ticks[-1].horizon_q[-1])  # held: a copy of the last plan point
    assert sum(t.report.has("cold_start") for t in ticks) == 1


# ------------------------------------------------------------------ a marker jumping across the workspace
def test_a_marker_teleporting_out_of_reach_and_back(primitive, robot):
    loop = OnlineAdaptationLoop(primitive, robot, VIA_TIMES, confirm_ticks=4)
    p, q = nominal_vias(primitive)
    first = loop.step(0.0, Observation(p, q))
    # what the first tick stored: the position as given, the quaternion normalised (q / |q|, which
    # moves a unit-to-rounding q by up to c n eps |q|, n = 4 terms of the norm: rounding_tol). Not
    # bit for bit: |q| rounds differently on another CPU. Validated in float32 by the same
    # normalisation (test_quaternion_normalisation_bound).
    stored_p, stored_q = loop.via_position.clone(), loop.via_quaternion.clone()
    assert torch.equal(stored_p, p)  # copied, no arithmetic: the same bits
    assert float((stored_q - q).abs().max()) <= rounding_tol(q, n=4)
    far = p.clone()
    far[1] = torch.tensor([-1.5, 1.5, 1.5], dtype=torch.float64)  # 2.4 m away, beyond the arm's reach
    flipped = q.clone()
    flipped[0] = quaternion_multiply(quaternion_exp(torch.tensor([math.pi, 0.0, 0.0], dtype=torch.float64)), q[0])
    previous = first
    rejected = []
    for k in range(1, 4):  # three ticks at the new place: rejected each time, plan unchanged
        tick = loop.step(k * PERIOD, Observation(far, flipped), current_joints=previous.q_next)
        rejected.append(sorted(e.via_index for e in tick.report.events if e.kind == "jump_rejected"))
        assert tick.report.ik_ok and not tick.report.has("jump_accepted")
        assert float((planned_position_at(tick, 2.1) - p[1]).norm()) < 1e-6
        assert_safe(robot, tick)
        previous = tick
    assert rejected == [[0, 1]] * 3  # via 0 turned by pi, via 1 moved 2.4 m
    # rejected ticks write nothing: the tensors are still those the first tick stored
    assert torch.equal(loop.via_position, stored_p) and torch.equal(loop.via_quaternion, stored_q)  # no op ran on them
    # the fourth consistent tick confirms the jump: via 1 is now out of reach
    tick = loop.step(4 * PERIOD, Observation(far, flipped), current_joints=previous.q_next)
    assert tick.report.has("jump_accepted") and tick.report.has("ik_failed") and not tick.report.ik_ok
    assert torch.equal(tick.horizon_q, previous.horizon_q)  # the last safe plan is kept
    expected = interpolate_joints(previous.horizon_t, previous.horizon_q, torch.tensor(tick.t_next))
    assert torch.allclose(tick.q_next, expected)
    assert_safe(robot, tick)
    # it comes back: a jump again, rejected, then accepted; the loop recovers a reachable plan
    back = [tick]
    for k in range(12):
        back.append(loop.step((5 + k) * PERIOD, Observation(p, q), current_joints=back[-1].q_next))
        assert_safe(robot, back[-1])
    back = back[1:]
    assert back[0].report.has("jump_rejected") and back[3].report.has("jump_accepted")
    recovered = [k for k, b in enumerate(back) if b.report.ik_ok]
    assert recovered and recovered[0] <= 8, f"recovered at tick {recovered[:1]} after the return"
    assert all(b.report.ik_ok for b in back[recovered[0]:])
    assert float((planned_position_at(back[-1], 2.1) - p[1]).norm()) < 1e-6
    assert float(geodesic_distance(loop.via_quaternion[0], q[0])) < 1e-9


def test_quaternion_normalisation_bound():
    """The bound the loop's stored quaternion is checked to above, where rounding shows: the same
    normalisation of near-unit quaternions in float32 stays inside c n eps |q| at float32's eps."""
    g = torch.Generator().manual_seed(5)
    q = torch.randn(1000, 4, generator=g, dtype=torch.float64)
    q32 = (q / q.norm(dim=-1, keepdim=True)).float()  # unit to float32 rounding, as the predicted ones are
    moved = (q32 / q32.norm(dim=-1, keepdim=True) - q32).abs().max()
    assert 0 < float(moved) <= rounding_tol(q32, torch.float32, n=4)


# ------------------------------------------------------------------ IK faults mid-trajectory
def _run_until(loop, robot, t0: float, n: int, p, q, previous):
    ticks = []
    for k in range(n):
        tick = loop.step(t0 + k * PERIOD, Observation(p, q), current_joints=previous.q_next)
        assert_safe(robot, tick)
        ticks.append(tick)
        previous = tick
    return ticks


@pytest.mark.parametrize("fault", ["nan_jacobian", "raising_jacobian", "zero_jacobian", "nan_kinematics"])
def test_ik_fault_mid_trajectory_keeps_the_safe_plan_and_recovers(primitive, robot, monkeypatch, fault):
    loop = OnlineAdaptationLoop(primitive, robot, VIA_TIMES)
    p, q = nominal_vias(primitive)
    ticks = [loop.step(0.0, Observation(p, q))]
    ticks += _run_until(loop, robot, PERIOD, 20, p, q, ticks[-1])  # well into the motion
    assert all(t.report.ik_ok for t in ticks)
    safe = ticks[-1]
    moved = p + torch.tensor([0.0, 0.02, 0.0], dtype=torch.float64)  # a re-plan is needed

    # Faults are injected into the arm's one kinematics pass (pose and Jacobian), which the IK core,
    # forward_kinematics and jacobian all go through.
    kinematics = robot.pose_and_jacobian

    def faulty_kinematics(qq, with_jacobian=True):
        R, pos, J = kinematics(qq, with_jacobian)
        if fault == "raising_jacobian" and J is not None:
            raise torch.linalg.LinAlgError("linalg.solve: the solver failed (singular)")
        if fault == "nan_jacobian" and J is not None:
            J = J * float("nan")
        if fault == "zero_jacobian" and J is not None:
            J = torch.zeros_like(J)
        if fault == "nan_kinematics":
            R, pos = R * float("nan"), pos * float("nan")
        return R, pos, J

    monkeypatch.setattr(robot, "pose_and_jacobian", faulty_kinematics)
    faulty = _run_until(loop, robot, 21 * PERIOD, 3, moved, q, safe)
    for tick in faulty:
        assert tick.report.has("ik_failed") and not tick.report.ik_ok
        assert torch.equal(tick.horizon_q, safe.horizon_q)  # still executing the last safe plan
        expected = interpolate_joints(safe.horizon_t, safe.horizon_q, torch.tensor(tick.t_next))
        assert torch.allclose(tick.q_next, expected)
    message = next(e.message for e in faulty[0].report.events if e.kind == "ik_failed")
    if fault in ("nan_jacobian", "raising_jacobian", "nan_kinematics"):
        assert "IK raised" in message or "non-finite" in message
    monkeypatch.undo()
    recovered = _run_until(loop, robot, 24 * PERIOD, 4, moved, q, faulty[-1])
    assert recovered[-1].report.ik_ok
    assert float((planned_position_at(recovered[-1], 2.1) - moved[1]).norm()) < 1e-6
    # the recovery does not jump: the targets move continuously from the safe plan's
    assert float((recovered[0].q_next - faulty[-1].q_next).abs().max()) < 0.1


def test_cold_start_ik_fault_is_flagged_and_retried(primitive, robot, monkeypatch):
    p, q = nominal_vias(primitive)
    inverse_kinematics = robot.inverse_kinematics

    def failing(*args, **kwargs):
        raise RuntimeError("IK solver crashed")

    # with measured joints: they are held
    loop = OnlineAdaptationLoop(primitive, robot, VIA_TIMES)
    monkeypatch.setattr(robot, "inverse_kinematics", failing)
    joints = 0.5 * (robot.joint_lower + robot.joint_upper) + 0.3
    held = loop.step(0.0, Observation(p, q), current_joints=joints)
    assert held.report.has("cold_start") and held.report.has("ik_failed")
    assert "IK raised RuntimeError" in next(e.message for e in held.report.events if e.kind == "ik_failed")
    assert torch.allclose(held.q_next, joints)
    assert_safe(robot, held)
    # without: an in-limit configuration, flagged; the next tick cold-starts again and succeeds
    loop = OnlineAdaptationLoop(primitive, robot, VIA_TIMES)
    blind = loop.step(0.0, Observation(p, q))
    assert blind.report.has("ik_failed") and not blind.report.ik_ok
    assert_safe(robot, blind)
    monkeypatch.setattr(robot, "inverse_kinematics", inverse_kinematics)
    retry = loop.step(PERIOD, Observation(p, q))
    assert retry.report.has("cold_start") and retry.report.ik_ok
    assert_safe(robot, retry)


def test_nan_plan_from_the_primitive_is_never_commanded(primitive, robot):
    class Faulty:
        """The primitive, but one adaptation returns NaN poses (a numerical fault upstream)."""

        def __init__(self):
            self.time_range, self.broken = primitive.gp.time_range, False

        def predict(self, t):
            return primitive.predict(t)

        def adapt(self, vias):
            adapted = primitive.adapt(vias)
            if not self.broken:
                return adapted
            return lambda t: tuple(x * float("nan") for x in adapted(t))

    faulty = Faulty()
    loop = OnlineAdaptationLoop(faulty, robot, VIA_TIMES)
    p, q = nominal_vias(primitive)
    safe = loop.step(0.0, Observation(p, q))
    faulty.broken = True
    tick = loop.step(PERIOD, Observation(p, q), current_joints=safe.q_next)
    assert tick.report.has("ik_failed") and not tick.report.ik_ok
    assert torch.equal(tick.horizon_q, safe.horizon_q)  # the kept plan itself
    assert_safe(robot, tick)
    faulty.broken = False
    again = loop.step(2 * PERIOD, Observation(p, q), current_joints=tick.q_next)
    assert again.report.ik_ok
    assert_safe(robot, again)


def test_a_marker_walking_out_of_reach_mid_trajectory(primitive, robot):
    """Moved a little every tick (never a rejected jump), via 1 leaves the arm's reach and returns."""
    loop = OnlineAdaptationLoop(primitive, robot, VIA_TIMES)
    p, q = nominal_vias(primitive)
    previous = loop.step(0.0, Observation(p, q))
    step = torch.tensor([0.03, 0.0, 0.0], dtype=torch.float64)  # under max_position_jump = 0.1 m
    outward = []
    for k in range(1, 13):
        walked = p.clone()
        walked[1] = p[1] + k * step  # up to 0.36 m further out: beyond the reach
        tick = loop.step(k * PERIOD, Observation(walked, q), current_joints=previous.q_next)
        assert not tick.report.has("jump_rejected")
        assert_safe(robot, tick)
        outward.append(tick)
        previous = tick
    failed = [t for t in outward if not t.report.ik_ok]
    assert len(failed) >= 1 and all(t.report.has("ik_failed") for t in failed)
    assert not outward[-1].report.ik_ok
    last_ok = max(i for i, t in enumerate(outward) if t.report.ik_ok)
    assert torch.equal(outward[-1].horizon_q, outward[last_ok].horizon_q)  # the last reached plan
    for k in range(1, 13):  # walk back
        walked = p.clone()
        walked[1] = p[1] + (12 - k) * step
        previous = loop.step((12 + k) * PERIOD, Observation(walked, q), current_joints=previous.q_next)
        assert_safe(robot, previous)
    assert previous.report.ik_ok
    assert float((planned_position_at(previous, 2.1) - p[1]).norm()) < 1e-6


def test_random_fault_storm_never_leaves_the_limits(primitive, robot):
    """60 ticks of random drops, NaNs, jumps, lateness and pushes: always safe, finite targets."""
    generator = torch.Generator().manual_seed(7)
    loop = OnlineAdaptationLoop(primitive, robot, VIA_TIMES, confirm_ticks=3)
    p, q = nominal_vias(primitive)
    previous = loop.step(0.0, Observation(p, q))
    t = 0.0
    counts: dict[str, int] = {}
    for _ in range(60):
        t += PERIOD * float(torch.randint(1, 4, (1,), generator=generator))  # 1-3 periods late
        obs_p, obs_q = p.clone(), q.clone()
        u = torch.rand(4, generator=generator)
        if u[0] < 0.3:
            obs_p[int(u[1] * 2)] = float("nan")
        if u[2] < 0.2:
            obs_p[int(u[3] * 2)] += torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64) * float(u[1] + 0.5)
        pose = None
        if u[1] < 0.2:
            planned, planned_q = robot.forward_kinematics(previous.q_next)
            pose = (planned + torch.tensor([0.02, 0.0, 0.0], dtype=torch.float64), planned_q)
        tick = loop.step(t, Observation(obs_p, obs_q), current_pose=pose, current_joints=previous.q_next)
        assert_safe(robot, tick)
        for kind in kinds(tick):
            counts[kind] = counts.get(kind, 0) + 1
        previous = tick
    assert counts.get("missing", 0) >= 5 and counts.get("jump_rejected", 0) >= 3
    assert counts.get("finished", 0) >= 1


# ------------------------------------------------------------------ adaptation faults, time range
def test_an_adaptation_that_raises_mid_run_keeps_the_safe_plan(primitive, robot, monkeypatch):
    """The adaptation itself failing (here: it raises as a via-point set it cannot meet would) is
    a failed tick like an IK fault, never a crash."""
    loop = OnlineAdaptationLoop(primitive, robot, VIA_TIMES)
    p, q = nominal_vias(primitive)
    previous = loop.step(0.0, Observation(p, q))
    original = type(loop.planner).adapt  # the pose planner's adaptation step
    monkeypatch.setattr(type(loop.planner), "adapt", lambda self, *a: (_ for _ in ()).throw(ValueError("cannot meet")))
    tick = loop.step(PERIOD, Observation(p, q), current_joints=previous.q_next)
    assert "ik_failed" in kinds(tick) and not tick.report.ik_ok
    assert any("adaptation raised ValueError" in e.message for e in tick.report.events)
    assert_safe(robot, tick)
    monkeypatch.setattr(type(loop.planner), "adapt", original)
    recovered = loop.step(2 * PERIOD, Observation(p, q), current_joints=tick.q_next)
    assert recovered.report.ik_ok


def test_a_time_range_beyond_the_primitive_is_refused_up_front(primitive, robot):
    lo, hi = primitive.time_range
    with pytest.raises(ValueError, match=r"extends beyond the primitive's demonstrated range"):
        OnlineAdaptationLoop(primitive, robot, VIA_TIMES, time_range=(lo, hi + 1.0))
    with pytest.raises(ValueError, match=r"extends beyond"):
        OnlineAdaptationLoop(primitive, robot, VIA_TIMES, time_range=(lo - 0.5, hi))
    OnlineAdaptationLoop(primitive, robot, VIA_TIMES, time_range=(lo, hi - 0.1))  # inside: fine
