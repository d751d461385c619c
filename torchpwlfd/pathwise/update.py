"""The Matheron update: a prior corrected by the via-point residuals through the correction
kernel, ``h_post = h_prior + k_c(t, t_o) [k_c(t_o, t_o) + Sigma]^-1 (y_o - h_prior(t_o))``."""

from __future__ import annotations

import math

import torch

from torchpwlfd._validation import as_float_tensor
from torchpwlfd.pathwise.solve import check_misfit, cholesky, jitter_term

__all__ = ["pathwise_update", "apply_correction", "block_diagonal"]


def pathwise_update(
    prior: torch.Tensor,
    prior_at_observations: torch.Tensor,
    observations: torch.Tensor,
    cross_covariance: torch.Tensor,
    gram: torch.Tensor,
    noise: torch.Tensor | None = None,
    jitter: float = 0.0,
) -> torch.Tensor:
    """The Matheron update, as a tensor function.

    ``h_post = h_prior + K_to (K_oo + Sigma)^-1 (y_o - h_prior(t_o))``

    Args:
        prior: `(*batch, T)` prior values on the grid.
        prior_at_observations: `(*batch, M)` prior at the observation points.
        observations: `(*batch, M)` observed values ``y_o``.
        cross_covariance: `(*batch, T, M)` ``k_c(t, t_o)``.
        gram: `(*batch, M, M)` ``k_c(t_o, t_o)``.
        noise: `(*batch, M)` observation noise variances (default 0).
        jitter: added to the diagonal relative to its mean, ``jitter x mean_i G_ii`` (converted
            to the one meaning of jitter by :func:`~torchpwlfd.pathwise.solve.jitter_term`); by
            default none, and a factorisation that fails gets adaptive jitter (``psd_safe_cholesky``).

    Returns:
        `(*batch, T)` the corrected values.
    """
    named = {"prior": prior, "prior_at_observations": prior_at_observations, "observations": observations,
             "cross_covariance": cross_covariance, "gram": gram, **({} if noise is None else {"noise": noise})}
    named = {k: as_float_tensor(v, k) for k, v in named.items()}
    dtype = torch.promote_types(named["prior"].dtype, named["gram"].dtype)
    device = named["gram"].device
    for k, v in named.items():
        if v.device != device:
            raise ValueError(f"{k} is on {v.device} but gram is on {device}")
        if v.dim() < (2 if k in ("gram", "cross_covariance") else 1):
            raise ValueError(f"{k} has too few dimensions: shape {tuple(v.shape)}")
    prior, prior_at_observations, observations, cross_covariance, gram = (
        named[k].to(dtype) for k in ("prior", "prior_at_observations", "observations", "cross_covariance", "gram"))
    m, t = gram.shape[-1], prior.shape[-1]
    expect = {"prior_at_observations": m, "observations": m, "noise": m}
    for k, size in expect.items():
        if k in named and named[k].shape[-1] != size:
            raise ValueError(f"{k} must have last dimension M = {size} (gram is {m} x {m}), got shape {tuple(named[k].shape)}")
    if gram.shape[-2] != m or cross_covariance.shape[-2:] != (t, m):
        raise ValueError(f"gram must be (*batch, M, M) and cross_covariance (*batch, T, M) = (..., {t}, {m}), got "
                         f"{tuple(gram.shape)} and {tuple(cross_covariance.shape)}")
    if noise is not None:
        noise = named["noise"].to(dtype)
        if (noise < 0).any():
            raise ValueError("noise must be non-negative (variances)")
    if not (math.isfinite(jitter) and jitter >= 0):
        raise ValueError(f"jitter must be a finite non-negative number, got {jitter}")
    diag = gram.diagonal(dim1=-2, dim2=-1)
    extra = jitter_term(diag, jitter, relative_to="mean")  # this function's documented jitter, converted there
    if noise is not None:
        extra = extra + noise
    system = gram + torch.diag_embed(extra)
    try:
        chol = cholesky(system)
    except RuntimeError as error:  # linear_operator's NotPSDError
        raise ValueError(f"gram (+ noise) must be symmetric positive definite: {error}") from None
    residual = observations - prior_at_observations
    weights = torch.cholesky_solve(residual.unsqueeze(-1), chol)
    check_misfit(system, weights.squeeze(-1), residual)
    return prior + (cross_covariance @ weights).squeeze(-1)


BLOCK_LIMIT = 1 << 23  # elements of the block-diagonal cross-covariance kept for one GEMM


def block_diagonal(cross: torch.Tensor) -> torch.Tensor | None:
    """``cross (D, T, K)`` -> `(D K, T D)` with ``[(d, k), (t, d')] = cross[d, t, k] delta_dd'``.

    One GEMM against it writes `(B, T, D)` trajectories in their final layout (no permuted copy of
    the large output); None where it would be large (then einsum is used).
    """
    d, t, k = cross.shape
    if d * k * t * d > BLOCK_LIMIT:
        return None
    out = cross.new_zeros(d, k, t, d)
    index = torch.arange(d, device=cross.device)
    out[index, :, :, index] = cross.transpose(-1, -2)
    return out.reshape(d * k, t * d)


def apply_correction(cross: torch.Tensor, weights: torch.Tensor, prior: torch.Tensor, blocks: torch.Tensor | None) -> torch.Tensor:
    """``prior + sum_k cross[..., d, t, k] weights[..., d, k]`` as `(..., T, D)`."""
    if weights.dim() == 2 and cross.dim() == 3 and prior.dim() == 2:  # one set: (D, T, K) x (D, K)
        return torch.baddbmm(prior.T.unsqueeze(-1), cross, weights.unsqueeze(-1)).squeeze(-1).T
    if blocks is not None and cross.dim() == 3 and prior.dim() == 2:
        d, t, k = cross.shape
        batch = weights.shape[:-2]
        flat = weights.reshape(-1, d * k)
        return torch.addmm(prior.reshape(-1), flat, blocks).view(*batch, t, d)
    out = torch.einsum("...dtk,...dk->...td", cross, weights)
    return out.add_(prior)  # out has every batch dimension; the prior broadcasts into it
