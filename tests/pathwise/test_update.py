"""Pathwise adaptation: closed form, BoTorch, re-fitted GP, Monte-Carlo, batch-vs-loop, invariants."""

from __future__ import annotations

import math

import pytest
import torch

import torchpwlfd as tp
from torchpwlfd.pathwise import build_observations, pathwise_update

from conftest import cuda_or_skip, learned_mean_tol, lebesgue_constant, rounding_tol, solve_tol


def curve(t: torch.Tensor) -> torch.Tensor:
    return torch.stack([torch.sin(3 * t) + 0.3 * t, torch.cos(2.3 * t) + 0.4 * torch.sin(5 * t) - 0.2 * t * t], -1)


@pytest.fixture(scope="module", params=["rbf", "matern52"])
def model(request):
    t = torch.linspace(0, 3, 150, dtype=torch.float64)
    demo = tp.Demonstration(t, curve(t))
    return tp.GPMovementPrimitive(kernel=request.param, noise_floor=1e-3).fit([demo])


@pytest.fixture(scope="module")
def rbf_model():
    t = torch.linspace(0, 3, 150, dtype=torch.float64)
    return tp.GPMovementPrimitive(kernel="rbf", noise_floor=1e-3).fit([tp.Demonstration(t, curve(t))])


T_VIA = torch.tensor([0.4, 1.5, 2.6], dtype=torch.float64)
Y_VIA = torch.tensor([[0.9, 0.5], [0.2, -0.4], [1.0, -1.9]], dtype=torch.float64)
GRID = torch.linspace(0, 3, 301, dtype=torch.float64)


def closed_form(model, t, t_via, y_via, noise=0.0):
    """Independent Matheron update with the learned kernel, by explicit cholesky_solve, data units."""
    k = model.kernel_
    mean_grid, _ = model.predict(t)
    mean_via, _ = model.predict(t_via)
    out = []
    for d in range(model.n_dims):
        s2 = model.y_scale[d] ** 2
        kvv = s2 * k(t_via, t_via)[d]
        ktv = s2 * k(t, t_via)[d]
        chol = torch.linalg.cholesky(kvv + torch.eye(len(t_via), dtype=t.dtype) * noise)
        w = torch.cholesky_solve((y_via[:, d] - mean_via[:, d]).unsqueeze(-1), chol)
        out.append(mean_grid[:, d] + (ktv @ w).squeeze(-1))
    return torch.stack(out, -1)


def _solved(adapted, reference, paths: int = 2, mean_at=None) -> float:
    """Ours against an independent solve of the same via-point Gram (size M, condition number
    ``adapted.condition_number()``): each is off by c * M * eps * cond * |result|, together by the sum.
    ``mean_at``: ``(model, t_via, grid, order)`` where the two also evaluate the learned mean at the
    via-points in different ways, whose rounding the correction carries to the grid."""
    dtype = reference.dtype if isinstance(reference, torch.Tensor) else torch.float64
    tol = solve_tol(adapted.condition_number(), reference, dtype, n=adapted.weights.shape[-1], paths=paths)
    if mean_at is not None:
        model, t_via, grid, order = mean_at
        spread = 1.0 if grid is None else lebesgue_constant(model, t_via, grid)
        tol += learned_mean_tol(model, t_via, order, spread, paths=2)
    return tol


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


def test_posterior_kernel_mean_equals_refitted_gp(rbf_model):
    """With k_c = posterior kernel, the corrected mean = GP on demos + via-points, same hyperparameters."""
    model = rbf_model
    adapted = model.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA, noise=1e-8 * model.y_scale**2), kernel="posterior")
    k = model.kernel_
    via_std = ((Y_VIA - model.y_offset) / model.y_scale).T
    x = torch.cat([model.train_t, T_VIA])
    y = torch.cat([model.train_y, via_std], -1)
    noise = torch.cat([model.train_noise, torch.full((2, 3), 1e-8, dtype=torch.float64)], -1)
    kxx = k(x, x) + torch.diag_embed(noise)
    alpha = torch.cholesky_solve(y.unsqueeze(-1), torch.linalg.cholesky(kxx))
    refit = (k(GRID, x) @ alpha).squeeze(-1).T * model.y_scale + model.y_offset
    # both means are N-term sums k(t, x) alpha whose terms (|k| |alpha| ~ 1e9: alpha of a Gram with
    # cond ~ 1e10) cancel to O(1); backward stability (Higham Thm. 10.4) bounds each path's error by
    # c * N * eps * sum |k| |alpha|, in practice c * sqrt(N) * eps * ... (Higham & Mary 2019)
    magnitude = ((k(GRID, x).abs() @ alpha.abs()).squeeze(-1).T * model.y_scale).max()
    torch.testing.assert_close(adapted(GRID), refit, rtol=0, atol=rounding_tol(magnitude, n=x.shape[0], paths=2,
                                                                                probabilistic=True))
    # and its variance is the re-fitted GP's variance, ~0 at the via-points: k(t, t) - v^T v cancels
    # from the prior variance (|v|^2 <= k(t, t)), an N-term sum rounded to c * N * eps of it
    prior_variance = (k.diag(GRID).T * model.y_scale**2).max()
    exact = model.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA), kernel="posterior")
    assert exact.variance(T_VIA).max() < rounding_tol(prior_variance, n=x.shape[0])
    v = torch.linalg.solve_triangular(torch.linalg.cholesky(kxx), k(x, GRID), upper=False)
    refit_var = (k.diag(GRID) - v.pow(2).sum(-2)).T * model.y_scale**2
    torch.testing.assert_close(adapted.variance(GRID), refit_var.clamp_min(0), rtol=0,
                               atol=rounding_tol(prior_variance, n=x.shape[0], paths=2))


def test_monte_carlo_moments_match_exact_posterior(rbf_model):
    """Posterior-kernel corrected samples ~ GP posterior given demos + via-points (Matheron's rule)."""
    model = rbf_model
    s = 3000
    vias = tp.ViaPoints(t=T_VIA, y=Y_VIA)
    samples = model.adapt(vias, n_samples=s, generator=torch.Generator().manual_seed(7), kernel="posterior",
                          n_features=512)
    t = torch.tensor([0.1, 1.0, 2.0, 2.9], dtype=torch.float64)
    paths = samples(t)  # (S, T, D)
    exact = model.adapt(vias, kernel="posterior")
    mean = exact(t)
    var = exact.variance(t)
    se_mean = (var / s).sqrt()
    # 5 standard errors; plus rounding of the prior variance where the exact variance rounds to ~0
    assert torch.all((paths.mean(0) - mean).abs() < 5 * se_mean + rounding_tol(model.predict(t)[1], n=model.train_t.shape[0] + 3))
    # sample covariance between grid points vs exact posterior covariance, per dimension
    k = model.kernel_
    x = torch.cat([model.train_t, T_VIA])
    noise = torch.cat([model.train_noise, torch.full((2, 3), 1e-10, dtype=torch.float64)], -1)
    chol = torch.linalg.cholesky(k(x, x) + torch.diag_embed(noise))
    v = torch.linalg.solve_triangular(chol, k(x, t), upper=False)
    cov = (k(t, t) - v.transpose(-1, -2) @ v) * model.y_scale.pow(2)[:, None, None]  # (D, T, T)
    centred = paths - paths.mean(0)
    sample_cov = torch.einsum("sid,sjd->dij", centred, centred) / (s - 1)
    dvar = cov.diagonal(dim1=-2, dim2=-1)
    se_cov = ((dvar.unsqueeze(-1) * dvar.unsqueeze(-2) + cov**2) / s).sqrt()
    assert torch.all((sample_cov - cov).abs() < 5 * se_cov + rounding_tol(model.predict(t)[1], n=x.shape[0]))  # as above


def test_every_sample_path_meets_exact_via_points(model):
    """Met to the solve's forward error, eps * cond * M of the residual's scale. The posterior
    kernel's Gram is a Schur complement (prior variance minus what the N dense demonstrations
    explain, ~1e-7 of it here): rounded to ~ sqrt(N) * eps of the prior variance, i.e. relative to
    itself by that over the posterior variance, which multiplies its condition number."""
    vias = tp.ViaPoints(t=T_VIA, y=Y_VIA)
    n = model.train_t.shape[0]
    prior_over_posterior = float((model.kernel_.diag(T_VIA).T * model.y_scale**2 / model.predict(T_VIA)[1]).max())
    for kernel, amplification in (("learned", 1.0), ("posterior", prior_over_posterior * n ** 0.5)):
        adapted = model.adapt(vias, n_samples=16, generator=torch.Generator().manual_seed(1), kernel=kernel)
        paths = adapted(T_VIA)
        assert paths.shape == (16, 3, 2)
        residual = (Y_VIA - adapted.prior(T_VIA)).abs().max()  # what the correction has to move
        assert (paths - Y_VIA).abs().max() < solve_tol(adapted.condition_number() * amplification, residual, n=3)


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


def test_per_set_times_and_samples_batch_equals_loop(model):
    g = torch.Generator().manual_seed(4)
    t_v = torch.sort(0.2 + 2.6 * torch.rand(5, 3, generator=g, dtype=torch.float64), -1).values
    y_v = torch.randn(5, 3, 2, generator=g, dtype=torch.float64)
    batched = model.adapt(tp.ViaPoints(t=t_v, y=y_v), n_samples=4, generator=torch.Generator().manual_seed(9))(GRID)
    assert batched.shape == (4, 5, 301, 2)
    for i in range(5):
        single = model.adapt(tp.ViaPoints(t=t_v[i], y=y_v[i]), n_samples=4, generator=torch.Generator().manual_seed(9))(GRID)
        adapted = model.adapt(tp.ViaPoints(t=t_v[i], y=y_v[i]))  # the same Gram, the samples' too
        torch.testing.assert_close(batched[:, i], single, rtol=0, atol=_solved(adapted, single))


def test_adapter_matches_adapt(model):
    adapter = model.adapter(T_VIA, GRID)
    g = torch.Generator().manual_seed(5)
    for _ in range(3):
        y = Y_VIA + 0.2 * torch.randn(3, 2, generator=g, dtype=torch.float64)
        expected = model.adapt(tp.ViaPoints(t=T_VIA, y=y))  # the same Gram, factored once by the Adapter
        torch.testing.assert_close(adapter.update(y), expected(GRID), rtol=0, atol=_solved(expected, expected(GRID)))
    y = Y_VIA.clone()
    y[0, 1] = float("nan")  # a missing detection falls back to the exact masked update
    expected = model.adapt(tp.ViaPoints(t=T_VIA, y=y))
    torch.testing.assert_close(adapter.update(y), expected(GRID), rtol=0, atol=_solved(expected, expected(GRID)))
    batch = Y_VIA.expand(6, 3, 2)
    assert adapter.update(batch).shape == (6, 301, 2)
    with_dir = model.adapter(T_VIA, GRID, direction=True)
    d = torch.tensor([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]], dtype=torch.float64)
    expected = model.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA, direction=d))
    torch.testing.assert_close(with_dir.update(Y_VIA, direction=d), expected(GRID), rtol=0,
                               atol=_solved(expected, expected(GRID)))


def test_adapter_with_sample_paths_matches_adapt(model):
    """An Adapter with ``n_samples`` corrects the same paths on every update: each equals
    ``adapt`` with those paths (same seed), for values, batches, NaN fallbacks and directions."""
    def paths_adapt(vias, seed):
        return model.adapt(vias, n_samples=4, generator=torch.Generator().manual_seed(seed), n_features=64)(GRID)

    def agree(ours, vias, seed):  # the same paths and the same Gram: the two solves' bounds
        reference = paths_adapt(vias, seed)
        torch.testing.assert_close(ours, reference, rtol=0, atol=_solved(model.adapt(vias), reference))

    adapter = model.adapter(T_VIA, GRID, n_samples=4, generator=torch.Generator().manual_seed(11), n_features=64)
    g = torch.Generator().manual_seed(5)
    for _ in range(3):
        y = Y_VIA + 0.2 * torch.randn(3, 2, generator=g, dtype=torch.float64)
        out = adapter.update(y)
        assert out.shape == (4, 301, 2)
        agree(out, tp.ViaPoints(t=T_VIA, y=y), 11)
    assert float((out[0] - out[1]).abs().max()) > 1e-3  # distinct paths
    batch = Y_VIA + 0.1 * torch.randn(5, 3, 2, generator=g, dtype=torch.float64)
    agree(adapter.update(batch), tp.ViaPoints(t=T_VIA, y=batch), 11)
    y = Y_VIA.clone()
    y[1, 0] = float("nan")  # the fallback keeps the adapter's paths
    agree(adapter.update(y), tp.ViaPoints(t=T_VIA, y=y), 11)
    d = torch.tensor([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]], dtype=torch.float64)
    with_dir = model.adapter(T_VIA, GRID, direction=True, n_samples=4, generator=torch.Generator().manual_seed(3),
                             n_features=64)
    agree(with_dir.update(Y_VIA, direction=d), tp.ViaPoints(t=T_VIA, y=Y_VIA, direction=d), 3)


def test_learned_mean_on_a_seen_grid_is_reused(model):
    adapted = model.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA))
    adapted(GRID)
    state = model.posterior_state()
    cached = state.mean_on_grid(GRID)
    assert state.mean_on_grid(GRID.clone()) is cached


def test_user_gpytorch_kernel(rbf_model):
    import gpytorch

    model = rbf_model
    user = gpytorch.kernels.ScaleKernel(gpytorch.kernels.RBFKernel()).double()
    user.base_kernel.lengthscale = 0.3
    user.outputscale = 2.0
    adapted = model.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA), kernel=user)
    # the same kernel written as a TimeKernel gives the closed form
    # (with the hyperparameters GPyTorch really holds: 0.3 was stored through float32, 4e-8 off)
    outputscale, lengthscale = (float(p.detach()) for p in (user.outputscale, user.base_kernel.lengthscale))
    tk = tp.kernels.TimeKernel("rbf", torch.full((2,), outputscale, dtype=torch.float64),
                               torch.full((2,), lengthscale, dtype=torch.float64))
    mean_grid, _ = model.predict(GRID)
    mean_via, _ = model.predict(T_VIA)
    expected = []
    for d in range(2):
        w = torch.linalg.solve(tk(T_VIA, T_VIA)[d], Y_VIA[:, d] - mean_via[:, d])
        expected.append(mean_grid[:, d] + tk(GRID, T_VIA)[d] @ w)
    expected = torch.stack(expected, -1)
    # GPyTorch's squared distances round to eps * |t|^2 / lengthscale^2 of k: a few ulps at these times
    torch.testing.assert_close(adapted(GRID), expected, rtol=0, atol=_solved(adapted, expected) + rounding_tol(
        expected, n=int(float(GRID.abs().max()) ** 2 / lengthscale**2), paths=2))
    # derivative observations through autograd match the closed-form derivative kernel
    d_v = torch.tensor([[1.0, 0.0], [float("nan")] * 2, [0.0, 1.0]], dtype=torch.float64)
    a = model.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA, direction=d_v), kernel=user)
    vel = a.derivative(T_VIA, 1)
    torch.testing.assert_close(vel[[0, 2]], 2 * model.mean_speed_ * d_v[[0, 2]], rtol=0,  # met: as with our kernels
                               atol=_solved(a, vel, paths=1, mean_at=(model, T_VIA, None, 1)))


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
        assert torch.equal(v, after[k]), k
    assert torch.equal(y, Y_VIA) and torch.equal(t, T_VIA)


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


def test_observation_layout(model):
    obs = build_observations(model, tp.ViaPoints(t=T_VIA, y=Y_VIA, direction=torch.ones(3, 2, dtype=torch.float64)))
    assert obs.orders.tolist() == [0, 0, 0, 1, 1, 1, 2, 2, 2]
    assert obs.active.shape == (2, 9) and bool(obs.active.all())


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


def test_condition_number_is_reported(model):
    adapted = model.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA.expand(4, 3, 2)))
    cond = adapted.condition_number()
    assert cond.shape == (4, 2)
    k = model.kernel_(T_VIA, T_VIA)
    # the smallest singular value, computed two ways, is relatively accurate to ~ eps * cond
    torch.testing.assert_close(cond[0], torch.linalg.cond(k), rtol=solve_tol(cond, n=3, paths=2), atol=0)
