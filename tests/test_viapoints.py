"""ViaPoints: shapes, NaN rules, direction/velocity exclusivity, speed and noise checks, repr,
batching of t; and the two behaviours adapt relies on (NaN = free, per-set times = a loop)."""

from __future__ import annotations

import math

import pytest
import torch

import torchpwlfd as tp

from conftest import learned_mean_tol, lebesgue_constant, solve_tol

NAN = float("nan")


def values(*shape, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(*shape, generator=g, dtype=torch.float64)


# --- shapes -------------------------------------------------------------------------------


def test_one_set_shapes():
    vias = tp.ViaPoints(t=[0.1, 0.5, 0.9], y=values(3, 2))
    assert vias.batch_shape == torch.Size([])
    assert (vias.n_points, vias.dim) == (3, 2)
    assert vias.t.shape == (3,) and vias.t.dtype == torch.float64
    assert vias.direction is None and vias.velocity is None and vias.speed is None and vias.noise is None


def test_scalar_time_is_one_via_point():
    vias = tp.ViaPoints(t=0.4, y=[[1.0, 2.0]])
    assert vias.t.shape == (1,) and float(vias.t[0]) == 0.4


def test_batched_sets_with_shared_times_keep_them_shared():
    vias = tp.ViaPoints(t=[0.1, 0.9], y=values(4, 3, 2, 5))
    assert vias.batch_shape == (4, 3) and (vias.n_points, vias.dim) == (2, 5)
    assert vias.t.shape == (2,)


@pytest.mark.parametrize("t_shape", [(4, 3, 2), (3, 2), (1, 2), (4, 1, 2), (1, 1, 2)])
def test_per_set_times_broadcast_to_the_batch(t_shape):
    t = torch.rand(t_shape, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    vias = tp.ViaPoints(t=t, y=values(4, 3, 2, 5))
    assert vias.t.shape == (4, 3, 2)
    torch.testing.assert_close(vias.t, t.expand(4, 3, 2), rtol=0, atol=0)


@pytest.mark.parametrize("t_shape", [(4, 2), (2, 3, 2), (5, 4, 3, 2), (2, 1, 3, 2)])
def test_times_that_do_not_broadcast_to_the_batch_raise(t_shape):
    with pytest.raises(ValueError, match="^t with shape"):
        tp.ViaPoints(t=torch.zeros(t_shape, dtype=torch.float64), y=values(4, 3, 2, 5))


def test_time_count_must_match_m():
    with pytest.raises(ValueError, match="^t has 3 via-point times .* M = 2"):
        tp.ViaPoints(t=[0.1, 0.2, 0.3], y=values(2, 2))


@pytest.mark.parametrize("name", ["y", "direction", "velocity"])
def test_a_field_needs_m_and_d(name):
    with pytest.raises(ValueError, match=rf"^{name} must have shape \(\*B, M, D\)"):
        tp.ViaPoints(t=[0.1], **{name: [1.0, 2.0]})


def test_fields_must_agree_in_shape():
    with pytest.raises(ValueError, match=r"^direction has shape \(2, 3\) but the other via-point fields have \(2, 2\)"):
        tp.ViaPoints(t=[0.1, 0.2], y=values(2, 2), direction=values(2, 3))
    with pytest.raises(ValueError, match=r"^velocity has shape \(3, 2, 2\)"):
        tp.ViaPoints(t=[0.1, 0.2], y=values(2, 2), velocity=values(3, 2, 2))


def test_zero_dimensions_and_zero_points_raise():
    with pytest.raises(ValueError, match="D >= 1"):
        tp.ViaPoints(t=[0.1], y=torch.zeros(1, 0, dtype=torch.float64))
    with pytest.raises(ValueError, match="M"):
        tp.ViaPoints(t=torch.zeros(0, dtype=torch.float64), y=torch.zeros(0, 2, dtype=torch.float64))


def test_nothing_given_raises():
    with pytest.raises(ValueError, match="at least one of y, direction or velocity"):
        tp.ViaPoints(t=[0.1])


@pytest.mark.parametrize("bad", [[["a", "b"]], [[1 + 2j, 0.0]], torch.ones(1, 2, dtype=torch.complex128)])
def test_non_numeric_raises_type_error(bad):
    with pytest.raises(TypeError, match="^y must be"):
        tp.ViaPoints(t=[0.1], y=bad)


# --- NaN / Inf rules ------------------------------------------------------------------------


def test_nan_in_y_is_a_free_coordinate_and_is_kept():
    y = torch.tensor([[1.0, NAN], [NAN, NAN]], dtype=torch.float64)
    vias = tp.ViaPoints(t=[0.1, 0.2], y=y)
    assert torch.equal(torch.isnan(vias.y), torch.isnan(y))  # bit for bit: the NaN pattern of the input, kept
    assert float(vias.y[0, 0]) == 1.0


@pytest.mark.parametrize("name", ["y", "direction", "velocity"])
def test_inf_anywhere_raises(name):
    value = torch.ones(2, 2, dtype=torch.float64)
    value[1, 0] = math.inf
    kwargs = {name: value}
    if name != "y":
        kwargs["y"] = torch.zeros(2, 2, dtype=torch.float64)
    with pytest.raises(ValueError, match=f"^{name} contains Inf"):
        tp.ViaPoints(t=[0.1, 0.2], **kwargs)


@pytest.mark.parametrize("bad", [NAN, math.inf, -math.inf])
def test_non_finite_times_raise(bad):
    with pytest.raises(ValueError, match="^t contains NaN or Inf"):
        tp.ViaPoints(t=[0.1, bad], y=values(2, 2))


def test_all_nan_direction_row_is_no_constraint_but_a_partly_nan_row_raises():
    direction = torch.tensor([[1.0, 0.0], [NAN, NAN]], dtype=torch.float64)
    vias = tp.ViaPoints(t=[0.1, 0.2], y=values(2, 2), direction=direction)
    assert torch.isnan(vias.direction[1]).all() and torch.equal(vias.direction[0], direction[0])  # bit for bit: the row [1, 0], kept (dividing by its norm 1 is exact)
    with pytest.raises(ValueError, match="^direction rows must be all finite or all NaN"):
        tp.ViaPoints(t=[0.1, 0.2], y=values(2, 2), direction=[[1.0, NAN], [0.0, 1.0]])


def test_a_partly_nan_velocity_row_frees_that_coordinate_only():
    vias = tp.ViaPoints(t=[0.1], velocity=[[2.0, NAN]])
    assert float(vias.velocity[0, 0]) == 2.0 and math.isnan(float(vias.velocity[0, 1]))


@pytest.mark.parametrize("row", [[0.0, 0.0], [1e-300, 0.0]])
def test_zero_length_direction_raises(row):
    with pytest.raises(ValueError, match="^direction has a zero-length row"):
        tp.ViaPoints(t=[0.1, 0.2], y=values(2, 2), direction=[[1.0, 0.0], row])


def test_a_via_point_may_give_only_a_direction():
    vias = tp.ViaPoints(t=[0.1, 0.2], y=[[NAN, NAN], [1.0, 2.0]], direction=[[0.0, 1.0], [NAN, NAN]])
    assert vias.dim == 2 and torch.isnan(vias.y[0]).all()


# --- direction / velocity, speed, noise -----------------------------------------------------------


def test_direction_and_velocity_are_exclusive_per_via_point():
    with pytest.raises(ValueError, match="direction or a velocity, not both"):
        tp.ViaPoints(t=[0.1, 0.2], y=values(2, 2), direction=[[1.0, 0.0], [NAN, NAN]], velocity=[[0.5, NAN], [NAN, NAN]])
    # on different via-points they coexist
    vias = tp.ViaPoints(t=[0.1, 0.2], y=values(2, 2), direction=[[1.0, 0.0], [NAN, NAN]], velocity=[[NAN, NAN], [0.5, 0.5]])
    assert vias.direction is not None and vias.velocity is not None


@pytest.mark.parametrize("speed", [0.0, -1.0, [1.0, -0.5]])
def test_speed_must_be_positive(speed):
    with pytest.raises(ValueError, match="^speed must be positive"):
        tp.ViaPoints(t=[0.1, 0.2], y=values(2, 2), direction=values(2, 2, seed=1), speed=speed)


def test_speed_broadcasts_to_batch_and_points_or_raises():
    vias = tp.ViaPoints(t=[0.1, 0.2], y=values(3, 2, 2), direction=values(3, 2, 2, seed=1), speed=2.5)
    assert vias.speed.shape == (3, 2) and bool((vias.speed == 2.5).all())
    vias = tp.ViaPoints(t=[0.1, 0.2], y=values(3, 2, 2), direction=values(3, 2, 2, seed=1), speed=[1.0, 2.0])
    torch.testing.assert_close(vias.speed, torch.tensor([[1.0, 2.0]] * 3, dtype=torch.float64), rtol=0, atol=0)
    with pytest.raises(ValueError, match=r"^speed must broadcast to \(\*B, M\) = \(3, 2\)"):
        tp.ViaPoints(t=[0.1, 0.2], y=values(3, 2, 2), direction=values(3, 2, 2, seed=1), speed=[1.0, 2.0, 3.0])


def test_speed_without_direction_raises():
    with pytest.raises(ValueError, match="^speed is given but no direction is"):
        tp.ViaPoints(t=[0.1, 0.2], y=values(2, 2), speed=1.0)


def test_noise_checks():
    vias = tp.ViaPoints(t=[0.1, 0.2], y=values(3, 2, 2), noise=0.01)
    assert vias.noise.shape == (3, 2, 2) and bool((vias.noise == 0.01).all())
    with pytest.raises(ValueError, match="^noise must be non-negative"):
        tp.ViaPoints(t=[0.1, 0.2], y=values(2, 2), noise=-1e-3)
    with pytest.raises(ValueError, match="^noise contains NaN or Inf"):
        tp.ViaPoints(t=[0.1, 0.2], y=values(2, 2), noise=NAN)
    with pytest.raises(ValueError, match=r"^noise must broadcast to \(\*B, M, D\) = \(2, 2\)"):
        tp.ViaPoints(t=[0.1, 0.2], y=values(2, 2), noise=[0.1, 0.2, 0.3])


# --- copies, dtype, repr ----------------------------------------------------------------------------


def test_caller_tensors_are_copied_not_aliased_nor_modified():
    t = torch.tensor([0.1, 0.2], dtype=torch.float64)
    y = values(2, 2)
    direction = torch.tensor([[3.0, 4.0], [NAN, NAN]], dtype=torch.float64)
    t0, y0, d0 = t.clone(), y.clone(), direction.clone()
    vias = tp.ViaPoints(t=t, y=y, direction=direction)
    assert torch.equal(t, t0) and torch.equal(y, y0)  # bit for bit: the inputs themselves, which must stay untouched
    torch.testing.assert_close(direction, d0, equal_nan=True, rtol=0, atol=0)  # not normalised in place
    t += 1.0
    y += 1.0
    direction[0] = 0.0
    torch.testing.assert_close(vias.t, t0, rtol=0, atol=0)
    torch.testing.assert_close(vias.y, y0, rtol=0, atol=0)
    torch.testing.assert_close(vias.direction, d0, equal_nan=True, rtol=0, atol=0)


def test_dtype_follows_the_first_field_and_to_converts_every_field():
    vias = tp.ViaPoints(t=[0.1, 0.2], y=values(2, 2).float(), direction=values(2, 2, seed=1), speed=1.5, noise=0.1)
    assert vias.dtype == torch.float32 and vias.t.dtype == torch.float32 and vias.direction.dtype == torch.float32
    assert vias.speed.dtype == torch.float32 and vias.noise.dtype == torch.float32
    back = vias.to(torch.float64)
    assert back.dtype == torch.float64 and back.t.dtype == torch.float64 and back.speed.dtype == torch.float64
    torch.testing.assert_close(back.y, vias.y.double(), rtol=0, atol=0)
    assert back.zero_acceleration is vias.zero_acceleration


def test_frozen():
    vias = tp.ViaPoints(t=[0.1], y=[[1.0]])
    with pytest.raises(Exception):
        vias.t = torch.zeros(1)


def test_repr():
    vias = tp.ViaPoints(t=[0.1, 0.9], y=values(4, 3, 2, 2), direction=values(4, 3, 2, 2, seed=1))
    assert repr(vias) == "ViaPoints(B=(4, 3), M=2, D=2, y, direction)"
    assert repr(tp.ViaPoints(t=[0.5], velocity=[[1.0]])) == "ViaPoints(B=(), M=1, D=1, velocity)"


# --- what adapt relies on ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def model():
    t = torch.linspace(0, 2, 120, dtype=torch.float64)
    y = torch.stack([torch.sin(3 * t) + 0.3 * t, torch.cos(2.3 * t) - 0.2 * t * t], -1)
    return tp.GPMovementPrimitive(kernel="rbf", noise_floor=1e-3, optimizer_iterations=5).fit([tp.Demonstration(t, y)])


def test_nan_coordinate_is_left_free(model):
    grid = torch.linspace(0, 2, 201, dtype=torch.float64)
    y = torch.tensor([[1.5, NAN], [NAN, 0.7]], dtype=torch.float64)
    t_via = torch.tensor([0.5, 1.4], dtype=torch.float64)
    out = model.adapt(tp.ViaPoints(t=t_via, y=y))
    given = out(t_via)
    # met to the solve's forward error plus the learned mean's rounding at the via-points
    met = solve_tol(out.condition_number(), y.nan_to_num(0.0), n=2) + learned_mean_tol(model, t_via, paths=1)
    assert abs(float(given[0, 0]) - 1.5) < met and abs(float(given[1, 1]) - 0.7) < met
    # a free coordinate alone is exactly the prior: dimension 1 only sees via-point 1, dimension 0 only 0
    only0 = model.adapt(tp.ViaPoints(t=t_via[:1], y=y[:1, :1].expand(1, 2).clone()))(grid)
    only1 = model.adapt(tp.ViaPoints(t=t_via[1:], y=y[1:, 1:].expand(1, 2).clone()))(grid)
    # masked 2-point solve (general path) vs a 1-point one (fast path): both solves' bounds and the
    # learned mean at the via-points evaluated two ways, carried to the grid by the correction's weights
    tol = solve_tol(out.condition_number(), only0, n=2, paths=2) + learned_mean_tol(
        model, t_via, 0, lebesgue_constant(model, t_via, grid))
    torch.testing.assert_close(out(grid)[:, 0], only0[:, 0], rtol=0, atol=tol)
    torch.testing.assert_close(out(grid)[:, 1], only1[:, 1], rtol=0, atol=tol)


def test_per_set_times_equal_a_loop_over_sets(model):
    g = torch.Generator().manual_seed(7)
    # one time in each half, so every set is well posed (a value, a velocity and a zero acceleration
    # at two nearby times would contradict each other: ill-conditioned, and the library warns)
    t_via = torch.stack([0.2 + 0.5 * torch.rand(2, 3, generator=g, dtype=torch.float64),
                         1.3 + 0.5 * torch.rand(2, 3, generator=g, dtype=torch.float64)], -1)
    y = torch.randn(2, 3, 2, 2, generator=g, dtype=torch.float64)
    direction = torch.randn(2, 3, 2, 2, generator=g, dtype=torch.float64)
    grid = torch.linspace(0, 2, 97, dtype=torch.float64)
    adapted = model.adapt(tp.ViaPoints(t=t_via, y=y, direction=direction))
    batched = adapted(grid)
    assert batched.shape == (2, 3, 97, 2)
    assert float(adapted.condition_number().max()) < 1e8
    met = torch.stack([adapted(t_via[i, j])[i, j] for i in range(2) for j in range(3)]).reshape(2, 3, 2, 2)
    cond, k = adapted.condition_number(), adapted.weights.shape[-1]  # K = 6: values, velocities, accelerations
    torch.testing.assert_close(met, y, rtol=0, atol=solve_tol(cond, y, n=k) + learned_mean_tol(model, t_via.reshape(-1), paths=1))
    for i in range(2):
        for j in range(3):
            single = model.adapt(tp.ViaPoints(t=t_via[i, j], y=y[i, j], direction=direction[i, j]))(grid)
            # the same solve batched and alone: both bounds (the mean at the via-points is computed alike)
            torch.testing.assert_close(batched[i, j], single, rtol=0, atol=solve_tol(cond[i, j], single, n=k, paths=2))
