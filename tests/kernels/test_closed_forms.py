"""TimeKernel against GPyTorch and autograd; random-feature paths against the kernel; selection."""

from __future__ import annotations

import math

import pytest
import torch

from torchpwlfd.kernels import CANDIDATES, FAMILIES, TimeKernel, select_kernel

from conftest import rounding_tol

SPECS = ["rbf", "matern52", "matern32", "matern12", "rbf+linear", "matern52+linear"]


def _kernel_tol(k: TimeKernel, span: float, orders: int = 0) -> float:
    """Two evaluations of a closed-form kernel (or its derivative of total order ``orders``): the
    squared distance r^2 = (span / lengthscale)^2 is rounded to ~ eps (1 + r^2) (GPyTorch forms it
    as x^2 + x'^2 - 2 x x'), which exp / the polynomial carry to k; each further derivative adds a
    factor 1 / lengthscale and a polynomial term. Both evaluations' errors, on the largest value."""
    ls = float(k.lengthscale.min())
    reach = 1.0 + (span / ls) ** 2
    scale = float(k.outputscale.max()) * max(1.0, ls ** -orders)
    if k.linear_variance is not None:  # the linear part: variance x (t - c)(t' - c)
        scale += float(k.linear_variance.max()) * span**2
    return rounding_tol(scale, n=math.ceil(reach * (orders + 1)), paths=2)


def make_kernel(spec: str) -> TimeKernel:
    lin = torch.tensor([0.2, 0.5], dtype=torch.float64) if "linear" in spec else None
    return TimeKernel(spec, torch.tensor([1.3, 0.7], dtype=torch.float64), torch.tensor([0.4, 1.1], dtype=torch.float64),
                      lin, center=1.0)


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


def test_selection_is_a_distribution_and_reproducible():
    g = torch.Generator().manual_seed(5)
    t = torch.linspace(0, 4, 300, dtype=torch.float64)
    truth = TimeKernel("rbf", torch.ones(2, dtype=torch.float64), torch.tensor([0.5, 0.8], dtype=torch.float64))
    y = truth.sample_paths(1, 2048, g)(t)[0]
    y = (y - y.mean(-1, keepdim=True)) / y.std(-1, keepdim=True)
    noise = torch.full_like(y, 1e-6)
    a = select_kernel(t, y, noise, generator=torch.Generator().manual_seed(0))
    b = select_kernel(t, y, noise, generator=torch.Generator().manual_seed(0))
    assert a.chosen == b.chosen and a.probabilities == b.probabilities
    assert set(a.probabilities) == set(CANDIDATES)
    assert math.isclose(sum(a.probabilities.values()), 1.0)
    assert a.chosen not in a.discarded
    assert all(p < 0.05 for name, p in a.probabilities.items() if name in a.discarded)
    # a very smooth signal is not explained best by the rough Matern 3/2
    assert a.chosen != "matern32"
    assert "kernel selection" in a.summary()
    assert set(FAMILIES) >= {"rbf", "matern52"}
