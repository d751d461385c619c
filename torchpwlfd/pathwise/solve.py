"""The via-point solve ``[k_c(t_o, t_o) + Sigma]^-1 r`` and its accuracy check, written once for
every path that adapts (the general masked solve, the complete-value case, cached factors, the
:class:`~torchpwlfd.pathwise.Adapter`'s precomputed inverse)."""

from __future__ import annotations

import warnings

import torch

from torchpwlfd._validation import warn_at_caller

__all__ = ["jitter_term", "cholesky", "misfit", "check_misfit", "well_conditioned", "solve_weights"]

# A solve that misses its via-points by more than this fraction of the data's standard deviation
# (standardised units) warns.
MISFIT_WARNING = 1e-3


def jitter_term(diag: torch.Tensor, jitter: float, *, relative_to: str = "entry") -> torch.Tensor:
    """What ``jitter`` adds to the diagonal `(*, K)` of a Gram matrix: the one meaning of jitter.

    ``jitter`` is a fraction of the Gram matrix's own diagonal: each entry ``G_ii`` gets
    ``jitter x |G_ii|`` (``relative_to="entry"``, what adaptation's ``jitter=`` means), so
    values and derivative observations of different scales are regularised alike.
    :func:`~torchpwlfd.pathwise.pathwise_update` documents its argument relative to the mean
    diagonal; it is converted here, in this one place (``relative_to="mean"``: ``jitter x
    mean_i G_ii`` for every entry), and gives the same numbers as before.
    """
    if relative_to == "entry":
        return jitter * diag.abs()
    if relative_to == "mean":
        return jitter * diag.mean(-1, keepdim=True).expand_as(diag)
    raise ValueError(f"relative_to must be 'entry' or 'mean', got {relative_to!r}")


def cholesky(matrix: torch.Tensor) -> torch.Tensor:
    """Lower Cholesky factor; a matrix that is not numerically positive definite gets adaptive
    jitter (linear_operator's ``psd_safe_cholesky``). A fixed relative jitter would perturb every
    solution by ~jitter x cond(G), so only failed factorisations get any."""
    try:
        return torch.linalg.cholesky(matrix)
    except torch.linalg.LinAlgError:
        from linear_operator.utils.cholesky import psd_safe_cholesky

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return psd_safe_cholesky(matrix, max_tries=6)


def misfit(gram: torch.Tensor, weights: torch.Tensor, residual: torch.Tensor) -> torch.Tensor:
    """``G w - r``: how far the solved weights `(*, K, C)` miss the residuals `(*, K, C)`."""
    if gram.dim() == 3 and weights.dim() == 3 and weights.shape[0] == gram.shape[0]:
        return torch.baddbmm(residual, gram, weights, beta=-1)  # one set: one fused product
    return torch.matmul(gram, weights).sub_(residual)


def check_misfit(gram: torch.Tensor, weights: torch.Tensor, residual: torch.Tensor, active: torch.Tensor | None = None) -> float:
    """Warn when ``weights (*, D, K)`` do not reproduce ``residual (*, D, K)`` on the active
    observations; returns the worst miss relative to ``max(1, |r|)``.

    ``G w - r`` on the active observations is exactly how far the adapted path misses its
    via-points (standardised units: a fraction of the data's standard deviation), whether from
    ill-conditioning, the jitter a failed factorisation needed, or float32. One host transfer
    where every observation is met (the common case). The warning points at the user's line.
    """
    if residual.numel() == 0:
        return 0.0
    miss = misfit(gram, weights.unsqueeze(-1), residual.unsqueeze(-1)).squeeze(-1)
    if active is not None:
        miss = torch.where(active, miss, 0.0)
        residual = torch.where(active, residual, 0.0)
    worst = torch.linalg.vector_norm(miss, float("inf")).item()
    if worst <= MISFIT_WARNING:
        return worst
    worst = worst / max(1.0, torch.linalg.vector_norm(residual, float("inf")).item())
    if not worst <= MISFIT_WARNING:
        hint = "; adapt in float64" if weights.dtype != torch.float64 else ""
        warn_at_caller(
            f"via-points are met only to {worst:.2g} of the data's standard deviation in {weights.dtype}: the "
            f"via-point Gram matrix is ill-conditioned; space them further apart or give them noise{hint} "
            "(see condition_number())")
    return worst


def well_conditioned(gram: torch.Tensor) -> bool:
    """``cond(G) x eps < 1e-9`` for every matrix: then any values are met to better than 1e-9 of
    their size and a cached factor need not be re-checked; small Grams only (one SVD each)."""
    if gram.shape[-1] > 64:
        return False
    return float(torch.linalg.cond(gram).max()) * torch.finfo(gram.dtype).eps < 1e-9


def solve_weights(gram: torch.Tensor, residual: torch.Tensor, active: torch.Tensor | None, noise: torch.Tensor | None,
                  jitter: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``[G + Sigma]^-1 residual`` with inactive observations masked out.

    Args:
        gram: `(*, D, K, K)` ``k_c(t_o, t_o)``.
        residual: `(*, D, K)` targets minus the prior at the observations.
        active: `(*, D, K)` which observations constrain the path; None: all of them.
        noise: `(*, D, K)` observation noise variances, or None.
        jitter: relative diagonal jitter, ``jitter x |G_ii|`` (:func:`jitter_term`; 0: none
            unless a factorisation fails).

    Returns:
        the weights `(*, D, K)`, the Cholesky factor `(*, D, K, K)` and the system matrix it
        factors (for later checks of new residuals). Inactive rows and columns are the identity
        and their residuals zero, so batches with different patterns share one batched solve.
    """
    if active is None and jitter == 0.0:
        system = gram if noise is None else gram + torch.diag_embed(noise)
        r = residual
    else:
        system = gram
        diag = gram.diagonal(dim1=-2, dim2=-1)
        extra = jitter_term(diag, jitter)
        if noise is not None:
            extra = extra + noise
        if active is not None:
            both = active.unsqueeze(-1) & active.unsqueeze(-2)
            system = torch.where(both, gram, torch.zeros((), dtype=gram.dtype, device=gram.device))
            extra = torch.where(active, extra, torch.ones_like(diag))
            r = torch.where(active, residual, torch.zeros_like(residual))
        else:
            r = residual
        system = system + torch.diag_embed(extra)
    chol = cholesky(system)
    weights = torch.cholesky_solve(r.unsqueeze(-1), chol).squeeze(-1)
    check_misfit(system, weights, r, active)
    return weights, chol, system
