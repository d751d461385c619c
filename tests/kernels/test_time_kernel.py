"""TimeKernel against GPyTorch; batched times; argument errors."""

from __future__ import annotations

import pytest
import torch

from torchpwlfd.kernels import TimeKernel

from .common import SPECS, _kernel_tol, make_kernel


@pytest.mark.parametrize("spec", SPECS)
def test_kernel_matches_gpytorch(spec):
    g = torch.Generator().manual_seed(1)
    t1 = 3 * torch.rand(7, generator=g, dtype=torch.float64)
    t2 = 3 * torch.rand(5, generator=g, dtype=torch.float64)
    k = make_kernel(spec)
    ref = k.to_gpytorch()(
        (t1 - 1.0).reshape(1, -1, 1).expand(2, -1, -1), (t2 - 1.0).reshape(1, -1, 1).expand(2, -1, -1)
    ).to_dense()
    tol = _kernel_tol(k, 3.0)  # times in [0, 3]
    torch.testing.assert_close(k(t1, t2), ref, rtol=0, atol=tol)
    torch.testing.assert_close(k.diag(t1), k(t1, t1).diagonal(dim1=-2, dim2=-1), rtol=0, atol=tol)
    back = TimeKernel.from_gpytorch(k.to_gpytorch(), spec, 1.0)
    torch.testing.assert_close(back(t1, t2), k(t1, t2), rtol=0, atol=tol)

def test_batched_times_equal_loop():
    k = make_kernel("rbf")
    t1 = torch.rand(4, 3, 5, dtype=torch.float64)
    t2 = torch.rand(6, dtype=torch.float64)
    out = k(t1, t2)
    assert out.shape == (4, 3, 2, 5, 6)
    for a in range(4):
        for b in range(3):
            torch.testing.assert_close(out[a, b], k(t1[a, b], t2))

def test_order_beyond_differentiability_raises():
    with pytest.raises(ValueError, match="differentiable"):
        make_kernel("matern32")(torch.zeros(1, dtype=torch.float64), torch.zeros(1, dtype=torch.float64), 2, 1)
    with pytest.raises(ValueError, match="not supported"):
        TimeKernel("cosine", torch.ones(1), torch.ones(1))
    with pytest.raises(ValueError, match="positive"):
        TimeKernel("rbf", torch.ones(1), -torch.ones(1))
