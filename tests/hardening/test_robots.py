"""Bad input to the robot model (kinematics and IK)."""

from __future__ import annotations

import torch

import torchpwlfd as tp

from .battery import bad, bad_input_test, F64, _finite, good, INF, mutation, mutation_test, NAN, VE


# --- robot (IK and kinematics) ----------------------------------------------------------------
_P = torch.tensor([[0.5, 0.0, 0.5]], dtype=F64)
_Q = torch.tensor([[1.0, 0.0, 0.0, 0.0]], dtype=F64)
bad("fk-nan", VE, "q contains NaN", lambda c: c.robot.forward_kinematics(torch.full((7,), NAN)))
bad("fk-six-joints", VE, "q must have last dimension 7", lambda c: c.robot.forward_kinematics(torch.zeros(6)))
bad("fk-meta", VE, "q is on the 'meta' device", lambda c: c.robot.forward_kinematics(torch.zeros(7, device="meta")))
bad("jacobian-inf", VE, "q contains NaN or Inf", lambda c: c.robot.jacobian(torch.full((7,), INF)))
bad("ik-nan-position", VE, "position contains NaN", lambda c: c.robot.inverse_kinematics(_P * NAN, _Q))
bad("ik-nonunit-quaternion", VE, "quaternion must hold unit quaternions", lambda c: c.robot.inverse_kinematics(_P, _Q * 2))
bad("ik-zero-quaternion", VE, "quaternion must hold unit quaternions.*norm 0", lambda c: c.robot.inverse_kinematics(_P, _Q * 0))
bad("ik-quaternion-shape", VE, r"quaternion must have shape \(\*B, T, 4\)", lambda c: c.robot.inverse_kinematics(_P, _Q[:, :3]))
bad("ik-position-1d", VE, r"position must have shape \(\*B, T, 3\)", lambda c: c.robot.inverse_kinematics(_P[0], _Q[0]))
bad("ik-tolerance-zero", VE, "position_tolerance", lambda c: c.robot.inverse_kinematics(_P, _Q, position_tolerance=0.0))
bad("ik-q0-nan", VE, "q0 contains NaN", lambda c: c.robot.inverse_kinematics(_P, _Q, q0=torch.full((7,), NAN)))
bad("ik-q0-shape", VE, r"q0 must have shape", lambda c: c.robot.inverse_kinematics(_P, _Q, q0=torch.zeros(6)))
bad("ik-times-unsorted", VE, "times must be strictly increasing",
    lambda c: c.robot.inverse_kinematics(_P.expand(2, 3), _Q.expand(2, 4), times=torch.tensor([1.0, 0.0])))
bad("ik-meta", VE, "position is on the 'meta' device", lambda c: c.robot.inverse_kinematics(_P.to("meta"), _Q))
bad("ik-tool-axis-alone", VE, "tool_axis .* and axis_direction .* go together",
    lambda c: c.robot.inverse_kinematics(_P, None, tool_axis=[0.0, 0.0, 1.0]))
bad("ik-tool-axis-with-quaternion", VE, "not both",
    lambda c: c.robot.inverse_kinematics(_P, _Q, tool_axis=[0.0, 0.0, 1.0], axis_direction=_P))
bad("ik-tool-axis-zero", VE, "tool_axis must be a non-zero direction",
    lambda c: c.robot.inverse_kinematics(_P, None, tool_axis=[0.0, 0.0, 0.0], axis_direction=_P))
bad("ik-axis-direction-nan", VE, "axis_direction contains NaN",
    lambda c: c.robot.inverse_kinematics(_P, None, tool_axis=[0.0, 0.0, 1.0], axis_direction=_P * NAN))
bad("ik-position-only-nan", VE, "position contains NaN", lambda c: c.robot.inverse_kinematics(_P * NAN, None))
bad("robot-base-quaternion", VE, "base_quaternion must hold unit quaternions", lambda c: tp.robots.IIWA(base_quaternion=[0, 0, 0, 2.0]))
bad("robot-velocity-limit", VE, "velocity_limit must be positive", lambda c: tp.robots.IIWA(velocity_limit=-torch.ones(7)))
bad("robot-tool-position-shape", VE, r"tool_position must have shape \(3,\)", lambda c: tp.robots.IIWA(tool_position=[0.0, 0.1]))


@good("fk-int-float16-expanded-equal-float64")
def _(c):
    ref = c.robot.forward_kinematics(torch.zeros(1, 7, dtype=F64))
    for q in (torch.zeros(1, 7, dtype=torch.int64), torch.zeros(1, 7, dtype=F64).expand(4, 7)):
        p, quat = c.robot.forward_kinematics(q)
        assert torch.allclose(p, ref[0].expand_as(p)) and torch.allclose(quat, ref[1].expand_as(quat))
    p16, _ = c.robot.forward_kinematics(torch.zeros(7, dtype=torch.float16))
    assert p16.dtype == torch.float32 and torch.allclose(p16.double(), ref[0][0], atol=1e-6)


@good("ik-q0-outside-limits-gives-in-limit-targets")
def _(c):
    result = c.robot.inverse_kinematics(_P, _Q, q0=torch.full((7,), 10.0, dtype=F64))
    assert bool(c.robot.within_limits(result.q).all()) and bool(result.reachable.all())


@good("ik-out-of-reach-flagged-in-limits")
def _(c):
    result = c.robot.inverse_kinematics(_P * 10, _Q)
    assert not bool(result.reachable.any()) and bool(c.robot.within_limits(result.q).all())
    _finite(result.q)

@mutation("robot")
def _(c, x):
    q = x(torch.full((3, 7), 0.3, dtype=F64))
    c.robot.forward_kinematics(q)
    c.robot.jacobian(q)
    c.robot.clamp(x(torch.full((3, 7), 9.0, dtype=F64)))
    c.robot.within_limits(q)
    position, quaternion = c.robot.forward_kinematics(torch.full((4, 7), 0.3, dtype=F64))
    c.robot.inverse_kinematics(x(position), x(quaternion), q0=x(torch.full((7,), 0.25, dtype=F64)),
                               times=x(torch.linspace(0, 1, 4, dtype=F64)))


test_bad_input = bad_input_test(__name__)
test_caller_tensors_are_never_mutated = mutation_test(__name__)
