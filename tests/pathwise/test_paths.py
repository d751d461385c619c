"""Posterior sample paths (torchpwlfd.pathwise.paths): Monte-Carlo moments, every path meets the via-points."""

from __future__ import annotations

import torch

import torchpwlfd as tp

from conftest import rounding_tol, solve_tol

from .common import T_VIA, Y_VIA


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
