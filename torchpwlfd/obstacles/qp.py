"""A batched non-negative quadratic program: the dual of the clearance constraints.

    minimise  1/2 lam^T Q lam - r^T lam   subject to  lam >= 0,

for `N` independent small problems at once (`Q (N, C, C)` positive semi-definite, `C` a few
dozen at most). Solved by the primal active-set method of Lawson and Hanson (1974, NNLS
chapter 23, written for the quadratic form) behind a few steps of block principal pivoting
(Judice and Pires, 1994), which usually ends it in two or three equality solves. Both are exact up
to rounding, which an iterative projected-gradient method is not in a fixed budget. Written by hand
because the libraries that solve QPs (qpth, cvxpylayers, scipy) either solve one problem at a
time on the CPU outside torch, or solve a general QP by interior points, an order of magnitude
more work than this active set on problems whose optimum has every few constraints active.
"""

from __future__ import annotations

import torch

__all__ = ["nonnegative_qp"]


def _solve_free(q: torch.Tensor, r: torch.Tensor, free: torch.Tensor, jitter: torch.Tensor) -> torch.Tensor:
    """``Q_FF z_F = r_F``, ``z = 0`` off the free set ``F``: `(N, C)` (``jitter (N,)`` or `(N, 1)`)."""
    # the free set as 0/1 weights: Q masked to F x F with jitter on F's diagonal and 1 off it, in
    # as few tensor operations as the masks allow (these problems are small: calls dominate)
    f = free.to(q.dtype)
    fc = f.unsqueeze(-1)
    qm = q * (fc * f.unsqueeze(-2))
    jitter = jitter if jitter.dim() == 2 else jitter.unsqueeze(-1)
    qm.diagonal(dim1=-2, dim2=-1).add_(torch.addcmul(1 - f, f, jitter))
    chol, info = torch.linalg.cholesky_ex(qm)
    if bool(info.any()):  # info > 0: not positive definite (it is never negative for valid input)
        # nearly parallel constraints at neighbouring times: a larger relative jitter only
        # perturbs the multipliers, the dense-grid check decides whether the path is clear
        qm.diagonal(dim1=-2, dim2=-1).add_(f * (1e3 * jitter))
        chol = torch.linalg.cholesky(qm)
    return (torch.cholesky_solve(r.unsqueeze(-1) * fc, chol) * fc).squeeze(-1)


def nonnegative_qp(q: torch.Tensor, r: torch.Tensor, valid: torch.Tensor, free: torch.Tensor | None = None,
                   tol: float = 0.0, max_steps: int | None = None,
                   lam0: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Solve ``min 1/2 lam^T Q lam - r^T lam, lam >= 0`` for a batch.

    Args:
        q: `(N, C, C)` symmetric positive semi-definite.
        r: `(N, C)`.
        valid: `(N, C)` bool: constraints that exist (the others get ``lam = 0``).
        free: `(N, C)` bool warm start: the free set of a previous, similar problem.
        tol: a multiplier is added while ``r - Q lam`` exceeds ``tol`` (units of ``r``).
        max_steps: most additions (default ``2 C + 4``).
        lam0: `(N, C)` non-negative multipliers of a previous, similar problem: where block pivoting
            has not settled, the single pivots start from them (a feasible point) instead of zero.

    Returns:
        ``lam`` `(N, C)` (non-negative, 0 where not valid) and the free set `(N, C)` bool.
    """
    n, c = r.shape
    width = (int(valid.sum()) if n == 1 else int(valid.sum(-1).max())) if n else 0
    if width < c:
        return _packed(q, r, valid, free, tol, max_steps, width, lam0)
    # a relative jitter of 1e-10 of the largest diagonal: duplicate constraints stay solvable and
    # the multipliers move by ~1e-10 relative, far below the clearance tolerances
    diag = q.diagonal(dim1=-2, dim2=-1).abs()
    jitter = 1e-10 * torch.where(valid, diag, torch.zeros_like(diag)).amax(-1, keepdim=True).clamp_min(torch.finfo(q.dtype).tiny)
    # Block principal pivoting (Judice and Pires, 1994) from the warm start plus every constraint
    # violated at lam = 0: solve on the free set, then at once drop the free multipliers that came
    # out negative and add the bound ones whose gradient is positive. These problems settle in 2-3
    # such steps; a batch that has not after _BLOCK_STEPS (block pivoting can cycle) finishes with
    # Lawson-Hanson's single pivots, which terminate, from ``lam0`` (the previous iteration's
    # answer: most of its free set carries over) or from where the block steps are.
    free = (r > tol) & valid if free is None else (free | (r > tol)) & valid
    lam_out, free_out = torch.zeros_like(r), free
    rows = None  # the rows still pivoting (None: all of them)
    for _ in range(_BLOCK_STEPS):
        z = _solve_free(q, r, free, jitter)
        w = torch.baddbmm(r.unsqueeze(-1), q, z.unsqueeze(-1), alpha=-1).squeeze(-1)  # r - Q z
        drop = free & (z <= 0)
        add = (w > tol) & valid & ~free
        change = (drop | add).any(-1)
        n_change = int(change.sum())
        if n_change == 0 and rows is None:  # all settled at once (always so for a single problem)
            return z, free
        if n_change < change.shape[0]:  # rows that settled keep their answer; the others go on alone
            done = torch.nonzero(~change).reshape(-1)
            at = done if rows is None else rows[done]
            lam_out = lam_out.index_copy(0, at, z[done])
            free_out = free_out.index_copy(0, at, free[done])
        if n_change == 0:
            return lam_out, free_out
        free = (free & ~drop) | add
        if n_change < change.shape[0]:
            keep = torch.nonzero(change).reshape(-1)
            rows = keep if rows is None else rows[keep]
            q, r, valid, free, jitter = q[keep], r[keep], valid[keep], free[keep], jitter[keep]
            lam0 = None if lam0 is None else lam0[keep]
    lam, free = _lawson_hanson(q, r, valid, free, jitter, tol, 2 * c + 4 if max_steps is None else max_steps, lam0)
    if rows is None:
        return lam, free
    return lam_out.index_copy(0, rows, lam), free_out.index_copy(0, rows, free)


def _lawson_hanson(q, r, valid, free, jitter, tol, steps, lam0=None):
    """Lawson-Hanson's single pivots from the free set ``free``, or from the feasible point ``lam0``
    and its support where given (made feasible first): `(lam, free)`."""
    c = r.shape[-1]
    lam = torch.zeros_like(r)
    free = free & valid
    if lam0 is not None:
        lam = torch.where(valid, lam0.clamp_min(0), lam)
        free = lam > 0
    if bool(free.any()):  # from a feasible lam (zero, or lam0) towards the current free set's solution
        free, lam = _step_back(q, r, free, lam, _solve_free(q, r, free, jitter), jitter)
    for _ in range(steps):
        w = r - (q @ lam.unsqueeze(-1)).squeeze(-1)
        candidates = valid & ~free & (w > tol)
        if not bool(candidates.any()):
            break
        best = torch.where(candidates, w, torch.full_like(w, -torch.inf)).argmax(-1)
        free = free | ((torch.arange(c, device=r.device) == best.unsqueeze(-1)) & candidates.any(-1, keepdim=True))
        free, lam = _step_back(q, r, free, lam, _solve_free(q, r, free, jitter), jitter)
    return lam.clamp_min(0), free


def _packed(q, r, valid, free, tol, max_steps, width, lam0=None):
    """The same problem with each row's valid constraints moved to the front and the rest cut:
    a batch whose members use different slots solves `(N, C', C')` with ``C'`` the largest count."""
    n, c = r.shape
    order = torch.sort((~valid).to(torch.int8), dim=-1, stable=True).indices[:, :width]  # (N, C')
    take = (lambda v: v.gather(1, order))
    q_p = q.gather(1, order.unsqueeze(-1).expand(n, width, c)).gather(2, order.unsqueeze(1).expand(n, width, width))
    lam_p, free_p = nonnegative_qp(q_p, take(r), take(valid), None if free is None else take(free), tol, max_steps,
                                   None if lam0 is None else take(lam0))
    lam = torch.zeros_like(r).scatter(1, order, lam_p)
    free_out = torch.zeros_like(valid).scatter(1, order, free_p)
    return lam, free_out


# block-pivoting steps before the single pivots (measured on the clearance problems: 6 leaves the
# fewest, hardest rows to them)
_BLOCK_STEPS = 6


def _step_back(q, r, free, lam, z, jitter, max_inner: int | None = None):
    """Lawson-Hanson inner loop: while a free ``z`` is not positive, move from ``lam`` towards ``z``
    to the first bound and drop the multipliers that reached it."""
    for _ in range(free.shape[-1] + 1 if max_inner is None else max_inner):
        neg = free & (z <= 0)
        has = neg.any(-1, keepdim=True)
        if not bool(has.any()):
            return free, z
        gap = lam - z
        ratio = torch.where(neg & (gap > 0), lam / torch.where(gap > 0, gap, torch.ones_like(gap)), torch.zeros_like(gap))
        ratio = torch.where(neg, ratio, torch.full_like(ratio, torch.inf))
        alpha = ratio.amin(-1, keepdim=True).clamp(0, 1)
        stepped = lam + alpha * (z - lam)
        lam = torch.where(has, stepped, z)
        # multipliers at (or, by rounding, below) the bound leave the free set
        drop = has & free & ((lam <= 0) | neg & (ratio <= alpha))
        free = free & ~drop
        lam = torch.where(free, lam, torch.zeros_like(lam))
        z = _solve_free(q, r, free, jitter)
    return free, torch.where(free, z.clamp_min(0), torch.zeros_like(z))
