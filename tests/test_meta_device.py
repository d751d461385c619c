"""Device discipline without a GPU: every public inference path, run on CPU inputs while
``torch.set_default_device("meta")`` sends any tensor created without ``device=`` to the meta
device, where mixing it with the caller's CPU tensors raises. Each result is compared with the
same call made on the default device (CPU), so a path that silently changed is caught too.

The baselines' adaptation, perception, the joint-space primitive, the robot presets and the
obstacle-aware adaptation have the same check beside their own tests
(``test_baselines_adapt_under_a_meta_default_device``, ``test_detection_rendering_and_mapping_under_a_meta_default_device``,
``tests/robots``, ``tests/primitives/test_joint.py``, ``tests/obstacles/test_adapt.py``)."""

from __future__ import annotations

from contextlib import contextmanager

import pytest
import torch

import torchpwlfd as tp

F64 = torch.float64


@contextmanager
def meta_default_device():
    torch.set_default_device("meta")
    try:
        yield
    finally:
        torch.set_default_device("cpu")


def same_on_meta(fn):
    """``fn()`` on CPU, then under a meta default device: both results, which must be CPU tensors."""
    expected = fn()
    with meta_default_device():
        got = fn()
    flat_e = expected if isinstance(expected, tuple) else (expected,)
    flat_g = got if isinstance(got, tuple) else (got,)
    for e, g in zip(flat_e, flat_g):
        assert g.device.type == "cpu", g.device
        torch.testing.assert_close(g, e, rtol=0, atol=0, equal_nan=True)  # identical arithmetic on identical CPU inputs
    return got


@pytest.fixture(scope="module")
def model():
    t = torch.linspace(0, 3, 150, dtype=F64)
    y = torch.stack([torch.sin(2 * t), torch.cos(1.5 * t)], -1)
    return tp.GPMovementPrimitive(kernel="rbf", noise_floor=1e-3).fit(tp.Demonstration(t, y))


@pytest.fixture(scope="module")
def pose_model():
    from torchpwlfd import sim

    pose = tp.data.load_pose_csv(sim.DEFAULT_DEMONSTRATION_CSV)
    return tp.PoseMovementPrimitive().fit(pose)


T_VIA = torch.tensor([0.4, 1.5, 2.6], dtype=F64)
Y_VIA = torch.tensor([[0.5, 0.9], [0.1, -0.6], [-0.8, 0.2]], dtype=F64)
GRID = torch.linspace(0, 3, 90, dtype=F64)


def test_predict_and_adapt_values_batches_nan(model):
    same_on_meta(lambda: model.predict(GRID))
    same_on_meta(lambda: model.predict_derivative(GRID, 2))
    same_on_meta(lambda: model.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA))(GRID))
    batch = Y_VIA + torch.linspace(0, 1, 4, dtype=F64)[:, None, None]
    same_on_meta(lambda: model.adapt(tp.ViaPoints(t=T_VIA, y=batch))(GRID))
    per_set = T_VIA + torch.linspace(0, 0.2, 4, dtype=F64)[:, None]
    same_on_meta(lambda: model.adapt(tp.ViaPoints(t=per_set, y=batch))(GRID))
    y_nan = Y_VIA.clone()
    y_nan[1, 0] = float("nan")
    same_on_meta(lambda: model.adapt(tp.ViaPoints(t=T_VIA, y=y_nan))(GRID))
    same_on_meta(lambda: model.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA, noise=1e-3))(GRID))
    adapted = model.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA))
    same_on_meta(lambda: (adapted.variance(GRID), adapted.derivative(GRID, 1), adapted.condition_number()))


def test_adapt_directions_samples_and_kernels(model):
    directions = torch.tensor([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]], dtype=F64)
    same_on_meta(lambda: model.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA, direction=directions))(GRID))
    same_on_meta(lambda: model.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA), n_samples=3,
                                     generator=torch.Generator().manual_seed(0), n_features=32)(GRID))
    same_on_meta(lambda: model.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA), kernel="posterior")(GRID))


def test_adapter(model):
    same_on_meta(lambda: model.adapter(T_VIA, GRID).update(Y_VIA))
    same_on_meta(lambda: model.adapter(T_VIA, GRID, n_samples=2, generator=torch.Generator().manual_seed(1),
                                       n_features=32).update(Y_VIA))
    y_nan = Y_VIA.clone()
    y_nan[0, 1] = float("nan")
    same_on_meta(lambda: model.adapter(T_VIA, GRID).update(y_nan))


def test_pose_predict_and_adapt(pose_model):
    lo, hi = pose_model.time_range
    t = torch.linspace(lo, hi, 60, dtype=F64)
    t_via = torch.tensor([lo + 0.5, hi - 0.5], dtype=F64)
    pos, quat = pose_model.predict(t_via)
    vias = tp.PoseViaPoints(t=t_via, position=pos + 0.03, quaternion=quat)
    same_on_meta(lambda: pose_model.predict(t))
    same_on_meta(lambda: pose_model.adapt(vias)(t))
    same_on_meta(lambda: pose_model.adapt(tp.PoseViaPoints(t=t_via, position=pos + 0.03))(t))


def test_ik_and_the_online_loop_step():
    """IK of a pose trajectory, and the real-time loop's ticks (adapt + IK of the horizon), with
    the loop built on the CPU and stepped under the meta default device."""
    from apps.test_online import VIA_TIMES, Observation, nominal_vias, reach_demonstration
    from torchpwlfd.online import OnlineAdaptationLoop

    pytest.importorskip("pybullet_data")
    robot = tp.robots.IIWA()
    primitive = tp.PoseMovementPrimitive().fit([reach_demonstration()])
    t = torch.linspace(*primitive.time_range, 20, dtype=F64)
    pos, quat = primitive.predict(t)
    q0 = robot.rest_posture.expand(20, -1).clone()
    same_on_meta(lambda: robot.forward_kinematics(q0))
    same_on_meta(lambda: robot.inverse_kinematics(pos, quat, q0=robot.rest_posture, n_restarts=2).q)
    # the position alone and the position with one tool axis (torchpwlfd.robots.ik_targets)
    same_on_meta(lambda: robot.inverse_kinematics(pos, None, q0=robot.rest_posture, n_restarts=2).q)
    down = torch.tensor([0.0, 0.0, -1.0], dtype=F64).expand(20, 3)
    same_on_meta(lambda: robot.inverse_kinematics(pos, None, q0=robot.rest_posture, n_restarts=2, tool_axis=[0, 0, 1],
                                                  axis_direction=down).q)
    p, q = nominal_vias(primitive)

    def ticks():
        loop = OnlineAdaptationLoop(primitive, robot, VIA_TIMES)
        first = loop.step(0.0, Observation(p, q))
        second = loop.step(1 / 30, Observation(p, q), current_joints=first.q_next)
        return first.q_next, second.q_next, second.horizon_q

    same_on_meta(ticks)

