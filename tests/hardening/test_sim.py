"""Bad input to the PyBullet check."""

from __future__ import annotations

import pytest
import torch

import torchpwlfd as tp

from .battery import bad, Case, case_params, check_not_mutated, F64, mutation, mutation_params, NAN, run_case, VE


bad("sim-q-nan", VE, "q", lambda c: tp.sim.check_in_pybullet(c.robot, torch.full((5, 7), NAN)))
bad("sim-q-shape", VE, "q", lambda c: tp.sim.check_in_pybullet(c.robot, torch.zeros(5, 6)))
bad("sim-single-sample", VE, "q", lambda c: tp.sim.check_in_pybullet(c.robot, torch.zeros(1, 7)))

@mutation("simulation")
def _(c, x):
    pytest.importorskip("pybullet")
    q = torch.linspace(0, 0.2, 5, dtype=F64).unsqueeze(-1).expand(5, 7).clone()
    position, quaternion = c.robot.forward_kinematics(q)
    tp.sim.check_in_pybullet(c.robot, x(q), x(position), x(quaternion), times=x(torch.linspace(0, 0.2, 5, dtype=F64)))


@pytest.mark.parametrize("case", case_params(__name__))
def test_bad_input(ctx, tmp_dir, case: Case):
    run_case(ctx, case)


@pytest.mark.parametrize("name,call", mutation_params(__name__))
def test_caller_tensors_are_never_mutated(ctx, name, call):
    check_not_mutated(ctx, call)
