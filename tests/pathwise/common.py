"""Shared by the tests split from test_pathwise.py: the demonstrated curve, the via-points, the grid, an
independent closed-form update and the bound ours is compared with it to."""

from __future__ import annotations

import torch

from conftest import learned_mean_tol, lebesgue_constant, rounding_tol, solve_tol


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


def sample_paths_tol(model, adapted, t_via: torch.Tensor, grid: torch.Tensor, paths: int = 2) -> float:
    """Where two computations evaluate the same sample paths at the via-points in different ways
    (all sets' times in one call vs one set's: other product shapes, other summation orders), each
    path value ``f_s(t) = sqrt(2 s / L) sum_l w_l cos(omega_l t + b_l) + k(t, X) beta_s`` is off by
    the rounding of its two sums (probabilistic bound, ``c sqrt(n) eps sum |terms|``):

    - the ``L`` features, each ``|w_l| (1 + |omega_l t| + |b_l|)`` with the rounding of the angle;
    - the ``N`` terms ``|k(t, x_n)| |beta_n|`` (beta solves the demonstrations' Gram, cond ~1e10:
      ``sum |k| |beta|`` ~1e5-1e7 here cancels to O(1), and dominates).

    That error sits in the via-point residuals (standardised units) and reaches the grid through the
    correction's interpolation weights (:func:`lebesgue_constant`), in data units via ``y_scale``.
    Validated in float32 (``test_per_set_times_and_samples_batch_equals_loop[float32-*]``): the
    measured residual error is 0.2-0.3 eps sum |terms| in both float64 and float32, for both kernels.
    """
    prior, state, beta = adapted.paths.prior, adapted.state, adapted.paths.beta
    dtype = grid.dtype
    n_features, n_train = prior.omega.shape[-1], state.train_t.shape[0]
    amplitude = torch.sqrt(2 * state.kernel.outputscale / n_features)[None, :, None] * prior.weight.abs()  # (S, D, L)
    angle = prior.omega.abs().unsqueeze(-1) * t_via.abs() + prior.phase.abs().unsqueeze(-1)  # (S, D, L, T)
    features = (amplitude.unsqueeze(-1) * (1 + angle)).sum(-2)  # (S, D, T)
    update = torch.einsum("dtn,sdn->sdt", state.kernel(t_via, state.train_t, 0, 0).abs(), beta.abs())
    residual = (rounding_tol(features, dtype, n=n_features, paths=paths, probabilistic=True)
                + rounding_tol(update, dtype, n=n_train, paths=paths, probabilistic=True))
    return residual * float(model.y_scale.max()) * lebesgue_constant(model, t_via, grid)
