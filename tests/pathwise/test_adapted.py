"""AdaptedPrimitive and Adapter as modules (buffers, conversions), and the defects of issue 13:
a user kernel's variance, warnings at the user's line, concurrent adaptation, evaluation outside
the demonstrated range."""

from __future__ import annotations

import sys
import threading
import warnings

import pytest
import torch

import torchpwlfd as tp
from conftest import learned_mean_tol, solve_tol

F64 = torch.float64


def curve(t: torch.Tensor) -> torch.Tensor:
    return torch.stack([torch.sin(3 * t) + 0.3 * t, torch.cos(2.3 * t) - 0.2 * t * t], -1)


@pytest.fixture(scope="module")
def model():
    t = torch.linspace(0, 3, 200, dtype=F64)
    return tp.GPMovementPrimitive(kernel="rbf", noise_floor=1e-3).fit([tp.Demonstration(t, curve(t))])


T_VIA = torch.tensor([0.3, 1.4, 2.7], dtype=F64)
Y_VIA = torch.tensor([[0.9, 0.5], [0.2, -0.4], [1.0, -1.9]], dtype=F64)
GRID = torch.linspace(0, 3, 150, dtype=F64)


def float32_tol(model, adapted, grid: torch.Tensor) -> float:
    """What float32 numerics can promise against float64: the learned mean's rounding in float32
    (``k(t, X) alpha`` cancels from ~|k||alpha| to O(1)) plus the via solve's ``n eps cond |y|``.
    ``learned_mean_tol`` takes eps from the grid's dtype: float32's here (it was scaled by
    eps32 / eps64 a second time, a bound of 1e8 that nothing could fail; measured rbf 8.2e-4
    against 0.17 now)."""
    mean = learned_mean_tol(model, grid.float(), paths=1)
    return mean + solve_tol(adapted.condition_number(), model.y_scale.max() * 10, torch.float32, n=3)


def test_adapted_primitive_keeps_its_tensors_as_buffers(model):
    adapted = model.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA))
    state = adapted.state_dict()
    assert {"weights", "weights_data", "residual", "chol", "via_times", "via_orders", "via_active"} <= set(state)
    torch.testing.assert_close(state["via_times"], T_VIA, rtol=0, atol=0)  # stored, not computed
    reference = adapted(GRID)
    low = model.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA)).to(torch.float32)
    assert low.weights.dtype == torch.float32 and low.chol.dtype == torch.float32
    out = low(GRID)  # a float64 grid: the module now computes in float32, and says so
    assert out.dtype == torch.float32
    assert float((out.double() - reference).abs().max()) <= float32_tol(model, adapted, GRID)
    assert model.train_t.dtype == F64  # the shared model was not converted
    back = low.double()
    assert back(GRID).dtype == F64 and back.weights.dtype == F64
    assert float((back(GRID) - reference).abs().max()) <= float32_tol(model, adapted, GRID)


def test_adapter_keeps_its_tensors_as_buffers(model):
    adapter = model.adapter(T_VIA, GRID)
    assert {"t", "t_via", "weights", "prior_grid", "prior_obs"} <= set(adapter.state_dict())
    reference = adapter.update(Y_VIA)
    low = model.adapter(T_VIA, GRID).to(torch.float32)
    assert low.weights.dtype == torch.float32
    out = low.update(Y_VIA.float())
    assert out.dtype == torch.float32
    assert float((out.double() - reference).abs().max()) <= float32_tol(model, model.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA)), GRID)
    y_nan = Y_VIA.clone()
    y_nan[1, 0] = float("nan")  # the fallback adapts on the converted posterior
    assert low.update(y_nan.float()).dtype == torch.float32


def test_variance_with_a_user_gpytorch_kernel_is_the_closed_form(model):
    """``k(t, t) - k(t, t_v) K^-1 k(t_v, t)`` of the user's kernel on raw times, in data units
    (the kernel is the correction's prior covariance of the data). The oracle writes the periodic
    kernel ``exp(-2 sin^2(pi |t - t'| / p) / l)`` (GPyTorch divides by l, not l^2) out with direct differences (GPyTorch's own
    distance, ``sqrt(x^2 - 2 x x' + x'^2)``, rounds to ~eps x^2 / |x - x'| near the via-points)."""
    import gpytorch

    user = gpytorch.kernels.PeriodicKernel().double()
    adapted = model.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA), kernel=user)
    var = adapted.variance(GRID)
    assert var.shape == (GRID.shape[0], 2)
    lengthscale, period = float(user.lengthscale), float(user.period_length)

    def k(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        return torch.exp(-2 * torch.sin(torch.pi * (a[:, None] - b[None, :]).abs() / period) ** 2 / lengthscale)

    k_vv, k_tv = k(T_VIA, T_VIA), k(GRID, T_VIA)
    closed = 1.0 - (k_tv * torch.linalg.solve(k_vv, k_tv.T).T).sum(-1)  # (T,), k(t, t) = 1
    # two backward-stable evaluations of the same solve on values of size k(t, t) = 1
    tol = solve_tol(torch.linalg.cond(k_vv), 1.0, n=3, paths=2)
    torch.testing.assert_close(var, closed.clamp_min(0)[:, None].expand(-1, 2), rtol=0, atol=tol)


def _one_call_warns(fn) -> list[warnings.WarningMessage]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fn()
    return [w for w in caught if issubclass(w.category, UserWarning)]


def test_warnings_point_at_the_users_line(model):
    """An ill-conditioned solve (float32, via-points 2 ms apart with different values: cond ~1e6,
    met to ~0.1 std), an ill-conditioned Adapter and an evaluation outside the range warn at the
    calling line of this file, however deep in the library the warning is raised."""
    import copy

    low = copy.deepcopy(model).to(torch.float32)
    t_close = torch.tensor([1.0, 1.002, 1.004], dtype=torch.float32)
    close = tp.ViaPoints(t=t_close, y=torch.tensor([[0.0, 0.0], [1.0, 1.0], [0.0, 0.0]], dtype=torch.float32))
    line = _one_call_warns.__code__.co_firstlineno  # any line of this file will do for the file check
    for fn in (lambda: low.adapt(close),
               lambda: low.adapter(t_close, GRID.float()),
               lambda: model.predict(torch.linspace(0, 4, 10, dtype=F64)),
               lambda: model.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA))(torch.linspace(-1, 3, 10, dtype=F64))):
        caught = _one_call_warns(fn)
        assert caught, "expected a warning"
        assert all(w.filename == __file__ for w in caught), [(w.filename, w.lineno) for w in caught]
        assert all(w.lineno > line for w in caught)


def test_outside_the_range_warns_unless_extrapolating(model):
    outside = torch.linspace(-0.5, 3.5, 20, dtype=F64)
    with pytest.warns(UserWarning, match=r"beyond the demonstrated range \[0, 3\]"):
        model.predict(outside)
    with pytest.warns(UserWarning, match="beyond the demonstrated range"):
        model.predict_derivative(outside)
    with pytest.warns(UserWarning, match="beyond the demonstrated range"):
        model.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA))(outside)
    assert not _one_call_warns(lambda: model.predict(outside, extrapolate=True))
    assert not _one_call_warns(lambda: model.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA), extrapolate=True)(outside))
    assert not _one_call_warns(lambda: model.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA))(GRID))


def test_concurrent_adaptations_equal_sequential_ones(model):
    """4 threads x 200 adaptations of one model (shared caches: factors, grids, the last grid)."""
    g = torch.Generator().manual_seed(5)
    times = [torch.sort(torch.rand(3, generator=g, dtype=F64) * 3).values for _ in range(12)]  # > 8 cached
    grids = [GRID, model.train_t, torch.linspace(0, 3, 77, dtype=F64), torch.linspace(0.5, 2.5, 91, dtype=F64),
             torch.linspace(0, 2, 60, dtype=F64), torch.linspace(1, 3, 64, dtype=F64)]  # > 4 cached grids
    jobs = [(times[i % 12], torch.randn(3, 2, generator=g, dtype=F64), grids[i % 6])
            for i in range(800)]
    fresh = tp.GPMovementPrimitive(kernel="rbf", noise_floor=1e-3)
    fresh.load_state_dict(model.state_dict())
    expected = [fresh.adapt(tp.ViaPoints(t=t, y=y))(grid) for t, y, grid in jobs]
    shared = tp.GPMovementPrimitive(kernel="rbf", noise_floor=1e-3)
    shared.load_state_dict(model.state_dict())
    results: list = [None] * len(jobs)
    errors: list = []

    def work(start: int) -> None:
        try:
            for i in range(start, len(jobs), 4):
                t, y, grid = jobs[i]
                results[i] = shared.adapt(tp.ViaPoints(t=t, y=y))(grid)
        except Exception as error:  # reported below with the thread's traceback lost: keep the type
            errors.append(error)

    threads = [threading.Thread(target=work, args=(k,)) for k in range(4)]
    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # switch threads as often as possible: races show up, not by luck
    try:
        for th in threads:
            th.start()
        for th in threads:
            th.join()
    finally:
        sys.setswitchinterval(interval)
    assert not errors, errors
    for i, (got, want) in enumerate(zip(results, expected)):
        t, y, grid = jobs[i]
        # a cached factor or a prepared grid vs a fresh evaluation: the same solve rounded two ways
        tol = solve_tol(1e4, y.abs().max() + 2, n=3, paths=2) + learned_mean_tol(model, grid)
        assert float((got - want).abs().max()) <= tol, i
