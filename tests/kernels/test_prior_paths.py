"""Random-feature prior paths (torchpwlfd.kernels.prior_paths) against the kernel."""

from __future__ import annotations

import pytest
import torch

from torchpwlfd.kernels import FAMILIES

from conftest import rounding_tol

from .common import make_kernel


@pytest.mark.parametrize("spec", ["rbf", "matern52", "matern32+linear"])
def test_random_feature_paths_have_the_kernel_covariance(spec):
    """Monte-Carlo: the covariance of S paths matches k within 5 standard errors."""
    k = make_kernel(spec)
    s = 4000
    paths = k.sample_paths(s, n_features=256, generator=torch.Generator().manual_seed(3))
    t = torch.tensor([0.2, 0.6, 1.9], dtype=torch.float64)
    f = paths(t)  # (S, D, T)
    assert f.shape == (s, 2, 3)
    cov = torch.einsum("sdi,sdj->dij", f, f) / s
    exact = k(t, t)
    # var(f_i f_j) = k_ii k_jj + k_ij^2 for zero-mean Gaussian pairs (near-Gaussian with 256 features)
    se = torch.sqrt((exact.diagonal(dim1=-2, dim2=-1).unsqueeze(-1) * exact.diagonal(dim1=-2, dim2=-1).unsqueeze(-2)
                     + exact**2) / s)
    assert torch.all((cov - exact).abs() < 5 * se), (cov - exact).abs() / se
    assert torch.all(f.mean(0).abs() < 5 * torch.sqrt(exact.diagonal(dim1=-2, dim2=-1) / s))

def test_random_feature_path_derivatives_are_derivatives():
    k = make_kernel("rbf+linear")
    paths = k.sample_paths(5, n_features=64, generator=torch.Generator().manual_seed(4))
    t = torch.linspace(0.1, 2.0, 7, dtype=torch.float64)
    h = 1e-5
    fd1 = (paths(t + h) - paths(t - h)) / (2 * h)
    fd2 = (paths(t + h) - 2 * paths(t) + paths(t - h)) / h**2
    # central differences: truncation h^2 |f'''| / 6 and rounding eps |f| / h (~1e-10, 2e-11 of |f|
    # times the features' frequency powers) for the first derivative; eps |f| / h^2 ~ 2e-6 for the second
    torch.testing.assert_close(paths(t, 1), fd1, rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(paths(t, 2), fd2, rtol=1e-3, atol=1e-3)

@pytest.mark.parametrize("spec", ["rbf+linear", "matern52", "matern32+linear"])
@pytest.mark.parametrize("n", [256, 1000, 1031])
def test_random_feature_paths_on_a_uniform_grid_equal_the_direct_sum(spec, n):
    """On a linspace grid the paths are summed by angle addition: the same values (and
    derivatives) as the direct feature sum, to rounding; a jittered grid takes the direct sum."""
    from torchpwlfd.kernels import uniform_step as _uniform_step

    k = make_kernel(spec)
    paths = k.sample_paths(3, n_features=128, generator=torch.Generator().manual_seed(2))
    t = torch.linspace(-0.3, 7.9, n, dtype=torch.float64)
    assert _uniform_step(t) is not None
    for order in range(FAMILIES[k.family] // 2 + 1):
        direct = torch.cat([paths._features(t[i:i + 50], order) for i in range(0, n, 50)], -1)
        block = paths._uniform(t, _uniform_step(t), order)
        assert block.shape == direct.shape == (3, 2, n)
        # angle addition accumulates one rounding per step over n steps; the direct cos(w t + b) is off by
        # eps x its phase |w t| (<= ~100 here): both on the largest value
        torch.testing.assert_close(block, direct, rtol=0, atol=rounding_tol(direct, n=n + 100, paths=2))
    jitter = t + 1e-6 * torch.rand(n, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    assert _uniform_step(jitter) is None and _uniform_step(t[:100]) is None and _uniform_step(t.flip(0)) is None
    # the public call agrees on both kinds of grid
    direct = torch.cat([paths(t[i:i + 100]) for i in range(0, n, 100)], -1)  # chunks of 100: the direct sum
    torch.testing.assert_close(paths(t), direct, rtol=0, atol=rounding_tol(direct, n=n + 100, paths=2))  # as above
