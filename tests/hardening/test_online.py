"""Bad input to the online adaptation loop."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch


from .battery import bad, bad_input_test, F64, INF, mutation, mutation_test, NAN, TE, VE


# --- online loop -----------------------------------------------------------------------------
class _Span:
    time_range = (0.0, 2.0)


def _loop(c, **kwargs):
    from torchpwlfd.online import OnlineAdaptationLoop

    primitive = kwargs.pop("primitive", _Span())
    args = dict(via_times=[0.6, 1.4])
    args.update(kwargs)
    return OnlineAdaptationLoop(primitive, c.robot, **args)


@dataclass
class _Obs:
    position: Any
    quaternion: Any


bad("loop-period-zero", VE, "control_period must be a positive number", lambda c: _loop(c, control_period=0))
bad("loop-period-nan", VE, "control_period must be a positive number", lambda c: _loop(c, control_period=NAN))
bad("loop-horizon-zero", VE, "horizon_points must be a positive int", lambda c: _loop(c, horizon_points=0))
bad("loop-ik-iterations-bool", VE, "ik_iterations must be a positive int", lambda c: _loop(c, ik_iterations=True))
bad("loop-confirm-ticks-zero", VE, "confirm_ticks must be a positive int or None", lambda c: _loop(c, confirm_ticks=0))
bad("loop-via-times-nan", VE, "via_times contains NaN", lambda c: _loop(c, via_times=[NAN]))
bad("loop-via-times-outside", VE, "via_times .* must lie in the time range", lambda c: _loop(c, via_times=[0.5, 5.0]))
bad("loop-via-times-duplicate", VE, "via_times must be distinct", lambda c: _loop(c, via_times=[0.5, 0.5]))
bad("loop-time-range-reversed", VE, "time_range must be increasing", lambda c: _loop(c, time_range=(1.0, 0.0)))
bad("loop-damping-negative", VE, "damping must be a finite non-negative", lambda c: _loop(c, damping=-1.0))
bad("loop-lm-damping-nan", VE, "lm_damping must be a finite non-negative", lambda c: _loop(c, lm_damping=NAN))
bad("loop-tolerance-zero", VE, "position_tolerance must be a positive number", lambda c: _loop(c, position_tolerance=0.0))
bad("loop-no-via-times", VE, "via_times must be given when no mapper is", lambda c: _loop(c, via_times=None))
bad("loop-step-t-nan", VE, "t must be a finite time", lambda c: _loop(c, primitive=c.pose_model).step(NAN))
bad("loop-step-wrong-M", VE, r"via_points must hold position \(M, 3\)",
    lambda c: _loop(c, primitive=c.pose_model).step(0.0, _Obs(torch.zeros(1, 3), torch.tensor([[0.0, 0, 0, 1]]))))
bad("loop-step-inf-observation", VE, "via_points.position contains Inf",
    lambda c: _loop(c, primitive=c.pose_model).step(0.0, _Obs(torch.full((2, 3), INF), torch.tensor([[0.0, 0, 0, 1]] * 2))))
bad("loop-step-current-pose-nonunit", VE, r"current_pose\[1\] must be a unit quaternion",
    lambda c: _loop(c, primitive=c.pose_model).step(0.0, current_pose=(torch.zeros(3), torch.ones(4))))
bad("loop-step-current-pose-type", TE, "current_pose must be a",
    lambda c: _loop(c, primitive=c.pose_model).step(0.0, current_pose=torch.zeros(7)))
bad("loop-step-current-joints-shape", VE, "current_joints must have last dimension 7",
    lambda c: _loop(c, primitive=c.pose_model).step(0.0, current_joints=torch.zeros(6)))
bad("loop-step-image-without-detector", VE, "image needs the loop's detector",
    lambda c: _loop(c, primitive=c.pose_model).step(0.0, image=np.zeros((4, 4), np.uint8)))

@mutation("online")
def _(c, x):
    from torchpwlfd.online import interpolate_joints

    loop = _loop(c, primitive=c.pose_model, via_times=x(torch.tensor([0.6, 1.4], dtype=F64)))
    tv, p, q = c.pose_vias()
    p, q = x(p), x(q)
    first = loop.step(0.0, _Obs(p, q))
    pose = tuple(x(v) for v in c.robot.forward_kinematics(first.q_next))
    loop.step(1 / 30, _Obs(p, q), current_pose=pose, current_joints=x(first.q_next.clone()))
    interpolate_joints(x(first.horizon_t.clone()), x(first.horizon_q.clone()), x(torch.tensor([0.01, 0.02], dtype=F64)))


test_bad_input = bad_input_test(__name__)
test_caller_tensors_are_never_mutated = mutation_test(__name__)
