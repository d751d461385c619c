"""The fitting model's exact marginal likelihood with its gradient in closed form, and the L-BFGS
refinement of the hyperparameters on it.

The model is the one :func:`torchpwlfd.primitives.fitting.make_gpytorch_model` builds: GPyTorch's
``ExactGP`` with ``batch_shape = [D]``, zero mean, ``ScaleKernel(RBF | Matern)`` [+
``LinearKernel``] on ``t - center`` and ``FixedNoiseGaussianLikelihood``; every hyperparameter is a
GPyTorch raw parameter with the ``Positive(exp, log)`` constraint, so the raw value is the log of
the hyperparameter. :class:`ExactNegativeMLL` returns the same number as
``-gpytorch.mlls.ExactMarginalLogLikelihood(likelihood, gp)(gp(x), y).sum()`` on that model and its
gradient in those raw parameters (tested against GPyTorch's value and autograd gradient), so
L-BFGS takes the same steps as it does on GPyTorch's objective.

Why by hand: on the `D = 7`, `n = 100` problem of ``fit`` one GPyTorch evaluation with autograd
took 8-9 ms here (its ``AdditiveKernel`` adds the ``LinearKernel``'s low-rank root by
``add_low_rank``, which computes and discards a root decomposition of the stationary part on every
call, and autograd through the Cholesky factor costs three batched matrix products), the same
objective in closed form about a quarter of that: one Cholesky, one inverse from the factor, and
``d(-log p)/d theta = tr((K^-1 - alpha alpha^T) dK/d theta) / 2`` as elementwise reductions.
The Cholesky is linear_operator's ``psd_safe_cholesky`` with GPyTorch's jitter settings, the noise
floor GPyTorch's ``min_fixed_noise`` as ``fit`` sets it, so a nearly singular kernel matrix is
treated as it is in GPyTorch.
"""

from __future__ import annotations

import logging
import math
import warnings

import torch

logger = logging.getLogger(__name__)

__all__ = ["ExactNegativeMLL", "refine_hyperparameters"]

_SQRT = {"matern52": math.sqrt(5.0), "matern32": math.sqrt(3.0), "matern12": 1.0}
# GPyTorch's min_fixed_noise as primitives.fitting.make_gpytorch_model sets it
_MIN_NOISE = {torch.float64: 1e-14, torch.float32: 1e-10}


def _profile_and_lengthscale_derivative(family: str, r: torch.Tensor, lengthscale: torch.Tensor
                                        ) -> tuple[torch.Tensor, torch.Tensor]:
    """``g(r / l)`` and ``dg / dlog l`` for unit output scale: `(D, N, N)` from distances
    ``r`` `(N, N)` (non-negative) and ``lengthscale`` `(D, 1, 1)`; ``dg/dlog l = -u dg/du`` with
    ``u`` the scaled distance."""
    if family == "rbf":
        q = torch.square(r / lengthscale)  # x^2
        g = torch.exp(-0.5 * q)
        return g, q.mul_(g)  # d/dlog l exp(-x^2/2) = x^2 exp(-x^2/2)
    u = (_SQRT[family] / lengthscale) * r
    e = torch.neg(u).exp_()
    if family == "matern52":  # (1 + u + u^2/3) e^-u; -u d/du = u^2 (1 + u) / 3 e^-u
        u1 = u + 1
        g = torch.addcmul(u1, u, u, value=1 / 3).mul_(e)
        return g, torch.square(u).mul_(u1).mul_(e).div_(3)
    if family == "matern32":  # (1 + u) e^-u; -u d/du = u^2 e^-u
        return (u + 1).mul_(e), torch.square(u).mul_(e)
    return e, u.mul_(e)  # matern12: e^-u; -u d/du = u e^-u


class ExactNegativeMLL:
    """``-sum_d log p(y_d | t) / N`` of the fitting model and its gradient in the raw parameters.

    ``-log p(y_d) = (y_d^T K_d^-1 y_d + log det K_d + N log 2 pi) / 2`` with
    ``K_d = s_d g(|t - t'| / l_d) [+ v_d (t - c)(t' - c)] + diag(noise_d)``, and
    ``d(-log p)/d theta = sum((K^-1 - alpha alpha^T) * dK/d theta) / 2``, ``alpha = K^-1 y``.

    Args:
        family: the stationary family (``"rbf"``, ``"matern52"``, ``"matern32"``, ``"matern12"``).
        linear: whether the kernel has a linear part.
        t: `(N,)` training times (seconds); y: `(D, N)` targets; noise: `(D, N)` fixed noise variances.
        center: `()` the time the linear part pivots about (the model's inputs are ``t - center``).

    Calling it with ``raw`` `(P, D)` (rows: log output scale, log lengthscale[, log linear
    variance]; ``P`` = 2 or 3) returns ``(loss, grad)``: a 0-dim tensor and `(P, D)`. Raises
    linear_operator's ``NotPSDError`` where GPyTorch's Cholesky does.
    """

    def __init__(self, family: str, linear: bool, t: torch.Tensor, y: torch.Tensor, noise: torch.Tensor,
                 center: torch.Tensor):
        from linear_operator.utils.cholesky import psd_safe_cholesky  # GPyTorch's Cholesky with jitter

        self.cholesky = psd_safe_cholesky
        self.family, self.linear = family, linear
        x = t - center
        self.r = (x.unsqueeze(-1) - x.unsqueeze(-2)).abs_()  # (N, N)
        self.xx = x.unsqueeze(-1) * x.unsqueeze(-2) if linear else None
        self.x = x
        self.y = y
        self.noise = noise.clamp_min(_MIN_NOISE.get(noise.dtype, 1e-14))
        self.n = t.shape[0]

    def __call__(self, raw: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        value = raw.exp()
        s, lengthscale = value[0][:, None, None], value[1][:, None, None]
        g, dg = _profile_and_lengthscale_derivative(self.family, self.r, lengthscale)
        k_stationary = g.mul_(s)
        k = torch.add(k_stationary, self.xx * value[2][:, None, None]) if self.linear else k_stationary.clone()
        k.diagonal(dim1=-2, dim2=-1).add_(self.noise)
        chol = self.cholesky(k)
        alpha = torch.cholesky_solve(self.y.unsqueeze(-1), chol)  # (D, N, 1)
        half_n = 0.5 / self.n
        logdet = 2 * chol.diagonal(dim1=-2, dim2=-1).log().sum(-1)
        loss = half_n * ((self.y * alpha.squeeze(-1)).sum(-1) + logdet + self.n * math.log(2 * math.pi)).sum()
        w = torch.cholesky_inverse(chol).sub_(alpha * alpha.mT)  # 2 d(-log p)/dK
        grads = [half_n * (w * k_stationary).sum((-2, -1)), half_n * value[0] * (w * dg).sum((-2, -1))]
        if self.linear:  # dK/dlog v = v x x^T: the contraction is x^T W x
            grads.append(half_n * value[2] * ((w @ self.x.unsqueeze(-1)).squeeze(-1) * self.x).sum(-1))
        return loss, torch.stack(grads)


def refine_hyperparameters(family: str, linear: bool, outputscale: torch.Tensor, lengthscale: torch.Tensor,
                           linear_variance: torch.Tensor | None, t: torch.Tensor, y: torch.Tensor,
                           noise: torch.Tensor, center: torch.Tensor, iterations: int
                           ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """Maximise the exact marginal likelihood from the given hyperparameters.

    L-BFGS with the settings ``fit`` used on GPyTorch's objective (strong Wolfe line search,
    ``lr = 1``, ``max_iter = iterations``, ``max_eval = iterations + 5``, ``tolerance_change = 1e-7``)
    on :class:`ExactNegativeMLL` in GPyTorch's raw parameters. A failed evaluation (a matrix not
    positive definite after jitter, a failed line search) ends the run.

    Args:
        family, linear: as :class:`ExactNegativeMLL`.
        outputscale, lengthscale: `(D,)` the start; linear_variance: `(D,)` or None without a linear part.
        t, y, noise, center: the data, as :class:`ExactNegativeMLL`.
        iterations: L-BFGS iterations (> 0).

    Returns:
        ``(outputscale, lengthscale, linear_variance or None)``, `(D,)` each: the best point evaluated.
    """
    objective = ExactNegativeMLL(family, linear, t, y, noise, center)
    rows = [outputscale, lengthscale] + ([linear_variance.clamp_min(1e-12)] if linear else [])
    raw = torch.stack(rows).log().requires_grad_(True)  # GPyTorch's raw parameters: log values
    optimizer = torch.optim.LBFGS([raw], lr=1.0, max_iter=iterations, max_eval=iterations + 5,
                                  tolerance_change=1e-7, line_search_fn="strong_wolfe")
    best = {"loss": math.inf, "raw": raw.detach().clone()}

    def closure():
        with torch.no_grad():
            loss, grad = objective(raw.detach())
        if torch.isfinite(loss):
            if loss.item() < best["loss"]:
                best["loss"] = loss.item()
                best["raw"] = raw.detach().clone()
            raw.grad = grad
        else:  # as GPyTorch's closure in fit did: no gradient, L-BFGS sees zeros and stops
            raw.grad = torch.zeros_like(raw)
        return loss

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # linear_operator's jitter warnings: the jitter is part of the objective
        try:
            optimizer.step(closure)
        except Exception as error:  # a failed line search keeps the best point seen so far
            logger.warning("marginal-likelihood refinement stopped early: %s", error)
    value = best["raw"].exp()
    return value[0], value[1], (value[2] if linear else None)
