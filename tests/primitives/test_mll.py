"""The closed-form marginal likelihood used by ``fit`` against GPyTorch's own: value and gradient
of ``ExactMarginalLogLikelihood`` on the model ``fit`` builds, and L-BFGS on both objectives."""

from __future__ import annotations

import math
import warnings

import pytest
import torch

import torchpwlfd as tp
from torchpwlfd._mll import ExactNegativeMLL, refine_hyperparameters
from torchpwlfd.kernels import TimeKernel, parse_spec
from torchpwlfd.primitive import _make_gpytorch_model

pytestmark = pytest.mark.usefixtures("one_torch_thread")

F64 = torch.float64
EPS = torch.finfo(F64).eps
SPECS = ["rbf", "matern52", "matern32", "matern12", "rbf+linear", "matern52+linear"]


def _problem(spec: str, n: int = 60, d: int = 3, noise_level: float = 1e-3):
    """Standardised targets of a smooth curve with heteroscedastic noise, and a kernel near them."""
    g = torch.Generator().manual_seed(3)
    t = torch.linspace(0.0, 3.0, n, dtype=F64)
    phase = torch.rand(d, 1, generator=g, dtype=F64)
    y = torch.sin(2.0 * t + 3 * phase) + 0.4 * t * phase + 0.05 * torch.randn(d, n, generator=g, dtype=F64)
    y = (y - y.mean(-1, keepdim=True)) / y.std(-1, keepdim=True)
    noise = noise_level * (1 + torch.rand(d, n, generator=g, dtype=F64))
    _, linear = parse_spec(spec)
    kernel = TimeKernel(spec, torch.tensor([0.8, 1.1, 0.6], dtype=F64), torch.tensor([0.4, 0.7, 1.3], dtype=F64),
                        torch.tensor([0.2, 0.05, 0.4], dtype=F64) if linear else None, t.mean())
    return t, y, noise, kernel


def _gpytorch_loss_and_grad(kernel: TimeKernel, t, y, noise):
    """GPyTorch's ``-ExactMarginalLogLikelihood(...).sum()`` with the settings ``fit`` used, and its
    autograd gradient in the raw parameters, as rows (log output scale, log lengthscale[, log v])."""
    import gpytorch

    gp = _make_gpytorch_model(kernel, t, y, noise)
    gp.train()
    gp.likelihood.train()
    mll = gpytorch.mlls.ExactMarginalLogLikelihood(gp.likelihood, gp)
    with warnings.catch_warnings(), gpytorch.settings.max_cholesky_size(100_000), gpytorch.settings.min_fixed_noise(
            float_value=1e-10, double_value=1e-14, half_value=1e-4):
        warnings.simplefilter("ignore")
        loss = -mll(gp(gp.train_inputs[0]), gp.train_targets).sum()
    loss.backward()
    named = dict(gp.covar_module.named_parameters())
    scaled = "kernels.0." if kernel.linear else ""
    rows = [named[f"{scaled}raw_outputscale"].grad.reshape(-1), named[f"{scaled}base_kernel.raw_lengthscale"].grad.reshape(-1)]
    if kernel.linear:
        rows.append(named["kernels.1.raw_variance"].grad.reshape(-1))
    return loss.detach(), torch.stack(rows)


def _raw(kernel: TimeKernel) -> torch.Tensor:
    rows = [kernel.outputscale, kernel.lengthscale] + ([kernel.linear_variance] if kernel.linear else [])
    return torch.stack(rows).log()


def _tolerance(kernel: TimeKernel, t, noise) -> float:
    """Cholesky-based solves and log-determinants have forward error ``O(n eps cond(K))`` relative to
    the per-point terms of the (1/n-normalised) objective, which are O(1) here."""
    gram = kernel(t, t) + torch.diag_embed(noise)
    return t.shape[0] * EPS * float(torch.linalg.cond(gram).max())


@pytest.mark.parametrize("spec", SPECS)
def test_value_and_gradient_equal_gpytorch(spec):
    t, y, noise, kernel = _problem(spec)
    family, linear = parse_spec(spec)
    expected_loss, expected_grad = _gpytorch_loss_and_grad(kernel, t, y, noise)
    loss, grad = ExactNegativeMLL(family, linear, t, y, noise, kernel.center)(_raw(kernel))
    tol = _tolerance(kernel, t, noise)
    assert tol < 1e-6  # the check says something: the problem is well enough conditioned
    assert abs(float(loss - expected_loss)) <= tol * max(1.0, abs(float(expected_loss)))
    assert float((grad - expected_grad).abs().max()) <= tol * max(1.0, float(expected_grad.abs().max()))
    # and the gradient is not trivially zero: the start is away from the optimum
    assert float(expected_grad.abs().max()) > 1e-3


def test_gradient_matches_finite_differences_on_an_ill_conditioned_problem():
    """Noise 1e-9 (cond(K) up to ~1e9, where the bound against GPyTorch above is loose): the
    closed-form gradient against central differences of the value."""
    t, y, noise, kernel = _problem("matern52+linear", noise_level=1e-9)
    objective = ExactNegativeMLL("matern52", True, t, y, noise, kernel.center)
    raw = _raw(kernel)
    loss, grad = objective(raw)
    h = 1e-4
    numeric = torch.zeros_like(raw)
    for i in range(raw.shape[0]):
        for j in range(raw.shape[1]):
            step = torch.zeros_like(raw)
            step[i, j] = h
            numeric[i, j] = (objective(raw + step)[0] - objective(raw - step)[0]) / (2 * h)
    assert torch.isfinite(loss)
    # truncation h^2 = 1e-8 relative to the gradient's scale, plus the values' rounding
    # (eps |loss| cond(K)-amplified, divided by h): 1e-4 relative (measured 5e-6)
    assert float((grad - numeric).abs().max()) <= 1e-4 * float(grad.abs().max())


def test_lbfgs_on_the_closed_form_follows_lbfgs_on_gpytorch():
    """The same L-BFGS settings on GPyTorch's objective (the parameters fit used to optimise) reach
    the same hyperparameters: the objectives agree to ~1e-12, and over 5 smooth iterations L-BFGS
    amplifies that by the Hessian's condition number at most (here < 1e4), far below 1e-6."""
    import gpytorch

    t, y, noise, kernel = _problem("matern52+linear")
    out = refine_hyperparameters("matern52", True, kernel.outputscale, kernel.lengthscale, kernel.linear_variance,
                                 t, y, noise, kernel.center, 5)
    gp = _make_gpytorch_model(kernel, t, y, noise)
    gp.train()
    gp.likelihood.train()
    mll = gpytorch.mlls.ExactMarginalLogLikelihood(gp.likelihood, gp)
    optimizer = torch.optim.LBFGS(list(gp.covar_module.parameters()), lr=1.0, max_iter=5, max_eval=10,
                                  tolerance_change=1e-7, line_search_fn="strong_wolfe")

    def closure():
        optimizer.zero_grad()
        with gpytorch.settings.max_cholesky_size(100_000), gpytorch.settings.min_fixed_noise(
                float_value=1e-10, double_value=1e-14, half_value=1e-4):
            loss = -mll(gp(gp.train_inputs[0]), gp.train_targets).sum()
        loss.backward()
        return loss

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        optimizer.step(closure)
    reference = TimeKernel.from_gpytorch(gp.covar_module, "matern52+linear", kernel.center)
    for ours, theirs in zip(out, (reference.outputscale, reference.lengthscale, reference.linear_variance)):
        torch.testing.assert_close(ours, theirs, rtol=1e-6, atol=0)
    # the run moved the hyperparameters (else the comparison says nothing)
    assert float((out[1] / kernel.lengthscale - 1).abs().max()) > 1e-2


def test_refinement_increases_the_likelihood_on_every_dimension():
    """The objective is a sum of independent per-dimension terms; the best point is kept, so the
    refined total is never worse than the start, and on this problem every dimension improves."""
    t, y, noise, kernel = _problem("rbf")
    objective = ExactNegativeMLL("rbf", False, t, y, noise, kernel.center)
    start, _ = objective(_raw(kernel))
    s, l, _ = refine_hyperparameters("rbf", False, kernel.outputscale, kernel.lengthscale, None, t, y, noise,
                                     kernel.center, 20)
    refined, grad = objective(torch.stack([s, l]).log())
    assert float(refined) < float(start) - 1e-2
    for d in range(y.shape[0]):
        one = ExactNegativeMLL("rbf", False, t, y[d:d + 1], noise[d:d + 1], kernel.center)
        before, _ = one(_raw(kernel)[:, d:d + 1])
        after, _ = one(torch.stack([s, l]).log()[:, d:d + 1])
        assert float(after) < float(before)


def test_fit_refinement_improves_the_likelihood_of_its_start():
    """fit with 20 L-BFGS iterations against the same fit without refinement, on all training points."""
    t = torch.linspace(0, 2, 120, dtype=F64)
    y = torch.stack([torch.sin(3 * t), torch.cos(2 * t) + 0.3 * t], -1)
    fixed = tp.GPMovementPrimitive(kernel="matern52", optimizer_iterations=0).fit([tp.Demonstration(t, y)])
    refined = tp.GPMovementPrimitive(kernel="matern52", optimizer_iterations=20).fit([tp.Demonstration(t, y)])
    k0, k1 = fixed.kernel_, refined.kernel_
    objective = ExactNegativeMLL("matern52", False, fixed.train_t, fixed.train_y, fixed.train_noise, k0.center)
    before, _ = objective(_raw(k0))
    after, _ = objective(_raw(k1))
    assert float(after) < float(before)
    assert math.isfinite(float(after))
