"""Correction kernels (torchpwlfd.pathwise.correction_kernels): the posterior kernel against a re-fitted
GP, a user's GPyTorch kernel."""

from __future__ import annotations

import torch

import torchpwlfd as tp

from conftest import rounding_tol

from .common import GRID, T_VIA, Y_VIA, _solved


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
