"""Bad input to the PyBullet check."""

from __future__ import annotations

import pytest
import torch

import torchpwlfd as tp

from .battery import bad, bad_input_test, F64, mutation, mutation_test, NAN, VE


bad("sim-q-nan", VE, "q", lambda c: tp.sim.check_in_pybullet(c.robot, torch.full((5, 7), NAN)))
bad("sim-q-shape", VE, "q", lambda c: tp.sim.check_in_pybullet(c.robot, torch.zeros(5, 6)))
bad("sim-single-sample", VE, "q", lambda c: tp.sim.check_in_pybullet(c.robot, torch.zeros(1, 7)))

@mutation("simulation")
def _(c, x):
    pytest.importorskip("pybullet")
    q = torch.linspace(0, 0.2, 5, dtype=F64).unsqueeze(-1).expand(5, 7).clone()
    position, quaternion = c.robot.forward_kinematics(q)
    tp.sim.check_in_pybullet(c.robot, x(q), x(position), x(quaternion), times=x(torch.linspace(0, 0.2, 5, dtype=F64)))


test_bad_input = bad_input_test(__name__)
test_caller_tensors_are_never_mutated = mutation_test(__name__)
