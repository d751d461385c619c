"""The batched non-negative QP against an independent bound-constrained solver (SciPy L-BFGS-B) and its KKT conditions."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchpwlfd.obstacles.qp import nonnegative_qp

from conftest import solve_tol


def _problems(n: int, c: int, rank: int, seed: int):
    g = torch.Generator().manual_seed(seed)
    a = torch.randn((n, c, rank), generator=g, dtype=torch.float64)
    q = a @ a.transpose(-1, -2) + 0.1 * torch.eye(c, dtype=torch.float64)
    r = torch.randn((n, c), generator=g, dtype=torch.float64)
    valid = torch.rand((n, c), generator=g) > 0.2
    return q, r, valid


@pytest.mark.parametrize("c, rank", [(1, 1), (6, 6), (12, 4), (30, 10)])
def test_matches_scipy_and_the_kkt_conditions(c, rank):
    optimize = pytest.importorskip("scipy.optimize")
    q, r, valid = _problems(20, c, rank, seed=c)
    lam, free = nonnegative_qp(q, r, valid)
    assert bool((lam >= 0).all()) and bool((lam[~valid] == 0).all())
    w = r - (q @ lam.unsqueeze(-1)).squeeze(-1)
    # KKT: gradient zero on the free set, non-positive on the bound, up to the solver's relative
    # diagonal jitter (1e-10 x max diag Q) times the multipliers
    scale = float(q.abs().max() * lam.abs().max().clamp_min(1.0)) * 1e-9
    assert float(w[free].abs().max()) <= scale if bool(free.any()) else True
    assert float(w[valid & ~free].max()) <= scale if bool((valid & ~free).any()) else True
    for i in range(q.shape[0]):
        v = valid[i].numpy()
        if not v.any():
            continue
        qi, ri = q[i].numpy()[np.ix_(v, v)], r[i].numpy()[v]
        res = optimize.minimize(lambda x: 0.5 * x @ qi @ x - ri @ x, np.zeros(v.sum()), jac=lambda x: qi @ x - ri,
                                bounds=[(0, None)] * int(v.sum()), method="L-BFGS-B",
                                options=dict(ftol=1e-15, gtol=1e-12, maxiter=10000))
        # L-BFGS-B stops on a relative objective reduction of ~1e-15, i.e. its minimiser is off by
        # ~sqrt(1e-15 / lambda_min(Q)) ~ 1e-7 relative (lambda_min >= 0.1); the KKT check above is the sharp one
        assert np.abs(res.x - lam[i].numpy()[v]).max() <= 1e-6 * max(1.0, float(np.abs(res.x).max()))


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["f64", "f32"])
def test_batch_equals_loop_and_warm_start_gives_the_same_answer(dtype):
    # float32 (f32): the validation of the solve_tol bounds below, the same formula at eps32
    q, r, valid = _problems(8, 10, 5, seed=1)
    q, r = q.to(dtype), r.to(dtype)
    lam, free = nonnegative_qp(q, r, valid)
    cond = torch.linalg.cond(q.double())
    tol = solve_tol(cond, lam, dtype=dtype, n=q.shape[-1], paths=2)
    for i in range(8):
        single, _ = nonnegative_qp(q[i:i + 1], r[i:i + 1], valid[i:i + 1])
        # the same pivots on the same numbers; the masked rows are exact zeros
        assert torch.allclose(single[0], lam[i], atol=tol, rtol=0)  # batched vs single Cholesky solves: two c x c solves of cond(Q), each off by c eps cond |lam|
    warm, _ = nonnegative_qp(q, r, valid, free=free)
    assert torch.allclose(warm, lam, atol=tol, rtol=0)  # the same final free set reached by other pivots: two solves of cond(Q), each off by c eps cond |lam|


def test_single_pivots_from_a_previous_answer_reach_the_same_optimum(monkeypatch):
    """Ill-conditioned problems (near-parallel constraints, as neighbouring grid times give) that
    block pivoting does not settle: the Lawson-Hanson finish from a previous problem's multipliers
    ``lam0`` (feasible, but not this problem's optimum) reaches the optimum the cold start reaches."""
    import torchpwlfd.obstacles.qp as qp_module

    g = torch.Generator().manual_seed(3)
    n, c = 16, 24
    base = torch.randn((n, c // 3, 6), generator=g, dtype=torch.float64)
    a = base.repeat_interleave(3, dim=1) + 1e-2 * torch.randn((n, c, 6), generator=g, dtype=torch.float64)
    q = a @ a.transpose(-1, -2) + 1e-3 * torch.eye(c, dtype=torch.float64)
    r = torch.randn((n, c), generator=g, dtype=torch.float64)
    valid = torch.ones((n, c), dtype=torch.bool)
    previous, _ = nonnegative_qp(q, r + 0.3 * torch.randn((n, c), generator=g, dtype=torch.float64), valid)
    finishes = []
    original = qp_module._lawson_hanson
    monkeypatch.setattr(qp_module, "_lawson_hanson", lambda *args, **kw: finishes.append(1) or original(*args, **kw))
    cold, _ = nonnegative_qp(q, r, valid)
    warm, free = nonnegative_qp(q, r, valid, lam0=previous)
    assert len(finishes) == 2  # both calls needed the single pivots (else this tests nothing)
    assert bool((warm >= 0).all())
    w = r - (q @ warm.unsqueeze(-1)).squeeze(-1)
    # KKT up to the relative diagonal jitter (1e-10 x max diag Q) times the multipliers
    scale = float(q.diagonal(dim1=-2, dim2=-1).max() * warm.abs().max().clamp_min(1.0)) * 1e-9
    assert float(w[free].abs().max()) <= scale and float(w[~free].max()) <= scale
    # the same optimum: the objective is strictly convex (Q >= 1e-3 I), so lam is unique; its
    # error is at most the KKT residual / lambda_min(Q)
    assert torch.allclose(warm, cold, atol=scale / 1e-3, rtol=0)
