"""The preparation pipeline (torchpwlfd.pathwise.prepare) against an independent oracle.

The oracle is the textbook update computed here with an LU solve: ``m(t) + K(t, t_v) G^-1
(y - m(t_v))`` with ``G = K(t_v, t_v)``, ``m`` the model's predictive mean. The pipeline instead
factors ``G`` by Cholesky, evaluates ``k(t_v, [t_v, X, grid])`` in one call, caches factors per via
times and prepares the grid the last adaptation was evaluated on. Both are backward stable, so
they differ by rounding only; :func:`adaptation_bound` states that rounding bound from the
problem (eps, the kernel values, the solve weights, ``cond(G)``) instead of one machine's digits.
"""

from __future__ import annotations

import warnings

import pytest
import torch

import torchpwlfd as tp
from torchpwlfd.kernels import FAMILIES, TimeKernel, value_kernel

from conftest import rounding_tol

F64 = torch.float64


def curve(t: torch.Tensor) -> torch.Tensor:
    return torch.stack([torch.sin(3 * t) + 0.3 * t, torch.cos(2.3 * t) - 0.2 * t * t], -1)


@pytest.fixture(scope="module", params=["matern52+linear", "rbf"])
def model(request):
    t = torch.linspace(0, 3, 200, dtype=F64)
    return tp.GPMovementPrimitive(kernel=request.param, noise_floor=1e-3).fit([tp.Demonstration(t, curve(t))])


T_VIA = torch.tensor([0.3, 1.4, 2.7], dtype=F64)
Y_VIA = torch.tensor([[0.9, 0.5], [0.2, -0.4], [1.0, -1.9]], dtype=F64)


def oracle(model, t_via: torch.Tensor, y: torch.Tensor, grid: torch.Tensor) -> torch.Tensor:
    """The update by LU, `(*B, T, D)` (one set of via times for the batch)."""
    state = model.posterior_state()
    k = state.kernel
    mean_grid = model.predict(grid)[0]  # (T, D)
    mean_via = model.predict(t_via)[0]  # (M, D)
    residual = ((y - mean_via) / state.scale).transpose(-1, -2).unsqueeze(-1)  # (*B, D, M, 1)
    w = torch.linalg.solve(k(t_via, t_via), residual)
    return mean_grid + (k(grid, t_via) @ w).squeeze(-1).transpose(-1, -2) * state.scale


def adaptation_bound(model, t_via: torch.Tensor, y: torch.Tensor, grid: torch.Tensor) -> torch.Tensor:
    """Rounding bound `(T, D)` (data units) on the difference of two backward-stable evaluations.

    - the mean ``k(t, X) alpha`` summed in another order: ``N eps (|k(t, X)| |alpha|)``;
    - the weights: ``|dw| <= ||G^-1|| (|dr| + M eps ||G|| ||w||)`` with ``dr`` the mean's rounding
      at the via times (standard perturbation bound of a linear solve);
    - the correction ``k(t, t_v) w``: ``||k(t, t_v)|| |dw| + M eps |k(t, t_v)| |w|``.
    A safety factor of 8 covers the constants of the summation and factorisation bounds.
    """
    state = model.posterior_state()
    k, eps = state.kernel, torch.finfo(F64).eps
    n, m = state.train_t.shape[0], t_via.shape[0]
    alpha = state.weights.abs().unsqueeze(-1)
    mean_err = n * eps * (k(grid, state.train_t).abs() @ alpha).squeeze(-1)  # (D, T)
    via_err = n * eps * (k(t_via, state.train_t).abs() @ alpha).squeeze(-1)  # (D, M)
    gram = k(t_via, t_via)
    g_inv = torch.linalg.matrix_norm(torch.linalg.inv(gram), 2)  # (D,)
    residual = ((y - model.predict(t_via)[0]) / state.scale).transpose(-1, -2).reshape(-1, state.n_dims, m)
    w = torch.linalg.solve(gram, residual.unsqueeze(-1)).squeeze(-1).abs().amax(0)  # (D, M)
    dw = g_inv * (via_err.norm(dim=-1) + m * eps * torch.linalg.matrix_norm(gram, 2) * w.norm(dim=-1))  # (D,)
    cross = k(grid, t_via).abs()  # (D, T, M)
    corr_err = cross.norm(dim=-1) * dw[:, None] + m * eps * (cross @ w.unsqueeze(-1)).squeeze(-1)
    return (8 * (mean_err + corr_err) * state.scale_column).T


def assert_within(actual: torch.Tensor, expected: torch.Tensor, bound: torch.Tensor) -> None:
    excess = ((actual - expected).abs() - bound).amax()
    assert float(excess) <= 0, f"difference exceeds the rounding bound by {float(excess):.3g}"


@pytest.mark.parametrize("dtype", [F64, torch.float32])
@pytest.mark.parametrize("spec", [f + lin for f in FAMILIES for lin in ("", "+linear")])
@pytest.mark.parametrize("batched", [False, True])
def test_value_kernel_equals_the_derivative_code(spec, batched, dtype):
    g = torch.Generator().manual_seed(3)
    d = 3

    def draw(*shape):
        return torch.rand(*shape, generator=g, dtype=F64).to(dtype)

    kernel = TimeKernel(spec, draw(d) + 0.5, draw(d) + 0.2, draw(d) if "linear" in spec else None, center=0.7)
    shape = (4,) if batched else ()
    t1, t2 = draw(*shape, 7) * 3, draw(*shape, 9) * 3
    fast = value_kernel(kernel.views(), t1, t2)
    # the mixed-order code (tensor orders) evaluates the same covariance independently; both are a
    # few elementwise operations (n = 4) on values <= s + v (t - c)^2 ~ 6: c n eps |k|, both codes
    # (rounding_tol). Validated in float32 (the float32 cases): measured 1-2 eps of |k| in both dtypes
    slow = kernel(t1, t2, torch.zeros(t1.shape, dtype=torch.long), torch.zeros(t2.shape, dtype=torch.long))
    assert fast.shape == slow.shape == (*shape, d, 7, 9)
    torch.testing.assert_close(fast, slow, rtol=0, atol=rounding_tol(slow, dtype, n=4, paths=2))


def test_adaptation_equals_the_oracle_on_every_grid(model):
    """The training inputs (part of the joint kernel call), another grid, the via times."""
    adapted = model.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA))
    for grid in (model.train_t.clone(), torch.linspace(0.0, 3.0, 257, dtype=F64), T_VIA):
        assert_within(adapted(grid), oracle(model, T_VIA, Y_VIA, grid), adaptation_bound(model, T_VIA, Y_VIA, grid))
    # exact via-points: met to the rounding of the solve, c cond eps in standardised units (c = 64:
    # the solve and the correction's products); validated in float32 by
    # test_exact_via_points_meet_the_same_bound_in_float32 (measured 0.16-0.76 cond eps, both dtypes)
    cond = float(adapted.condition_number().max())
    assert float(((adapted(T_VIA) - Y_VIA) / model.y_scale).abs().max()) <= 64 * cond * torch.finfo(F64).eps


def test_exact_via_points_meet_the_same_bound_in_float32(model):
    """The bound above where rounding shows: the model converted to float32, the same via-points
    met to 64 cond eps at float32's eps."""
    import copy

    low = copy.deepcopy(model).to(torch.float32)
    adapted = low.adapt(tp.ViaPoints(t=T_VIA.float(), y=Y_VIA.float()))
    cond = float(adapted.condition_number().max())
    miss = ((adapted(T_VIA.float()) - Y_VIA.float()) / low.y_scale).abs().max()
    assert float(miss) <= 64 * cond * torch.finfo(torch.float32).eps


def test_the_grid_prepared_from_the_last_evaluation(model):
    """An adaptation prepares the grid the last one was evaluated on in its own kernel call; the
    answer on it, and on any other grid after it, is the oracle's."""
    grid = torch.linspace(0.1, 2.9, 333, dtype=F64)
    model.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA))(grid)  # remembered
    g = torch.Generator().manual_seed(1)
    for _ in range(3):
        t_via = torch.sort(torch.rand(3, generator=g, dtype=F64) * 3).values
        y = torch.randn(3, 2, generator=g, dtype=F64)
        adapted = model.adapt(tp.ViaPoints(t=t_via, y=y))
        assert adapted._adaptation.spare is not None and torch.equal(adapted._adaptation.spare, grid)  # the spare grid is a copy of the last grid: no arithmetic
        assert_within(adapted(grid), oracle(model, t_via, y, grid), adaptation_bound(model, t_via, y, grid))
    other = torch.linspace(0.0, 3.0, 101, dtype=F64)  # prepared for nothing: computed on demand
    assert_within(adapted(other), oracle(model, t_via, y, other), adaptation_bound(model, t_via, y, other))
    # a grid written to in place after it was remembered is not mistaken for the old one
    mine = torch.linspace(0.0, 2.9, 50, dtype=F64)
    model.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA))(mine)
    mine.add_(0.01)
    assert_within(model.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA))(mine), oracle(model, T_VIA, Y_VIA, mine),
                  adaptation_bound(model, T_VIA, Y_VIA, mine))


@pytest.mark.parametrize("batch", [(), (5,), (2, 3)])
def test_batch_equals_loop_and_the_oracle(model, batch):
    g = torch.Generator().manual_seed(7)
    y = Y_VIA + 0.3 * torch.randn(*batch, 3, 2, generator=g, dtype=F64)
    grid = torch.linspace(0, 3, 120, dtype=F64)
    out = model.adapt(tp.ViaPoints(t=T_VIA, y=y))(grid)
    assert out.shape == (*batch, 120, 2)
    bound = adaptation_bound(model, T_VIA, y, grid)
    assert_within(out, oracle(model, T_VIA, y, grid), bound)
    flat = y.reshape(-1, 3, 2)
    loop = torch.stack([model.adapt(tp.ViaPoints(t=T_VIA, y=flat[i]))(grid) for i in range(flat.shape[0])])
    # batch and loop run the same solve on differently shaped products: the same rounding bound
    assert_within(out.reshape(-1, 120, 2), loop, bound)


def test_repeated_times_reuse_the_factor_and_stay_exact(model):
    g = torch.Generator().manual_seed(2)
    grid = model.train_t.clone()
    first = model.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA))
    for _ in range(4):
        y = Y_VIA + torch.randn(3, 2, generator=g, dtype=F64)
        adapted = model.adapt(tp.ViaPoints(t=T_VIA, y=y))
        assert adapted.chol is first.chol  # the cached factor
        assert_within(adapted(grid), oracle(model, T_VIA, y, grid), adaptation_bound(model, T_VIA, y, grid))
        cond = float(adapted.condition_number().max())
        assert float(((adapted(T_VIA) - y) / model.y_scale).abs().max()) <= 64 * cond * torch.finfo(F64).eps  # as above


def test_general_observations_agree_with_the_value_specialisation(model):
    """NaN-free values given as float32 or with zero noise take the general observation builder;
    its answer is the specialisation's to rounding of the same solve (bound above)."""
    grid = torch.linspace(0, 3, 60, dtype=F64)
    special = model.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA))
    general = model.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA, noise=torch.zeros(3, 2, dtype=F64)))
    assert special.obs.all_active and general.obs.any_noise is False
    assert_within(general(grid), special(grid), adaptation_bound(model, T_VIA, Y_VIA, grid))
    twin = tp.ViaPoints(t=torch.tensor([0.5, 0.5 + 1e-9, 2.0], dtype=F64), y=Y_VIA[[0, 0, 2]])
    assert not model.adapt(twin).obs.all_active  # merged
    with pytest.raises(ValueError, match="closer than the kernel resolves"):
        model.adapt(tp.ViaPoints(t=torch.tensor([0.5, 0.5 + 1e-9], dtype=F64), y=Y_VIA[:2]))
    with pytest.raises(ValueError, match="outside the demonstrated range"):
        model.adapt(tp.ViaPoints(t=torch.tensor([0.5, 3.5], dtype=F64), y=Y_VIA[:2]))


def test_state_changes_are_seen(model):
    """Caches live in the model's posterior state: a converted, re-loaded or re-fitted model adapts
    as a fresh one does."""
    import copy

    vias = tp.ViaPoints(t=T_VIA, y=Y_VIA)
    grid = torch.linspace(0, 3, 80, dtype=F64)
    clone = copy.deepcopy(model)
    clone.adapt(vias)(grid)  # warm its caches (factors, last grid) in float64
    clone.to(torch.float32)
    out32 = clone.adapt(vias.to(torch.float32))(grid.float())
    assert out32.dtype == torch.float32
    fresh = copy.deepcopy(model).to(torch.float32)  # converted without any cache warmed
    # bit for bit: .to() drops every cache, so both rebuild from the same float32 state by the same ops
    torch.testing.assert_close(out32, fresh.adapt(vias.to(torch.float32))(grid.float()), rtol=0, atol=0)
    clone.load_state_dict(model.state_dict())
    assert clone.posterior_state() is not model.posterior_state()
    torch.testing.assert_close(clone.adapt(vias)(grid), model.adapt(vias)(grid), rtol=0, atol=0)  # same arithmetic
    t = torch.linspace(0, 3, 200, dtype=F64)
    clone.fit([tp.Demonstration(t, curve(t) + 0.5)])  # shifted demonstration: shifted prior
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        refit = clone.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA + 0.5))(grid)
    # a re-fit on shifted data: equal up to the fit's own noise-free reproducibility (1e-6 of O(1))
    torch.testing.assert_close(refit, model.adapt(vias)(grid) + 0.5, rtol=1e-6, atol=1e-6)


def test_prepared_paths_on_gpu(model):
    """Where CUDA is present: the prepared grid, the sampled Adapter and the angle-addition paths
    give the CPU's answers on the GPU."""
    from conftest import cuda_or_skip

    device = cuda_or_skip()
    gpu = tp.GPMovementPrimitive(kernel=model.kernel_.spec, noise_floor=1e-3)
    gpu.load_state_dict(model.state_dict())
    gpu = gpu.to(device)
    grid = torch.linspace(0, 3, 400, dtype=F64)
    vias = tp.ViaPoints(t=T_VIA, y=Y_VIA)
    bound = adaptation_bound(model, T_VIA, Y_VIA, grid)
    for _ in range(2):  # the second call prepares the grid in the joint kernel call
        out = gpu.adapt(vias.to(device))(grid.to(device))
        assert out.device.type == "cuda"
        assert_within(out.cpu(), model.adapt(vias)(grid), bound)
    seed = 4
    cpu_paths = model.adapter(T_VIA, grid, n_samples=3, generator=torch.Generator().manual_seed(seed), n_features=64)
    gpu_paths = gpu.adapter(T_VIA.to(device), grid.to(device), n_samples=3,
                            generator=torch.Generator(device=device).manual_seed(seed), n_features=64)
    out = gpu_paths.update(Y_VIA.to(device))
    assert out.shape == cpu_paths.update(Y_VIA).shape == (3, 400, 2) and out.device.type == "cuda"
    at_vias = gpu.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA).to(device), n_samples=3,
                        generator=torch.Generator(device=device).manual_seed(seed), n_features=64)(T_VIA.to(device))
    assert float(((at_vias.cpu() - Y_VIA) / model.y_scale).abs().max()) < 1e-9
    from torchpwlfd.kernels import uniform_step

    prior = gpu.kernel_.sample_paths(3, 64, torch.Generator(device=device).manual_seed(seed))
    g = grid.to(device)
    # 64 features of amplitude ~1: the two feature sums round at ~64 x 16 eps of their size
    torch.testing.assert_close(prior._uniform(g, uniform_step(g), 0), prior._features(g, 0), rtol=0,
                               atol=64 * 16 * torch.finfo(F64).eps)
