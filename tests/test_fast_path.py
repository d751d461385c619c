"""The latency path of adaptation (values only, exact, complete, shared times) against the general one.

``adapt(vias)`` takes the fast path for the common case; ``adapt(vias, jitter=0.0)`` asks for the
same update through the general masked solve. Both must agree to rounding on every grid the fast
path treats specially (the training inputs, the grid prepared from the last evaluation, any other
grid), batched or not, and fall back wherever the general path has something to say.
"""

from __future__ import annotations

import warnings

import pytest
import torch

import torchpwlfd as tp
from torchpwlfd.kernels import FAMILIES, TimeKernel, _value_kernel

from conftest import eps, rounding_tol, solve_tol

F64 = torch.float64


def curve(t: torch.Tensor) -> torch.Tensor:
    return torch.stack([torch.sin(3 * t) + 0.3 * t, torch.cos(2.3 * t) - 0.2 * t * t], -1)


@pytest.fixture(scope="module", params=["matern52+linear", "rbf"])
def model(request):
    t = torch.linspace(0, 3, 200, dtype=F64)
    return tp.GPMovementPrimitive(kernel=request.param, noise_floor=1e-3).fit([tp.Demonstration(t, curve(t))])


T_VIA = torch.tensor([0.3, 1.4, 2.7], dtype=F64)
Y_VIA = torch.tensor([[0.9, 0.5], [0.2, -0.4], [1.0, -1.9]], dtype=F64)


def _general(model, vias, grid):
    return model.adapt(vias, jitter=0.0)(grid)  # jitter given: the general path, same update


def _paths_tol(adapted, reference: torch.Tensor) -> float:
    """Fast vs general path: both evaluate the same learned mean and solve the same via-point Gram
    (size M, condition number ``adapted.condition_number()``) in different orders of operations,
    so each is off by at most c * M * eps * cond * |result|; their difference by the sum of both."""
    return solve_tol(adapted.condition_number(), reference, reference.dtype, n=adapted.weights.shape[-1], paths=2)


def _assert_matches_general(adapted, model, vias, grid) -> None:
    reference = _general(model, vias, grid)
    torch.testing.assert_close(adapted(grid), reference, rtol=0, atol=_paths_tol(adapted, reference))


@pytest.mark.parametrize("spec", [f + lin for f in FAMILIES for lin in ("", "+linear")])
@pytest.mark.parametrize("batched", [False, True])
def test_value_kernel_equals_the_derivative_code(spec, batched):
    g = torch.Generator().manual_seed(3)
    d = 3
    kernel = TimeKernel(spec, torch.rand(d, generator=g, dtype=F64) + 0.5, torch.rand(d, generator=g, dtype=F64) + 0.2,
                        torch.rand(d, generator=g, dtype=F64) if "linear" in spec else None, center=0.7)
    shape = (4,) if batched else ()
    t1 = torch.rand(*shape, 7, generator=g, dtype=F64) * 3
    t2 = torch.rand(*shape, 9, generator=g, dtype=F64) * 3
    fast = _value_kernel(kernel._view_cache(), t1, t2)
    # the mixed-order code path (tensor orders) evaluates the same covariance independently
    slow = kernel(t1, t2, torch.zeros(t1.shape, dtype=torch.long), torch.zeros(t2.shape, dtype=torch.long))
    assert fast.shape == slow.shape == (*shape, d, 7, 9)
    # closed-form kernel values, no solve: a few roundings of each value's magnitude, twice
    torch.testing.assert_close(fast, slow, rtol=rounding_tol(n=8, paths=2), atol=rounding_tol(slow, n=8, paths=2))


def test_fast_path_is_taken_and_equals_the_general_path(model):
    vias = tp.ViaPoints(t=T_VIA, y=Y_VIA)
    fast = model.adapt(vias)
    general = model.adapt(vias, jitter=0.0)
    assert fast._hot is not None and general._hot is None  # the two paths really differ
    train = model.train_t.clone()
    other = torch.linspace(-0.2, 3.1, 257, dtype=F64)
    for grid in (train, other, T_VIA):
        reference = general(grid)
        torch.testing.assert_close(fast(grid), reference, rtol=0, atol=_paths_tol(general, reference))
    for name in ("weights", "correction"):  # the solve's result itself, and it times k(t, t_v)
        reference = general.weights if name == "weights" else general.correction(other)
        ours = fast.weights if name == "weights" else fast.correction(other)
        torch.testing.assert_close(ours, reference, rtol=0, atol=_paths_tol(general, reference))
    # the variance k(t, t) - k K^-1 k cancels down from the prior variance: the bound scales with that
    prior_variance = model.predict(other)[1]  # the model's variance, what the correction subtracts from
    torch.testing.assert_close(fast.variance(other), general.variance(other), rtol=0, atol=_paths_tol(general, prior_variance))
    velocity = general.derivative(other, 1)
    torch.testing.assert_close(fast.derivative(other, 1), velocity, rtol=0, atol=_paths_tol(general, velocity))
    torch.testing.assert_close(fast.prior(other), general.prior(other))
    # cond from two factors of the same Gram: cond's own relative error is ~ eps * cond
    torch.testing.assert_close(fast.condition_number(), general.condition_number(), rtol=solve_tol(general.condition_number(), paths=2), atol=0)
    # exact via-points: the residual at them is the solve's forward error, eps * cond * M of the data's scale
    assert float(((fast(T_VIA) - Y_VIA) / model.y_scale).abs().max()) < solve_tol(fast.condition_number(), Y_VIA / model.y_scale, n=3)


def test_the_grid_prepared_from_the_last_evaluation(model):
    """An adaptation prepares the grid the last one was evaluated on in its own kernel call; the
    answer on it, and on any other grid after it, is the general path's."""
    grid = torch.linspace(0.1, 2.9, 333, dtype=F64)
    model.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA))(grid)  # remembered
    g = torch.Generator().manual_seed(1)
    for _ in range(3):
        t_via = torch.sort(torch.rand(3, generator=g, dtype=F64) * 3).values
        vias = tp.ViaPoints(t=t_via, y=torch.randn(3, 2, generator=g, dtype=F64))
        adapted = model.adapt(vias)
        assert adapted._spare is not None and torch.equal(adapted._spare, grid)
        _assert_matches_general(adapted, model, vias, grid)
    other = torch.linspace(0.0, 3.0, 101, dtype=F64)  # prepared for nothing: computed on demand
    _assert_matches_general(adapted, model, vias, other)
    # a grid written to in place after it was remembered is not mistaken for the old one
    mine = torch.linspace(0.0, 3.0, 50, dtype=F64)
    model.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA))(mine)
    mine.add_(0.01)
    vias = tp.ViaPoints(t=T_VIA, y=Y_VIA)
    _assert_matches_general(model.adapt(vias), model, vias, mine)


@pytest.mark.parametrize("batch", [(), (5,), (2, 3)])
def test_fast_batch_equals_loop_and_general(model, batch):
    g = torch.Generator().manual_seed(7)
    y = Y_VIA + 0.3 * torch.randn(*batch, 3, 2, generator=g, dtype=F64)
    grid = torch.linspace(0, 3, 120, dtype=F64)
    adapted = model.adapt(tp.ViaPoints(t=T_VIA, y=y))
    out = adapted(grid)
    assert out.shape == (*batch, 120, 2)
    _assert_matches_general(adapted, model, tp.ViaPoints(t=T_VIA, y=y), grid)
    flat = y.reshape(-1, 3, 2)
    loop = torch.stack([model.adapt(tp.ViaPoints(t=T_VIA, y=flat[i]))(grid) for i in range(flat.shape[0])])
    # batch vs loop: the same solve per set, batched or not; each within the solve's bound
    torch.testing.assert_close(out.reshape(-1, 120, 2), loop, rtol=0, atol=_paths_tol(adapted, loop))


def test_repeated_times_reuse_the_factor_and_stay_exact(model):
    g = torch.Generator().manual_seed(2)
    grid = model.train_t.clone()
    for _ in range(4):
        y = Y_VIA + torch.randn(3, 2, generator=g, dtype=F64)
        vias = tp.ViaPoints(t=T_VIA, y=y)
        adapted = model.adapt(vias)
        _assert_matches_general(adapted, model, vias, grid)
        # exact via-points: the residual is the solve's forward error, eps * cond * M of the data's scale
        assert float(((adapted(T_VIA) - y) / model.y_scale).abs().max()) < solve_tol(adapted.condition_number(), y / model.y_scale, n=3)


def test_what_the_fast_path_leaves_to_the_general_one(model):
    """NaN, noise, directions, per-set times, a float32 set for a float64 model, via-points closer
    than the kernel resolves, times outside the range: the general path's answers and errors."""
    grid = torch.linspace(0, 3, 60, dtype=F64)
    y_nan = Y_VIA.clone()
    y_nan[1, 0] = float("nan")
    for vias in (tp.ViaPoints(t=T_VIA, y=y_nan), tp.ViaPoints(t=T_VIA, y=Y_VIA, noise=1e-3),
                 tp.ViaPoints(t=T_VIA, y=Y_VIA, direction=torch.ones(3, 2, dtype=F64)),
                 tp.ViaPoints(t=T_VIA.expand(2, 3), y=Y_VIA.expand(2, 3, 2)),
                 tp.ViaPoints(t=T_VIA.float(), y=Y_VIA.float())):
        adapted = model.adapt(vias)
        assert adapted._hot is None
        _assert_matches_general(adapted, model, vias, grid)
    twin = tp.ViaPoints(t=torch.tensor([0.5, 0.5 + 1e-9, 2.0], dtype=F64), y=Y_VIA[[0, 0, 2]])
    assert model.adapt(twin)._hot is None  # merged by the general path
    with pytest.raises(ValueError, match="closer than the kernel resolves"):
        model.adapt(tp.ViaPoints(t=torch.tensor([0.5, 0.5 + 1e-9], dtype=F64), y=Y_VIA[:2]))
    with pytest.raises(ValueError, match="outside the demonstrated range"):
        model.adapt(tp.ViaPoints(t=torch.tensor([0.5, 3.5], dtype=F64), y=Y_VIA[:2]))


def test_state_changes_are_seen(model):
    """The fast path keeps what it reads from the model per fitted state: a converted, re-loaded
    or re-fitted model adapts as a fresh one does."""
    import copy

    vias = tp.ViaPoints(t=T_VIA, y=Y_VIA)
    grid = torch.linspace(0, 3, 80, dtype=F64)
    clone = copy.deepcopy(model)
    clone.adapt(vias)(grid)  # warm its caches (hot state, factors, last grid) in float64
    clone.to(torch.float32)
    out32 = clone.adapt(vias.to(torch.float32))(grid.float())
    assert out32.dtype == torch.float32
    fresh = copy.deepcopy(model).to(torch.float32)  # converted without any cache warmed
    torch.testing.assert_close(out32, fresh.adapt(vias.to(torch.float32))(grid.float()), rtol=0, atol=0)
    clone.load_state_dict(model.state_dict())
    reloaded, reference = clone.adapt(vias), model.adapt(vias)(grid)
    torch.testing.assert_close(reloaded(grid), reference, rtol=0, atol=_paths_tol(reloaded, reference))  # same solve, fresh caches
    t = torch.linspace(0, 3, 200, dtype=F64)
    clone.fit([tp.Demonstration(t, curve(t) + 0.5)])  # shifted demonstration: shifted prior
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        refit = clone.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA + 0.5))(grid)
    # standardisation removes the shift up to rounding, which L-BFGS's stopping test (tolerance_change 1e-7)
    # may turn into slightly different hyperparameters: 1e-6, far below a wrong prior (0.5)
    torch.testing.assert_close(refit, model.adapt(vias)(grid) + 0.5, rtol=1e-6, atol=1e-6)


def test_fast_path_and_uniform_paths_on_gpu(model):
    """Where CUDA is present: the latency path, the prepared grid, the sampled Adapter and the
    angle-addition paths give the CPU's answers on the GPU."""
    from conftest import cuda_or_skip

    device = cuda_or_skip()
    gpu = tp.GPMovementPrimitive(kernel=model.kernel_.spec, noise_floor=1e-3)
    gpu.load_state_dict(model.state_dict())
    gpu = gpu.to(device)
    grid = torch.linspace(0, 3, 400, dtype=F64)
    vias = tp.ViaPoints(t=T_VIA, y=Y_VIA)
    for _ in range(2):  # the second call prepares the grid in the joint kernel call
        adapted = gpu.adapt(vias.to(device))
        assert adapted._hot is not None
        out = adapted(grid.to(device))
        assert out.device.type == "cuda"
        reference = model.adapt(vias)(grid)  # the GPU's kernels round differently: the two-path solve bound
        torch.testing.assert_close(out.cpu(), reference, rtol=0, atol=_paths_tol(adapted, reference))
    on_train = gpu.adapt(vias.to(device))(gpu.train_t)
    reference = model.adapt(vias)(model.train_t)
    torch.testing.assert_close(on_train.cpu(), reference, rtol=0, atol=_paths_tol(adapted, reference))
    seed = 4
    cpu_paths = model.adapter(T_VIA, grid, n_samples=3, generator=torch.Generator().manual_seed(seed), n_features=64)
    gpu_paths = gpu.adapter(T_VIA.to(device), grid.to(device), n_samples=3,
                            generator=torch.Generator(device=device).manual_seed(seed), n_features=64)
    out = gpu_paths.update(Y_VIA.to(device))
    assert out.shape == cpu_paths.update(Y_VIA).shape == (3, 400, 2) and out.device.type == "cuda"
    # the two devices' generators draw different paths: each meets the via-points exactly
    at_vias = gpu.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA).to(device), n_samples=3,
                        generator=torch.Generator(device=device).manual_seed(seed), n_features=64)(T_VIA.to(device))
    exact = model.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA))  # its Gram, the samples' too (same kernel, same times)
    assert float(((at_vias.cpu() - Y_VIA) / model.y_scale).abs().max()) < solve_tol(exact.condition_number(), Y_VIA / model.y_scale, n=3)
    prior = gpu.kernel_.sample_paths(3, 64, torch.Generator(device=device).manual_seed(seed))
    g = grid.to(device)
    from torchpwlfd.kernels import _uniform_step

    direct = prior._features(g, 0)
    # angle addition accumulates one rounding of the features' magnitude per grid step
    torch.testing.assert_close(prior._uniform(g, _uniform_step(g), 0), direct, rtol=0, atol=rounding_tol(direct, n=g.shape[0], paths=2))
