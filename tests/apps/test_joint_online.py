"""The online loop with a joint-space primitive: IK of the via-poses only, adaptation in joint
space, targets inside the limits and continuous, the measured joints as the anchor."""

from __future__ import annotations

import math
from dataclasses import dataclass

import pytest
import torch

import torchpwlfd as tp
from torchpwlfd.online import OnlineAdaptationLoop

from primitives.test_joint import load_joint_csv

pytestmark = pytest.mark.usefixtures("one_torch_thread")

VIA_TIMES = torch.tensor([8.0, 14.0], dtype=torch.float64)
SHIFT = torch.tensor([-0.03, 0.02, -0.02], dtype=torch.float64)  # towards the robot: inside its reach
PERIOD = 1 / 30
T0 = 5.0


@dataclass
class Observation:
    position: torch.Tensor
    quaternion: torch.Tensor


@pytest.fixture(scope="module")
def iiwa():
    pytest.importorskip("pybullet_data")
    return tp.robots.IIWA()


@pytest.fixture(scope="module")
def model(iiwa, shared_data):
    demos = [load_joint_csv(shared_data / "joint" / "iiwa" / f"joint_gaussian_{i}.csv", 100.0) for i in (1, 2, 3)]
    return tp.JointMovementPrimitive(iiwa).fit(demos)


def via_poses(model, k: int):
    """The via-poses at tick ``k``: moved off the learned mean, drifting 1 mm per tick."""
    position, quaternion = model.predict_pose(VIA_TIMES)
    return position + SHIFT - 1e-3 * k, quaternion


def test_loop_adapts_in_joint_space_and_solves_only_the_via_poses(model, iiwa, monkeypatch):
    loop = OnlineAdaptationLoop(model, iiwa, VIA_TIMES)
    solved = []
    track = iiwa.track

    def recording_track(q, *args, **kwargs):
        solved.append(q.shape[0])
        return track(q, *args, **kwargs)

    monkeypatch.setattr(iiwa, "track", recording_track)
    previous = None
    for k in range(20):
        position, quaternion = via_poses(model, k)
        tick = loop.step(T0 + k * PERIOD, Observation(position, quaternion))
        assert tick.report.ik_ok, tick.report.events
        assert tick.report.has("cold_start") == (k == 0)
        assert bool(iiwa.within_limits(tick.horizon_q).all())
        # the plan meets each via-pose within the loop's IK tolerance (forward kinematics of the knots)
        for i, t_v in enumerate(VIA_TIMES.tolist()):
            index = int(torch.nonzero((tick.horizon_t - t_v).abs() < 1e-9)[0])
            assert float((tick.horizon_position[index] - position[i]).norm()) <= loop.position_tolerance
        if previous is not None:
            # continuous targets: the demonstrations move the joints below 1 rad/s, the via drift
            # adds millimetres; one period moves any joint by well under 0.1 rad
            assert float((tick.q_next - previous).abs().max()) < 0.1
        previous = tick.q_next
    # warm-started IK of the via-poses and the anchor only (3 rows), never of the horizon (>= 10 knots)
    assert solved and max(solved) <= VIA_TIMES.numel() + 1


def test_measured_joints_anchor_the_plan(model, iiwa):
    loop = OnlineAdaptationLoop(model, iiwa, VIA_TIMES)
    position, quaternion = via_poses(model, 0)
    loop.step(T0, Observation(position, quaternion))
    joints = model.predict(torch.tensor([T0 + PERIOD], dtype=torch.float64))[0][0] + 0.02  # pushed a little
    tick = loop.step(T0 + PERIOD, Observation(position, quaternion), current_joints=joints)
    assert tick.report.ik_ok
    # the plan restarts exactly where the robot is: a noise-free joint via-point (cond x eps x 2 rad)
    assert float((tick.horizon_q[0] - joints).abs().max()) <= 1e-9


def test_unreachable_via_keeps_the_last_safe_plan(model, iiwa):
    loop = OnlineAdaptationLoop(model, iiwa, VIA_TIMES, confirm_ticks=1)
    position, quaternion = via_poses(model, 0)
    first = loop.step(T0, Observation(position, quaternion))
    far = position.clone()
    far[1] = torch.tensor([2.0, 0.0, 0.5], dtype=torch.float64)  # 2 m away: out of reach
    tick = loop.step(T0 + PERIOD, Observation(far, quaternion))
    assert not tick.report.ik_ok and tick.report.has("ik_failed")
    assert torch.equal(tick.horizon_q, first.horizon_q)  # the executed plan is the last safe one
    assert bool(iiwa.within_limits(tick.q_next).all())
    assert math.isfinite(tick.report.max_position_error) and tick.report.max_position_error > 0.5
