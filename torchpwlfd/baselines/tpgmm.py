"""Task-parameterized Gaussian mixture model with Gaussian mixture regression (TP-GMM + GMR).

The standard formulation of Calinon, "A tutorial on task-parameterized movement learning and
retrieval" (Intelligent Service Robotics, 2016):

1. Each demonstration `k` is observed in `P` frames ``(A_j, b_j)``; datapoint ``(t, x)`` is
   expressed in every frame as ``X^(j) = (t, A_j^-1 (x - b_j))`` (time is not transformed).
2. One mixture of `C` components is learned over all frames *jointly* by EM: shared priors
   ``pi_c``, per frame ``(mu_c^(j), Sigma_c^(j))``, with responsibilities
   ``h_c,n ∝ pi_c prod_j N(X_n^(j) | mu_c^(j), Sigma_c^(j))``. Initialisation splits time into `C`
   equal bins (Calinon's time-based initialisation); a small diagonal regularisation keeps the
   covariances positive definite.
3. For new frames, each component's local Gaussians are mapped to the world with the augmented
   ``A~ = blockdiag(1, A_j)``, ``b~ = (0, b_j)`` and multiplied:
   ``Sigma_c = (sum_j (A~ Sigma_c^(j) A~^T)^-1)^-1``,
   ``mu_c = Sigma_c sum_j (A~ Sigma_c^(j) A~^T)^-1 (A~ mu_c^(j) + b~)``.
4. Gaussian mixture regression on time gives the reproduced trajectory
   ``x(t) = sum_c h_c(t) (mu_c^x + Sigma_c^xt (Sigma_c^tt)^-1 (t - mu_c^t))``,
   ``h_c(t) ∝ pi_c N(t | mu_c^t, Sigma_c^tt)``.

The model needs demonstrations in *varied* frames to learn which frame matters when (low local
variance = relevant frame). From one demonstration both frames look equally certain everywhere,
and the product averages two incompatible reproductions: that failure is the method's.
"""

from __future__ import annotations

import logging
import math
from typing import Any, Sequence

import torch

from torchpwlfd._validation import as_float_tensor
from torchpwlfd.baselines.frames import Frame, TaskParameterizedMethod, gaussian_product

__all__ = [
    "TaskParameterizedGMM",
    "time_based_initialization",
    "fit_task_parameterized_gmm",
    "gaussian_log_density",
    "gaussian_mixture_regression",
]

logger = logging.getLogger(__name__)

_EPS = 10 * torch.finfo(torch.float64).eps


def gaussian_log_density(x: torch.Tensor, means: torch.Tensor, covariances: torch.Tensor) -> torch.Tensor:
    """``log N(x_n | mu_c, Sigma_c)`` for every point and component.

    Args:
        x: `(*batch, N, E)` points.
        means: `(*batch, C, E)`.
        covariances: `(*batch, C, E, E)` positive definite.

    Returns:
        `(*batch, C, N)`.
    """
    chol = torch.linalg.cholesky(covariances)
    diff = x.unsqueeze(-3) - means.unsqueeze(-2)  # (*batch, C, N, E)
    z = torch.linalg.solve_triangular(chol, diff.transpose(-1, -2), upper=False)  # (*batch, C, E, N)
    half_log_det = torch.log(torch.diagonal(chol, dim1=-2, dim2=-1)).sum(-1)  # (*batch, C)
    e = x.shape[-1]
    return -0.5 * (z * z).sum(-2) - half_log_det.unsqueeze(-1) - 0.5 * e * math.log(2 * math.pi)


def time_based_initialization(
    data: torch.Tensor, n_components: int, regularization: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Split the time axis (column 0) into ``n_components`` equal bins; one Gaussian per bin.

    Args:
        data: `(P, N, E)` datapoints in each of `P` frames, column 0 is time.
        n_components: `C`.
        regularization: `(P, E)` added to each covariance's diagonal.

    Returns:
        ``(priors (C,), means (P, C, E), covariances (P, C, E, E))``.

    Raises:
        ValueError: a time bin holds fewer than 2 points (too many components for the data).
    """
    time = data[0, :, 0].contiguous()
    edges = torch.linspace(float(time.min()), float(time.max()), n_components + 1, dtype=data.dtype, device=data.device)
    bins = torch.bucketize(time, edges[1:-1], right=True)
    priors, means, covariances = [], [], []
    for c in range(n_components):
        members = data[:, bins == c, :]  # (P, n_c, E)
        if members.shape[1] < 2:
            raise ValueError(
                f"n_components = {n_components} is too many: time bin {c} holds {members.shape[1]} point(s)"
            )
        mean = members.mean(1)
        diff = members - mean.unsqueeze(1)
        cov = diff.transpose(-1, -2) @ diff / members.shape[1] + torch.diag_embed(regularization)
        priors.append(members.shape[1] / data.shape[1])
        means.append(mean)
        covariances.append(cov)
    return (
        data.new_tensor(priors),
        torch.stack(means, 1),
        torch.stack(covariances, 1),
    )


def fit_task_parameterized_gmm(
    data: torch.Tensor,
    priors: torch.Tensor,
    means: torch.Tensor,
    covariances: torch.Tensor,
    regularization: torch.Tensor,
    *,
    max_iter: int = 300,
    tol: float = 1e-6,
) -> dict[str, Any]:
    """Expectation-maximisation of a mixture shared by `P` frames (Calinon 2016).

    E-step ``h_c,n = pi_c prod_j N(X_n^(j)|mu_c^(j),Sigma_c^(j)) / sum_i (...)``; M-step
    ``pi_c = sum_n h_c,n / N``, ``mu_c^(j) = sum_n h_c,n X_n^(j) / sum_n h_c,n``,
    ``Sigma_c^(j) = sum_n h_c,n (X_n^(j)-mu)(X_n^(j)-mu)^T / sum_n h_c,n + diag(reg_j)``.
    With `P = 1` this is ordinary EM for a full-covariance GMM.

    Args:
        data: `(P, N, E)` datapoints in every frame.
        priors, means, covariances: the initial `(C,)`, `(P, C, E)`, `(P, C, E, E)`.
        regularization: `(P, E)` diagonal regularisation of the covariances.
        max_iter: largest number of EM iterations.
        tol: stop when the mean log-likelihood per datapoint changes by less than this.

    Returns:
        dict with ``priors``, ``means``, ``covariances``, ``log_likelihood`` (mean per datapoint,
        at the last E-step), ``n_iter`` and ``converged``.
    """
    n = data.shape[1]
    reg = torch.diag_embed(regularization).unsqueeze(1)  # (P, 1, E, E)
    previous = -math.inf
    log_likelihood = -math.inf
    converged = False
    iteration = 0
    for iteration in range(1, max_iter + 1):
        log_joint = torch.log(priors).unsqueeze(-1) + gaussian_log_density(data, means, covariances).sum(0)
        log_norm = torch.logsumexp(log_joint, dim=0)  # (N,)
        log_likelihood = float(log_norm.mean())
        resp = torch.exp(log_joint - log_norm)  # (C, N)
        weight = resp.sum(-1) + _EPS  # (C,)
        priors = weight / n
        means = (resp @ data) / weight.unsqueeze(-1)  # (P, C, E)
        diff = data.unsqueeze(1) - means.unsqueeze(2)  # (P, C, N, E)
        covariances = (resp.unsqueeze(-1) * diff).transpose(-1, -2) @ diff / weight[:, None, None] + reg
        if abs(log_likelihood - previous) < tol:
            converged = True
            break
        previous = log_likelihood
    if not converged:
        logger.info("TP-GMM EM stopped after %d iterations without reaching tol=%g", iteration, tol)
    return dict(
        priors=priors,
        means=means,
        covariances=covariances,
        log_likelihood=log_likelihood,
        n_iter=iteration,
        converged=converged,
    )


def gaussian_mixture_regression(
    priors: Any,
    means: Any,
    covariances: Any,
    x: Any,
    input_dims: Sequence[int] = (0,),
) -> tuple[torch.Tensor, torch.Tensor]:
    """Gaussian mixture regression: the conditional mean and covariance of the other dimensions.

    ``E[y|x] = sum_c h_c(x) (mu_c^y + Sigma_c^yx (Sigma_c^xx)^-1 (x - mu_c^x))``,
    ``h_c(x) ∝ pi_c N(x | mu_c^x, Sigma_c^xx)``; the covariance is the mixture's
    ``sum_c h_c (Sigma_c^y|x + m_c m_c^T) - E[y|x] E[y|x]^T``.

    Args:
        priors: `(C,)` mixture weights.
        means: `(C, E)`.
        covariances: `(C, E, E)`.
        x: `(T, I)` inputs (or `(T,)` when there is one input dimension).
        input_dims: the `I` dimensions conditioned on (default: dimension 0, time).

    Returns:
        ``(mean (T, E - I), covariance (T, E - I, E - I))``.

    Raises:
        ValueError: shapes that disagree or bad ``input_dims``.
    """
    priors = as_float_tensor(priors, "priors", dtype=torch.float64)
    means = as_float_tensor(means, "means", dtype=torch.float64)
    covariances = as_float_tensor(covariances, "covariances", dtype=torch.float64)
    x = as_float_tensor(x, "x", dtype=torch.float64)
    if means.dim() != 2 or priors.shape != means.shape[:1] or covariances.shape != (*means.shape, means.shape[1]):
        raise ValueError(
            "priors, means, covariances must have shapes (C,), (C, E), (C, E, E); got "
            f"{tuple(priors.shape)}, {tuple(means.shape)}, {tuple(covariances.shape)}"
        )
    e = means.shape[1]
    inputs = list(input_dims)
    if not inputs or len(set(inputs)) != len(inputs) or any(not 0 <= i < e for i in inputs) or len(inputs) >= e:
        raise ValueError(f"input_dims must be distinct dimensions in [0, {e}) leaving at least one output, got {inputs}")
    outputs = [i for i in range(e) if i not in inputs]
    if x.dim() == 1:
        x = x.unsqueeze(-1)
    if x.dim() != 2 or x.shape[1] != len(inputs):
        raise ValueError(f"x must have shape (T, {len(inputs)}), got {tuple(x.shape)}")
    ii = torch.tensor(inputs, device=means.device)
    oo = torch.tensor(outputs, device=means.device)
    mu_i, mu_o = means[:, ii], means[:, oo]
    s_ii = covariances[:, ii][:, :, ii]
    s_oi = covariances[:, oo][:, :, ii]
    s_oo = covariances[:, oo][:, :, oo]
    log_h = torch.log(priors).unsqueeze(-1) + gaussian_log_density(x, mu_i, s_ii)  # (C, T)
    h = torch.softmax(log_h, dim=0)
    gain = torch.linalg.solve(s_ii, s_oi.transpose(-1, -2)).transpose(-1, -2)  # (C, O, I)
    cond_mean = mu_o.unsqueeze(1) + (x.unsqueeze(0) - mu_i.unsqueeze(1)) @ gain.transpose(-1, -2)  # (C, T, O)
    cond_cov = s_oo - gain @ s_oi.transpose(-1, -2)  # (C, O, O)
    mean = (h.unsqueeze(-1) * cond_mean).sum(0)
    second = (h[..., None, None] * (cond_cov.unsqueeze(1) + cond_mean.unsqueeze(-1) * cond_mean.unsqueeze(-2))).sum(0)
    covariance = second - mean.unsqueeze(-1) * mean.unsqueeze(-2)
    return mean, covariance


class TaskParameterizedGMM(TaskParameterizedMethod):
    """TP-GMM learned by EM over all frames jointly, reproduced by product of Gaussians + GMR.

    Args:
        n_components: `C`, the number of Gaussians (shared by the frames).
        reg_covar: diagonal regularisation added to every covariance, in squared data units;
            ``None`` (default) uses ``1e-4`` times each dimension's variance in that frame, so
            the model does not depend on the units of the data.
        max_iter: largest number of EM iterations.
        tol: EM stops when the mean log-likelihood per datapoint changes by less than ``tol``.

    After :meth:`fit`: ``priors_`` `(C,)`, ``means_`` `(P, C, 1 + D)`, ``covariances_``
    `(P, C, 1 + D, 1 + D)` in each frame's local coordinates (column 0 is time in seconds),
    ``converged_``, ``n_iter_``, ``log_likelihood_``.
    """

    name = "tp-gmm"

    def __init__(self, n_components: int = 10, reg_covar: float | None = None, max_iter: int = 300, tol: float = 1e-6):
        super().__init__()
        if isinstance(n_components, bool) or not isinstance(n_components, int) or n_components < 1:
            raise ValueError(f"n_components must be a positive int, got {n_components!r}")
        if reg_covar is not None and not reg_covar >= 0:
            raise ValueError(f"reg_covar must be non-negative or None, got {reg_covar!r}")
        if isinstance(max_iter, bool) or not isinstance(max_iter, int) or max_iter < 1:
            raise ValueError(f"max_iter must be a positive int, got {max_iter!r}")
        if not tol >= 0:
            raise ValueError(f"tol must be non-negative, got {tol!r}")
        self.n_components = n_components
        self.reg_covar = reg_covar
        self.max_iter = max_iter
        self.tol = tol

    def _regularization(self, data: torch.Tensor) -> torch.Tensor:
        if self.reg_covar is not None:
            return data.new_full(data.shape[::2], float(self.reg_covar))
        variance = data.var(dim=1, unbiased=False)  # (P, E)
        return 1e-4 * torch.where(variance > 0, variance, 1.0)

    def _fit(self, positions: torch.Tensor, t: torch.Tensor, frames: list[list[Frame]]) -> None:
        local = self._local_data(positions, frames)  # (P, K, N, D)
        p, k, n, _ = local.shape
        time = t.expand(p, k, n).unsqueeze(-1)
        data = torch.cat([time, local], dim=-1).reshape(p, k * n, -1)
        self.fit_data(data)

    def fit_data(self, data: torch.Tensor) -> "TaskParameterizedGMM":
        """EM on datapoints already expressed in every frame.

        Args:
            data: `(P, N, E)` datapoints, column 0 time (seconds), the rest local coordinates.

        Returns:
            ``self`` (the fitted parameters; :meth:`adapt` also needs :meth:`fit`'s bookkeeping,
            so use this directly only for the mixture itself).
        """
        data = as_float_tensor(data, "data", dtype=torch.float64)
        if data.dim() != 3 or data.shape[-1] < 2:
            raise ValueError(f"data must have shape (P, N, E) with E >= 2, got {tuple(data.shape)}")
        reg = self._regularization(data)
        priors, means, covariances = time_based_initialization(data, self.n_components, reg)
        result = fit_task_parameterized_gmm(
            data, priors, means, covariances, reg, max_iter=self.max_iter, tol=self.tol
        )
        self.priors_ = result["priors"]
        self.means_ = result["means"]
        self.covariances_ = result["covariances"]
        self.log_likelihood_ = result["log_likelihood"]
        self.n_iter_ = result["n_iter"]
        self.converged_ = result["converged"]
        return self

    def global_mixture(self, frames: Sequence[Frame]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The mixture over ``(t, x)`` in world coordinates for new frames (step 3 above).

        Args:
            frames: `P` frames, in training order.

        Returns:
            ``(priors (C,), means (C, 1 + D), covariances (C, 1 + D, 1 + D))``.
        """
        transformed_means, transformed_covs = [], []
        for j, frame in enumerate(frames):
            a = torch.block_diag(frame.rotation.new_ones(1, 1), frame.rotation)
            b = torch.cat([frame.origin.new_zeros(1), frame.origin])
            transformed_means.append(self.means_[j] @ a.T + b)
            transformed_covs.append(a @ self.covariances_[j] @ a.T)
        mean, cov = gaussian_product(torch.stack(transformed_means), torch.stack(transformed_covs))
        return self.priors_, mean, cov

    def _adapt(self, frames: list[Frame], t: torch.Tensor) -> torch.Tensor:
        priors, means, covariances = self.global_mixture(frames)
        mean, _ = gaussian_mixture_regression(priors, means, covariances, t.unsqueeze(-1))
        return mean
