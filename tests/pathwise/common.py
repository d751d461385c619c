"""Shared by the tests split from test_pathwise.py: the demonstrated curve, the via-points, the grid, an
independent closed-form update and the bound ours is compared with it to."""

from __future__ import annotations

import torch

from conftest import learned_mean_tol, lebesgue_constant, solve_tol


def curve(t: torch.Tensor) -> torch.Tensor:
    return torch.stack([torch.sin(3 * t) + 0.3 * t, torch.cos(2.3 * t) + 0.4 * torch.sin(5 * t) - 0.2 * t * t], -1)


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
