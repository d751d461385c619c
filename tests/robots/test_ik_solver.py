"""IKSolver: a solver configured once gives what the arm's keyword entry points give, bit for bit
(inverse_kinematics and track build the same solver and run the same operations on the same data),
is reusable, and refuses bad settings."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch

import torchpwlfd as tp
from torchpwlfd.robots.ik_solver import IKOptions, IKSolver

pytest.importorskip("pybullet")  # the iiwa preset's URDF ships with pybullet_data

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def arm():
    return tp.robots.IIWA(base_position=(0.1, -0.2, 0.05), tool_position=(0.0, 0.0, 0.1))


@pytest.fixture(scope="module")
def poses(arm):
    """`(2, 5)` reachable pose trajectories and the joint paths they come from."""
    s = torch.linspace(0, 1, 5, dtype=torch.float64).unsqueeze(-1)
    start = torch.tensor([[0.2, 0.6, -0.1, -1.2, 0.3, 0.8, 0.1], [-0.4, 0.9, 0.2, -0.9, -0.2, 0.5, -0.3]],
                         dtype=torch.float64)
    q = arm.clamp(start.unsqueeze(1) + 0.2 * torch.sin(2 * math.pi * s))
    position, quaternion = arm.forward_kinematics(q)
    return position, quaternion, q


def _same(x: torch.Tensor, y: torch.Tensor) -> bool:
    """Equal tensors, NaN where NaN (the orientation error of the position alone)."""
    if x.is_floating_point():
        same_nan = torch.equal(torch.isnan(x), torch.isnan(y))  # bool masks: exact by nature
        return same_nan and torch.equal(x.nan_to_num(0.0), y.nan_to_num(0.0))  # same operations on the same data
    return torch.equal(x, y)  # same operations on the same data


def _assert_same_result(a, b):
    # bit for bit: the keyword call builds the same IKSolver and runs the same operations on the same data
    for field in ("q", "position_error", "orientation_error", "reachable", "max_joint_step", "velocity_limit",
                  "joint_velocity", "velocity_violations"):
        x, y = getattr(a, field), getattr(b, field)
        assert (x is None) == (y is None), field
        assert x is None or _same(x, y), field
    assert (a.objective, a.position_tolerance, a.orientation_tolerance) == (
        b.objective, b.position_tolerance, b.orientation_tolerance)


def test_default_solver_equals_inverse_kinematics(arm, poses):
    position, quaternion, q = poses
    solver = arm.ik_solver()
    assert solver.options == IKOptions()
    _assert_same_result(arm.inverse_kinematics(position, quaternion), solver.solve(position, quaternion))


def test_configured_solver_equals_keyword_calls(arm, poses):
    position, quaternion, q = poses
    settings = dict(position_tolerance=1e-4, orientation_tolerance=1e-3, n_restarts=4, restart_iterations=10,
                    chunk_size=3, tracking_iterations=1, max_iterations=30, damping=1e-5, lm_damping=0.05,
                    max_step=0.3, null_space_gain=0.02)
    solver = arm.ik_solver(**settings)
    times = torch.linspace(0.0, 1.0, position.shape[-2], dtype=torch.float64)
    q0 = q[:, 0]
    _assert_same_result(arm.inverse_kinematics(position, quaternion, q0, times, **settings),
                        solver.solve(position, quaternion, q0=q0, times=times))
    # the position alone, and the position with one tool axis
    _assert_same_result(arm.inverse_kinematics(position, None, q0, **settings), solver.solve(position, q0=q0))
    axis = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    direction = torch.nn.functional.normalize(position - arm.base_position, dim=-1)
    _assert_same_result(
        arm.inverse_kinematics(position, tool_axis=axis, axis_direction=direction, **settings),
        solver.solve(position, tool_axis=axis, axis_direction=direction),
    )


def test_a_reused_solver_repeats_itself(arm, poses):
    """Without a generator, every solve draws its restarts from a freshly seeded one: solving twice
    with one solver gives what two fresh keyword calls give."""
    position, quaternion, _ = poses
    solver = arm.ik_solver(n_restarts=4)
    first, second = solver.solve(position[:1], quaternion[:1]), solver.solve(position[:1], quaternion[:1])
    _assert_same_result(first, second)
    _assert_same_result(first, arm.inverse_kinematics(position[:1], quaternion[:1], n_restarts=4))


def test_a_given_generator_advances_as_with_keyword_calls(arm, poses):
    position, quaternion, _ = poses
    solver = arm.ik_solver(n_restarts=4, generator=torch.Generator().manual_seed(7))
    keyword = torch.Generator().manual_seed(7)
    for _ in range(2):
        _assert_same_result(arm.inverse_kinematics(position[:1], quaternion[:1], n_restarts=4, generator=keyword),
                            solver.solve(position[:1], quaternion[:1]))


@pytest.mark.parametrize("objective", ["pose", "position", "position+axis"])
def test_track_equals_the_solvers_track(arm, poses, objective):
    position, quaternion, q = poses
    target_p, start = position[0], q[0] + 0.05
    kwargs = {}
    if objective == "pose":
        kwargs = dict(quaternion=quaternion[0])
    elif objective == "position+axis":
        kwargs = dict(tool_axis=(0.0, 0.0, 1.0),
                      axis_direction=torch.nn.functional.normalize(target_p - arm.base_position, dim=-1))
    settings = dict(position_tolerance=1e-4, orientation_tolerance=1e-3, damping=1e-5, lm_damping=0.05, max_step=0.3)
    old = arm.track(start, target_p, iterations=6, null_space_gain=0.01, return_residual=True, **settings, **kwargs)
    solver = arm.ik_solver(track_iterations=6, track_null_space_gain=0.01, **settings)
    new = solver.track(start, target_p, return_residual=True, **kwargs)
    for a, b in zip(old, new):
        assert _same(a, b)  # torch.equal: the same operations on the same data
    # track's defaults are the solver's defaults
    for a, b in zip(arm.track(start, target_p, **kwargs), arm.ik_solver().track(start, target_p, **kwargs)):
        assert _same(a, b)  # torch.equal: the same operations on the same data


def test_solver_settings_are_checked_once(arm):
    with pytest.raises(ValueError, match="position_tolerance and orientation_tolerance must be positive"):
        arm.ik_solver(position_tolerance=0.0)
    with pytest.raises(ValueError, match="n_restarts and tracking_iterations must be >= 0"):
        IKOptions(n_restarts=-1)
    with pytest.raises(ValueError, match="restart_iterations, max_iterations and chunk_size must be >= 1"):
        IKOptions(chunk_size=0)
    with pytest.raises(ValueError, match="track_iterations"):
        arm.ik_solver(track_iterations=-1)
    with pytest.raises(TypeError):
        arm.ik_solver(no_such_setting=1)
    with pytest.raises(TypeError, match="options must be an IKOptions"):
        IKSolver(arm, {"n_restarts": 4})
    with pytest.raises(TypeError, match="options must be an IKOptions"):
        arm.ik_solver({"n_restarts": 4})
    with pytest.raises(dataclasses.FrozenInstanceError):
        arm.ik_solver().options.n_restarts = 3


def test_options_compose(arm):
    base = IKOptions(position_tolerance=1e-4)
    solver = arm.ik_solver(base, n_restarts=2)
    assert solver.options == IKOptions(position_tolerance=1e-4, n_restarts=2)
    assert solver.replace(n_restarts=5).options == IKOptions(position_tolerance=1e-4, n_restarts=5)
    assert solver.arm is arm and arm.ik_solver(base).options is base
    assert solver.options.tolerance == (1e-4, 1e-2)
