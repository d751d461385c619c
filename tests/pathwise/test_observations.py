"""Via-points as observations (torchpwlfd.pathwise.observations): free coordinates, directions and
velocities, close via times, argument errors, the layout."""

from __future__ import annotations

import pytest
import torch

import torchpwlfd as tp
from torchpwlfd.pathwise import build_observations

from conftest import learned_mean_tol, solve_tol

from .common import GRID, T_VIA, Y_VIA, _solved, curve


def test_nan_coordinate_is_free(model):
    y_v = Y_VIA.clone()
    y_v[1, 0] = float("nan")
    out = model.adapt(tp.ViaPoints(t=T_VIA, y=y_v))
    full_other = model.adapt(tp.ViaPoints(t=T_VIA[[0, 2]], y=Y_VIA[[0, 2]]))
    # dimension 0 is constrained only by via-points 0 and 2
    # a masked 3-point solve (general path) vs a 2-point one (fast path, its own mean at the via-points)
    reference = full_other(GRID)[:, 0]
    torch.testing.assert_close(out(GRID)[:, 0], reference, rtol=0, atol=_solved(out, reference, mean_at=(model, T_VIA, GRID, 0)))
    torch.testing.assert_close(out(T_VIA)[1, 1], Y_VIA[1, 1], rtol=0,
                               atol=_solved(out, Y_VIA, paths=1, mean_at=(model, T_VIA, None, 0)))


def test_direction_constraint_gives_velocity_and_zero_acceleration(model):
    d_v = torch.tensor([[1.0, 1.0], [float("nan")] * 2, [0.0, -1.0]], dtype=torch.float64)
    adapted = model.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA, direction=d_v))
    vel = adapted.derivative(T_VIA, 1)
    acc = adapted.derivative(T_VIA, 2)
    speed = 2.0 * model.mean_speed_
    unit = d_v / d_v.norm(dim=-1, keepdim=True)
    # value, velocity and acceleration observations are met to the solve's forward error, each on its
    # own scale (the acceleration's is speed / lengthscale), plus the rounding of the learned mean's derivative
    torch.testing.assert_close(vel[[0, 2]], speed * unit[[0, 2]], rtol=0, atol=_solved(adapted, speed, paths=1, mean_at=(model, T_VIA, None, 1)))
    assert acc[[0, 2]].abs().max() < _solved(adapted, speed / model.kernel_.lengthscale.min(), paths=1, mean_at=(model, T_VIA, None, 2))
    torch.testing.assert_close(adapted(T_VIA), Y_VIA, rtol=0, atol=_solved(adapted, Y_VIA, paths=1))
    # explicit speed and a full velocity
    fast = model.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA, direction=d_v, speed=3.0))
    torch.testing.assert_close(fast.derivative(T_VIA[:1], 1), 3.0 * unit[:1], rtol=0, atol=_solved(fast, 3.0, paths=1, mean_at=(model, T_VIA, None, 1)))
    v_v = torch.tensor([[0.5, -0.2], [float("nan"), 0.3], [0.0, 0.0]], dtype=torch.float64)
    given = model.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA, velocity=v_v))
    vel = given.derivative(T_VIA, 1)
    mask = ~torch.isnan(v_v)
    torch.testing.assert_close(vel[mask], v_v[mask], rtol=0, atol=_solved(given, vel, paths=1, mean_at=(model, T_VIA, None, 1)))


def test_direction_only_via_point(model):
    """A via-point may have all-NaN y and only a direction."""
    y_v = torch.full((1, 2), float("nan"), dtype=torch.float64)
    d_v = torch.tensor([[0.0, 1.0]], dtype=torch.float64)
    adapted = model.adapt(tp.ViaPoints(t=torch.tensor([1.5], dtype=torch.float64), y=y_v, direction=d_v))
    vel = adapted.derivative(torch.tensor([1.5], dtype=torch.float64), 1)
    # met to the solve's error plus the rounding of the learned mean's velocity there
    tol = solve_tol(adapted.condition_number(), vel, n=3) + learned_mean_tol(model, torch.tensor([1.5], dtype=torch.float64), 1)
    assert abs(float(vel[0, 0])) < tol and float(vel[0, 1]) > 0


def test_close_via_points_merge_or_raise(model):
    t_v = torch.tensor([1.0, 1.0 + 1e-12], dtype=torch.float64)
    same = torch.tensor([[0.5, 0.5], [0.5, 0.5]], dtype=torch.float64)
    adapted = model.adapt(tp.ViaPoints(t=t_v, y=same))
    out = adapted(t_v)
    # merged into one via-point: met there to the solve's error, 1e-12 s away off by the slope x 1e-12
    slope = float(adapted.derivative(t_v, 1).abs().max())
    torch.testing.assert_close(out, same, rtol=0, atol=_solved(adapted, same, paths=1, mean_at=(model, t_v, None, 0)) + slope * 2e-12)
    different = torch.tensor([[0.5, 0.5], [0.9, 0.5]], dtype=torch.float64)
    with pytest.raises(ValueError, match="closer than the kernel resolves"):
        model.adapt(tp.ViaPoints(t=t_v, y=different))


def test_errors_name_the_argument(model):
    with pytest.raises(ValueError, match="outside the demonstrated range"):
        model.adapt(tp.ViaPoints(t=torch.tensor([5.0], dtype=torch.float64), y=torch.zeros(1, 2, dtype=torch.float64)))
    ok = model.adapt(tp.ViaPoints(t=torch.tensor([3.5], dtype=torch.float64), y=torch.zeros(1, 2, dtype=torch.float64)),
                     extrapolate=True)
    assert torch.isfinite(ok(GRID)).all()
    with pytest.raises(ValueError, match="D = 3"):
        model.adapt(tp.ViaPoints(t=T_VIA, y=torch.zeros(3, 3, dtype=torch.float64)))
    with pytest.raises(TypeError, match="ViaPoints"):
        model.adapt({"t": T_VIA})
    with pytest.raises(ValueError, match="t must be 1-D"):
        model.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA))(GRID.reshape(1, -1))
    with pytest.raises(ValueError, match="direction has a zero-length row"):
        tp.ViaPoints(t=T_VIA, y=Y_VIA, direction=torch.zeros(3, 2))
    with pytest.raises(ValueError, match="n_samples"):
        model.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA), n_samples=0)
    with pytest.raises(ValueError, match="kernel must be"):
        model.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA), kernel="nope")


def test_matern32_cannot_take_direction_constraints():
    t = torch.linspace(0, 3, 60, dtype=torch.float64)
    m = tp.GPMovementPrimitive(kernel="matern32").fit([tp.Demonstration(t, curve(t))])
    with pytest.raises(ValueError, match="rbf' or 'matern52"):
        m.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA, direction=torch.ones(3, 2)))
    v = torch.full((3, 2), float("nan"))
    v[0] = torch.tensor([0.1, 0.2])
    given = m.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA, velocity=v))
    out = given.derivative(T_VIA[:1], 1)
    torch.testing.assert_close(out[0], v[0].double(), rtol=0,  # met to the solve's and the mean's rounding
                               atol=_solved(given, v[0].double(), paths=1, mean_at=(m, T_VIA[:1], None, 1)))


def test_observation_layout(model):
    obs = build_observations(model, tp.ViaPoints(t=T_VIA, y=Y_VIA, direction=torch.ones(3, 2, dtype=torch.float64)))
    assert obs.orders.tolist() == [0, 0, 0, 1, 1, 1, 2, 2, 2]
    assert obs.active.shape == (2, 9) and bool(obs.active.all())
