"""The Matheron update (torchpwlfd.pathwise.update) through adapt: the closed form, BoTorch, exact
via-points, batch-vs-loop, dtypes and devices; the model is left unchanged."""

from __future__ import annotations

import copy
import math
import warnings

import pytest
import torch

import torchpwlfd as tp
from torchpwlfd.pathwise import pathwise_update

from conftest import cuda_or_skip, rounding_tol, solve_tol

from .common import GRID, T_VIA, Y_VIA, _solved, closed_form, sample_paths_tol


def test_matches_closed_form(model):
    adapted = model.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA))
    reference = closed_form(model, GRID, T_VIA, Y_VIA)
    torch.testing.assert_close(adapted(GRID), reference, rtol=0, atol=_solved(adapted, reference))


def test_noisy_via_points_match_closed_form(model):
    adapted = model.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA, noise=0.01))
    reference = closed_form(model, GRID, T_VIA, Y_VIA, noise=0.01)
    torch.testing.assert_close(adapted(GRID), reference, rtol=0, atol=_solved(adapted, reference))
    # noisy via-points are *not* met exactly
    assert (adapted(T_VIA) - Y_VIA).abs().max() > 1e-4


def test_matches_botorch_gaussian_update(rbf_model):
    """BoTorch's pathwise update on the same (learned) kernel, points and values."""
    from botorch.sampling.pathwise.update_strategies import _gaussian_update_exact

    model = rbf_model
    mean_via, _ = model.predict(T_VIA)
    ours = model.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA)).correction_data(GRID)
    gk = model.kernel_.to_gpytorch()
    x = (T_VIA - model.kernel_.center).reshape(1, -1, 1).expand(2, -1, -1)
    target = ((Y_VIA - model.y_offset) / model.y_scale).T  # standardised, (D, M)
    sample = ((mean_via - model.y_offset) / model.y_scale).T
    path = _gaussian_update_exact(gk, x, target, sample, noise_covariance=None)
    xg = (GRID - model.kernel_.center).reshape(1, -1, 1).expand(2, -1, -1)
    theirs = path(xg).T * model.y_scale  # (T, D) data units
    adapted = model.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA))  # BoTorch solves the same Gram
    torch.testing.assert_close(ours, theirs, rtol=0, atol=_solved(adapted, theirs))


def test_exact_via_points_and_far_field(model):
    t = torch.linspace(0, 3, 150, dtype=torch.float64)
    vias = tp.ViaPoints(t=torch.tensor([0.5], dtype=torch.float64), y=torch.tensor([[2.0, 1.0]], dtype=torch.float64))
    adapted = model.adapt(vias)
    residual = (vias.y - model.predict(vias.t)[0]).abs().max()
    assert (adapted(vias.t) - vias.y).abs().max() < solve_tol(adapted.condition_number(), residual)  # one via-point
    # beyond a few lengthscales the correction vanishes: with one via-point it is k(t, v) / k(v, v) x residual
    ls = float(model.kernel_.lengthscale.max())
    far = t[(t - 0.5).abs() > 6 * ls]
    if far.numel():
        corr = adapted.correction_data(far).abs().max()
        decay = (model.kernel_(far, vias.t) / model.kernel_(vias.t, vias.t)).abs().max()
        assert corr <= decay * residual * (1 + solve_tol(adapted.condition_number()))


def test_fixed_points_keep_the_prior(model):
    """Residual-0 via-points (the goal) stay where the prior was while the start moves."""
    goal_t = torch.tensor([3.0], dtype=torch.float64)
    goal = model.predict(goal_t)[0]
    t_v = torch.tensor([0.0, 3.0], dtype=torch.float64)
    y_v = torch.cat([torch.tensor([[1.5, -1.0]], dtype=torch.float64), goal])
    out = model.adapt(tp.ViaPoints(t=t_v, y=y_v))(t_v)
    adapted = model.adapt(tp.ViaPoints(t=t_v, y=y_v))
    torch.testing.assert_close(out[1], goal[0], rtol=0, atol=_solved(adapted, y_v, paths=1))  # the solve's residual
    torch.testing.assert_close(out[0], y_v[0], rtol=0, atol=_solved(adapted, y_v, paths=1))


@pytest.mark.parametrize("batch", [(), (4,), (2, 3)])
def test_batch_equals_loop(model, batch):
    g = torch.Generator().manual_seed(3)
    y = Y_VIA + 0.3 * torch.randn(*batch, 3, 2, generator=g, dtype=torch.float64)
    # directions turned from the learned ones (random ones against a very smooth prior make the
    # solve ill-conditioned, and then batch and loop agree only to cond(G) x eps)
    d = model.predict_derivative(T_VIA, 1) + 0.3 * torch.randn(*batch, 3, 2, generator=g, dtype=torch.float64)
    y.view(-1, 2)[1] = float("nan")  # a masked entry in one set only
    batched = model.adapt(tp.ViaPoints(t=T_VIA, y=y, direction=d))(GRID)
    assert batched.shape == (*batch, 301, 2)
    flat_y, flat_d = y.reshape(-1, 3, 2), d.reshape(-1, 3, 2)
    loop = torch.stack([model.adapt(tp.ViaPoints(t=T_VIA, y=flat_y[i], direction=flat_d[i]))(GRID)
                        for i in range(flat_y.shape[0])])
    # the same solves batched or one by one: each within c * K * eps * cond of its result
    adapted = model.adapt(tp.ViaPoints(t=T_VIA, y=y, direction=d))
    torch.testing.assert_close(batched.reshape(-1, 301, 2), loop, rtol=0, atol=_solved(adapted, loop))


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_per_set_times_and_samples_batch_equals_loop(model, dtype):
    """Five sets with their own times and four sample paths: all at once equals one by one. The two
    differ in rounding only: the sample paths at the via-points (15 times in one call vs 3) and the
    via solve. float32 runs the same comparison under the same formula at float32's eps (the model
    converted: the demonstrations' solve in float32 too)."""
    if dtype != torch.float64:
        model = copy.deepcopy(model).to(dtype)
    g = torch.Generator().manual_seed(4)
    t_v = torch.sort(0.2 + 2.6 * torch.rand(5, 3, generator=g, dtype=torch.float64), -1).values.to(dtype)
    y_v = torch.randn(5, 3, 2, generator=g, dtype=torch.float64).to(dtype)
    grid = GRID.to(dtype)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # float32: set 1's close via times (cond ~1e6) warn that they are met loosely
        batched = model.adapt(tp.ViaPoints(t=t_v, y=y_v), n_samples=4, generator=torch.Generator().manual_seed(9))(grid)
        assert batched.shape == (4, 5, 301, 2)
        for i in range(5):
            one = model.adapt(tp.ViaPoints(t=t_v[i], y=y_v[i]), n_samples=4, generator=torch.Generator().manual_seed(9))
            single = one(grid)
            adapted = model.adapt(tp.ViaPoints(t=t_v[i], y=y_v[i]))  # the same Gram, the samples' too
            # both solves' c K eps cond |y| (sum of the two) + the paths' rounding at the via-points
            # carried to the grid (sample_paths_tol). Measured on an AVX-512 EPYC, worst set: float64
            # rbf 3.3e-10 of 8.9e-7, matern52 1.6e-8 of 4.2e-5; float32 rbf 0.21 of 518, matern52 22.7
            # of 2.4e4 (every set at most 1e-3 of its bound in both dtypes). The float64 bound is
            # still 1e-6 of the O(0.1-1) a real bug (other sample paths, a set's times mixed up) moves it.
            tol = _solved(adapted, single) + sample_paths_tol(model, one, t_v[i], grid)
            torch.testing.assert_close(batched[:, i], single, rtol=0, atol=tol)


def test_learned_mean_on_a_seen_grid_is_reused(model):
    adapted = model.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA))
    adapted(GRID)
    state = model.posterior_state()
    cached = state.mean_on_grid(GRID)
    assert state.mean_on_grid(GRID.clone()) is cached


def test_pathwise_update_function_closed_form():
    g = torch.Generator().manual_seed(6)
    a = torch.randn(5, 5, generator=g, dtype=torch.float64)
    full = a @ a.T + 5 * torch.eye(5, dtype=torch.float64)
    gram, cross = full[:2, :2], full[2:, :2]
    prior = torch.randn(3, generator=g, dtype=torch.float64)
    prior_obs = torch.randn(2, generator=g, dtype=torch.float64)
    obs = torch.randn(2, generator=g, dtype=torch.float64)
    out = pathwise_update(prior, prior_obs, obs, cross, gram, noise=torch.full((2,), 0.1, dtype=torch.float64), jitter=0.0)
    noisy = gram + 0.1 * torch.eye(2, dtype=torch.float64)
    expected = prior + cross @ torch.linalg.solve(noisy, obs - prior_obs)
    # Cholesky vs LU of the same 2 x 2 system: both solves' forward-error bounds
    torch.testing.assert_close(out, expected, rtol=0, atol=solve_tol(torch.linalg.cond(noisy), expected, n=2, paths=2))


def test_adapt_does_not_change_the_model(model):
    before = {k: v.clone() for k, v in model.state_dict().items() if isinstance(v, torch.Tensor)}
    y = Y_VIA.clone()
    t = T_VIA.clone()
    model.adapt(tp.ViaPoints(t=t, y=y), n_samples=2, generator=torch.Generator().manual_seed(0))(GRID)
    after = model.state_dict()
    for k, v in before.items():
        assert torch.equal(v, after[k]), k  # identity: adapt must not write the model's tensors
    assert torch.equal(y, Y_VIA) and torch.equal(t, T_VIA)  # identity: the inputs are not written


def test_float32_in_float32_out(model):
    adapted = model.adapt(tp.ViaPoints(t=T_VIA.float(), y=Y_VIA.float()))
    out = adapted(GRID.float())
    assert out.dtype == torch.float32
    # computed in the model's float64 from float32 times: off by the times' rounding (slope x eps32 x |t|)
    # and the result's own (eps32 x |y|)
    exact = adapted(GRID)
    slope = adapted.derivative(GRID, 1).abs().max()
    f32 = torch.float32
    torch.testing.assert_close(out.double(), exact, rtol=0, atol=rounding_tol(exact, f32) + rounding_tol(slope * GRID.abs().max(), f32))


def test_gpu_matches_cpu(model):
    device = cuda_or_skip()
    gpu = tp.GPMovementPrimitive(kernel=model.kernel_.spec, noise_floor=1e-3)
    gpu.load_state_dict(model.state_dict())
    gpu = gpu.to(device)
    out = gpu.adapt(tp.ViaPoints(t=T_VIA.to(device), y=Y_VIA.to(device)))(GRID.to(device))
    assert out.device.type == "cuda"
    expected = model.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA))  # another device's rounding: both solves' bounds
    torch.testing.assert_close(out.cpu(), expected(GRID), rtol=0, atol=_solved(expected, expected(GRID)))
    assert math.isfinite(float(out.sum()))
