"""The closed-form kernel derivatives (torchpwlfd.kernels.closed_forms) against autograd, at zero lag, and
per-entry orders against int-order blocks."""

from __future__ import annotations

import pytest
import torch

from .common import _kernel_tol, make_kernel, SPECS


@pytest.mark.parametrize("spec", SPECS)
def test_derivatives_match_autograd(spec):
    k = make_kernel(spec)
    g = torch.Generator().manual_seed(2)
    t1 = 3 * torch.rand(3, generator=g, dtype=torch.float64)
    t2 = 3 * torch.rand(3, generator=g, dtype=torch.float64)
    top = k.max_order
    for a in range(top + 1):
        for b in range(top + 1):
            closed = k(t1, t2, a, b)
            for i in range(3):
                for j in range(3):
                    for d in range(2):
                        x1 = t1[i].clone().requires_grad_()
                        x2 = t2[j].clone().requires_grad_()
                        y = k(x1.reshape(1), x2.reshape(1))[d, 0, 0]
                        for _ in range(a):
                            (y,) = torch.autograd.grad(y, x1, create_graph=True)
                        for _ in range(b):
                            (y,) = torch.autograd.grad(y, x2, create_graph=True)
                        y = float(y.detach())
                        assert abs(y - float(closed[d, i, j])) <= _kernel_tol(k, 3.0, a + b)  # autograd's chain rule vs closed form

@pytest.mark.parametrize("spec", ["rbf", "matern52", "matern32"])
def test_derivative_diagonal_at_zero_lag(spec):
    """At r = 0 the odd derivatives vanish and the even ones give the derivative variances."""
    k = make_kernel(spec)
    t = torch.tensor([0.5, 1.5], dtype=torch.float64)
    for o in range(k.max_order + 1):
        torch.testing.assert_close(k(t, t, o, o).diagonal(dim1=-2, dim2=-1), k.diag(t, o))
    assert torch.all(k(t, t, 0, 1).diagonal(dim1=-2, dim2=-1).abs() <= _kernel_tol(k, 0.0, 1) / 2)  # 0 to rounding
    if spec == "rbf":  # var f' = s / l^2
        torch.testing.assert_close(k.diag(t, 1)[:, 0], k.outputscale / k.lengthscale**2)

@pytest.mark.parametrize("spec", ["matern52+linear", "rbf", "rbf+linear", "matern52", "matern32", "matern32+linear"])
def test_mixed_orders_equal_blocks(spec):
    """One mixed-order matrix (orders per entry, polynomials gathered from a table) equals the
    int-order blocks (checked against autograd above), every pair of orders, either side an int."""
    k = make_kernel(spec)
    top = k.max_order
    t1 = torch.tensor([0.1, 0.9, 2.0, 0.9, 1.1], dtype=torch.float64)
    o1 = torch.tensor([0, 1, 2, 0, 1]).clamp_max(top)
    t2 = torch.tensor([0.3, 1.7, 0.9, 2.6], dtype=torch.float64)  # 0.9 twice: r = 0 entries
    o2 = torch.tensor([2, 1, 1, 0]).clamp_max(top)
    for right in (o2, 0, top):
        mixed = k(t1, t2, o1, right)
        for i in range(len(t1)):
            for j in range(len(t2)):
                b = right if isinstance(right, int) else int(right[j])
                block = k(t1[i:i + 1], t2[j:j + 1], int(o1[i]), b)
                # the same closed forms, gathered from the table vs per order: both evaluations' rounding
                torch.testing.assert_close(mixed[:, i, j], block[:, 0, 0], rtol=0, atol=_kernel_tol(k, 2.5, 2 * top))
    left_int = k(t1, t2, top, o2)
    for j in range(len(t2)):
        torch.testing.assert_close(left_int[:, :, j], k(t1, t2[j:j + 1], top, int(o2[j]))[:, :, 0], rtol=0,
                                   atol=_kernel_tol(k, 2.5, 2 * top))  # as above
