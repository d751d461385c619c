"""Bad input to adaptation (adapt, the adapted primitive, Adapter, pathwise_update), and its
numerical stress: conditioning and float32."""

from __future__ import annotations

import warnings

import pytest
import torch

import torchpwlfd as tp

from conftest import learned_mean_tol, lebesgue_constant, solve_tol

from .battery import bad, bad_input_test, F64, _finite, good, INF, mutation, mutation_test, NAN, TE, VE, _with


# --- adapt -----------------------------------------------------------------------------------
def _y_at(c, times, shift=0.2):
    return c.model.predict(torch.as_tensor(times, dtype=F64))[0] + shift


bad("adapt-wrong-D", VE, "via_points have D = 3 but the primitive has D = 2",
    lambda c: c.model.adapt(tp.ViaPoints(t=[0.5], y=[[0.0, 0.0, 0.0]])))
bad("adapt-time-above-range", VE, "via_points time 1.5 s lies outside", lambda c: c.model.adapt(tp.ViaPoints(t=[1.5], y=[[0.0, 0.0]])))
bad("adapt-time-negative", VE, "via_points time -0.1 s lies outside",
    lambda c: c.model.adapt(tp.ViaPoints(t=[0.5, -0.1], y=[[0.0, 0.0], [0.0, 0.0]])))
bad("adapt-not-viapoints", TE, "via_points must be ViaPoints", lambda c: c.model.adapt((c.t[:1], c.y[:1])))
bad("adapt-pose-viapoints-to-gp", TE, "via_points must be ViaPoints",
    lambda c: c.model.adapt(tp.PoseViaPoints(t=[0.5], position=[[0.0, 0.0, 0.0]])))
bad("adapt-close-conflicting", VE, "via_points 0 and 1 are 1e-10 s apart",
    lambda c: c.model.adapt(tp.ViaPoints(t=torch.tensor([0.5, 0.5 + 1e-10], dtype=F64), y=[[0.0, 0.0], [1.0, 1.0]])))
bad("adapt-same-time-conflicting", VE, "via_points 0 and 1 are 0 s apart",
    lambda c: c.model.adapt(tp.ViaPoints(t=[0.5, 0.5], y=[[0.0, 0.0], [1.0, 1.0]])))
bad("adapt-n-samples-zero", VE, "n_samples must be a positive int", lambda c: c.model.adapt(c.vias(), n_samples=0))
bad("adapt-n-samples-bool", VE, "n_samples must be a positive int", lambda c: c.model.adapt(c.vias(), n_samples=True))
bad("adapt-n-samples-float", VE, "n_samples must be a positive int", lambda c: c.model.adapt(c.vias(), n_samples=1.5))
bad("adapt-speed-factor-zero", VE, "speed_factor", lambda c: c.model.adapt(c.vias(), speed_factor=0.0))
bad("adapt-speed-factor-nan", VE, "speed_factor", lambda c: c.model.adapt(c.vias(), speed_factor=NAN))
bad("adapt-jitter-negative", VE, "jitter", lambda c: c.model.adapt(c.vias(), jitter=-1.0))
bad("adapt-n-features-zero", VE, "n_features", lambda c: c.model.adapt(c.vias(), n_samples=2, n_features=0))
bad("adapt-generator-int", TE, "generator must be a torch.Generator", lambda c: c.model.adapt(c.vias(), n_samples=2, generator=5))
bad("adapt-kernel-unknown", VE, "kernel must be 'learned', 'posterior'", lambda c: c.model.adapt(c.vias(), kernel="foo"))
bad("adapt-kernel-int", TE, "kernel must be 'learned', 'posterior'", lambda c: c.model.adapt(c.vias(), kernel=5))
bad("adapted-nan-t", VE, "t contains NaN", lambda c: c.model.adapt(c.vias())(_with(c.grid, 1, NAN)))
bad("adapted-meta-t", VE, "t is on the 'meta' device", lambda c: c.model.adapt(c.vias())(c.grid.to("meta")))
bad("adapted-2d-t", VE, "t must be 1-D", lambda c: c.model.adapt(c.vias())(c.grid[:36].reshape(6, 6)))
bad("adapted-derivative-order-negative", VE, "order must be 0, 1 or 2", lambda c: c.model.adapt(c.vias()).derivative(c.grid, -1))
bad("adapted-derivative-order-float", VE, "order must be 0, 1 or 2", lambda c: c.model.adapt(c.vias()).derivative(c.grid, 1.5))
bad("adapted-variance-meta-t", VE, "t is on the 'meta' device", lambda c: c.model.adapt(c.vias()).variance(c.grid.to("meta")))


def _same_solve(c, adapted, times, reference) -> float:
    """Two evaluations of one adaptation (reordered, batched, through the Adapter): both solves'
    bounds (c * M * eps * cond * |result|) and the learned mean at the via-points rounded two ways."""
    times = torch.as_tensor(times, dtype=F64)
    return solve_tol(adapted.condition_number(), reference, n=times.numel(), paths=2) + learned_mean_tol(
        c.model, times, 0, lebesgue_constant(c.model, times, c.grid))


def _met(c, adapted, times, targets, tol=1e-8):
    out = adapted(torch.as_tensor(times, dtype=F64))
    _finite(out)
    err = float(((out.double() - targets) / c.model.y_scale).abs().nan_to_num(0.0).max())
    assert err < tol, f"via-points missed by {err:.3g} std"
    return out


@good("adapt-unsorted-vias-equal-sorted")
def _(c):
    times = [0.7, 0.2, 0.5]
    y = _y_at(c, times)
    out = c.model.adapt(tp.ViaPoints(t=times, y=y))(c.grid)
    order = [1, 2, 0]
    ref = c.model.adapt(tp.ViaPoints(t=[times[i] for i in order], y=y[order]))(c.grid)
    assert torch.allclose(out, ref, rtol=0, atol=_same_solve(c, c.model.adapt(tp.ViaPoints(t=times, y=y)), times, ref))
    _met(c, c.model.adapt(tp.ViaPoints(t=times, y=y)), times, y)


@good("adapt-vias-1e-10-apart-agreeing-are-merged")
def _(c):
    times = torch.tensor([0.5, 0.5 + 1e-10], dtype=F64)
    y = torch.tensor([[0.3, -0.2], [0.3, -0.2]], dtype=F64)
    adapted = c.model.adapt(tp.ViaPoints(t=times, y=y))
    out = _met(c, adapted, times, y, tol=1e-6)
    assert torch.allclose(adapted(c.grid), c.model.adapt(tp.ViaPoints(t=[0.5], y=y[:1]))(c.grid), atol=1e-6)
    _finite(out)


@good("adapt-vias-1e-10-apart-with-noise")
def _(c):
    times = torch.tensor([0.5, 0.5 + 1e-10], dtype=F64)
    y = torch.tensor([[0.0, 0.0], [0.2, 0.2]], dtype=F64)
    out = c.model.adapt(tp.ViaPoints(t=times, y=y, noise=0.01))(c.grid)
    _finite(out)
    mid = c.model.adapt(tp.ViaPoints(t=times, y=y, noise=0.01))(torch.tensor([0.5], dtype=F64))
    assert bool(((mid - 0.1).abs() < 0.1).all())  # between the two noisy values


@good("adapt-1000-vias-consistent")
def _(c):
    times = torch.linspace(0.0, 1.0, 1000, dtype=F64)
    y = _y_at(c, times, shift=0.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # an ill-conditioned set may warn; it must not fail
        adapted = c.model.adapt(tp.ViaPoints(t=times, y=y))
        _met(c, adapted, times, y, tol=1e-3)
        _finite(adapted(c.grid))


@good("adapt-1000-vias-inconsistent-warns")
def _(c):
    times = torch.linspace(0.0, 1.0, 1000, dtype=F64)
    y = torch.randn(1000, 2, dtype=F64, generator=torch.Generator().manual_seed(0))
    with pytest.warns(UserWarning, match="via-points are met only to"):
        adapted = c.model.adapt(tp.ViaPoints(t=times, y=y))
    _finite(adapted(c.grid))
    assert float(adapted.condition_number().max()) > 1e6


@good("adapt-extrapolate-true")
def _(c):
    y = torch.tensor([[0.5, 0.5]], dtype=F64)
    adapted = c.model.adapt(tp.ViaPoints(t=[1.3], y=y), extrapolate=True)
    _met(c, adapted, [1.3], y)


@good("adapt-float32-vias")
def _(c):
    times = [0.3, 0.7]
    y = _y_at(c, times)
    out = c.model.adapt(tp.ViaPoints(t=torch.tensor(times).float(), y=y.float()))(torch.tensor(times, dtype=F64))
    assert out.dtype == F64
    assert float(((out - y.float().double()) / c.model.y_scale).abs().max()) < 1e-6


@good("adapt-float16-vias")
def _(c):
    y = torch.tensor([[0.5, 0.25]], dtype=torch.float16)
    adapted = c.model.adapt(tp.ViaPoints(t=torch.tensor([0.5], dtype=torch.float16), y=y))
    _met(c, adapted, [0.5], y.double())


@good("adapt-int-vias-equal-float")
def _(c):
    a = c.model.adapt(tp.ViaPoints(t=torch.tensor([0, 1]), y=torch.tensor([[1, 0], [0, 1]])))(c.grid)
    b = c.model.adapt(tp.ViaPoints(t=torch.tensor([0.0, 1.0], dtype=F64), y=torch.tensor([[1.0, 0], [0, 1]], dtype=F64)))(c.grid)
    assert torch.equal(a, b)  # ints convert exactly: same ops on the same values


@good("adapt-noncontiguous-expanded-vias")
def _(c):
    times = torch.tensor([0.3, 0.7], dtype=F64)
    y = _y_at(c, times)
    wide = torch.zeros(2, 4, dtype=F64)
    wide[:, ::2] = y
    ref = c.model.adapt(tp.ViaPoints(t=times, y=y))(c.grid)
    assert torch.equal(c.model.adapt(tp.ViaPoints(t=times, y=wide[:, ::2]))(c.grid), ref)  # a strided view of the same values: copied, same ops
    batch = c.model.adapt(tp.ViaPoints(t=times, y=y.expand(3, 2, 2)))(c.grid)  # expanded batch
    tol = _same_solve(c, c.model.adapt(tp.ViaPoints(t=times, y=y)), times, ref)
    assert batch.shape == (3, 37, 2) and torch.allclose(batch, ref.expand(3, 37, 2), rtol=0, atol=tol)


@good("adapt-all-nan-via-is-free")
def _(c):
    adapted = c.model.adapt(tp.ViaPoints(t=[0.5], y=[[NAN, NAN]]))
    # no correction at all: the learned mean, evaluated twice
    assert torch.allclose(adapted(c.grid), c.model.predict(c.grid)[0], rtol=0, atol=learned_mean_tol(c.model, c.grid))


@good("adapt-partly-nan-via")
def _(c):
    adapted = c.model.adapt(tp.ViaPoints(t=[0.5], y=[[2.0, NAN]]))
    out = adapted(torch.tensor([0.5], dtype=F64))
    assert abs(float(out[0, 0]) - 2.0) < 1e-8
    assert torch.allclose(adapted(c.grid)[:, 1], c.model.predict(c.grid)[0][:, 1], rtol=0,
                          atol=learned_mean_tol(c.model, c.grid))  # the free dimension keeps the mean


@good("adapt-leaves-model-unchanged")
def _(c):
    for _ in range(3):
        c.model.adapt(c.vias(), n_samples=4, generator=torch.Generator().manual_seed(1))(c.grid)


# --- Adapter ---------------------------------------------------------------------------------
bad("adapter-t-via-2d", VE, r"t_via must be 1-D \(M,\)", lambda c: c.model.adapter(torch.zeros(2, 2), c.grid))
bad("adapter-t-via-outside", VE, "lies outside the demonstrated range", lambda c: c.model.adapter([1.3], c.grid))
bad("adapter-update-shape", VE, r"y must have shape \(\*B, 2, 2\)", lambda c: c.model.adapter([0.3, 0.6], c.grid).update(torch.zeros(3, 2)))
bad("adapter-update-inf", VE, "y contains Inf", lambda c: c.model.adapter([0.3, 0.6], c.grid).update(torch.full((2, 2), INF)))
bad("adapter-update-meta", VE, "y is on the 'meta' device", lambda c: c.model.adapter([0.3], c.grid).update(torch.zeros(1, 2, device="meta")))
bad("adapter-direction-missing", VE, "pass direction=", lambda c: c.model.adapter([0.3], c.grid, direction=True).update(torch.zeros(1, 2)))
bad("adapter-n-samples-zero", VE, "n_samples must be a positive int", lambda c: c.model.adapter([0.3], c.grid, n_samples=0))
bad("adapter-n-samples-bool", VE, "n_samples must be a positive int", lambda c: c.model.adapter([0.3], c.grid, n_samples=True))
bad("adapter-n-features-zero", VE, "n_features must be a positive int",
    lambda c: c.model.adapter([0.3], c.grid, n_samples=2, n_features=0))
bad("adapter-generator-type", TypeError, "generator must be a torch.Generator",
    lambda c: c.model.adapter([0.3], c.grid, n_samples=2, generator=0))
bad("adapter-zero-direction", VE, "direction has a zero-length row",
    lambda c: c.model.adapter([0.3], c.grid, direction=True).update(torch.zeros(1, 2), direction=torch.zeros(1, 2)))


@good("adapter-update-nan-equals-masked-adapt")
def _(c):
    y = torch.tensor([[NAN, 0.4], [0.1, 0.2]], dtype=F64)
    out = c.model.adapter([0.3, 0.6], c.grid).update(y)
    masked = c.model.adapt(tp.ViaPoints(t=[0.3, 0.6], y=y))
    assert torch.allclose(out, masked(c.grid), rtol=0, atol=_same_solve(c, masked, [0.3, 0.6], masked(c.grid)))


# --- pathwise_update -------------------------------------------------------------------------
def _pu_args(t=5, m=2):
    g = torch.Generator().manual_seed(3)
    cross = torch.rand(t, m, dtype=F64, generator=g)
    return dict(prior=torch.zeros(t, dtype=F64), prior_at_observations=torch.zeros(m, dtype=F64),
                observations=torch.ones(m, dtype=F64), cross_covariance=cross, gram=torch.eye(m, dtype=F64) * 2)


def _pu(**changes):
    args = _pu_args()
    args.update(changes)
    return tp.pathwise_update(**args)


bad("pathwise-update-nan-observations", VE, "observations contains NaN", lambda c: _pu(observations=torch.tensor([NAN, 1.0], dtype=F64)))
bad("pathwise-update-inf-prior", VE, "prior contains NaN or Inf", lambda c: _pu(prior=torch.full((5,), INF, dtype=F64)))
bad("pathwise-update-gram-shape", VE, "prior_at_observations must have last dimension M = 3", lambda c: _pu(gram=torch.eye(3, dtype=F64)))
bad("pathwise-update-cross-shape", VE, "cross_covariance", lambda c: _pu(cross_covariance=torch.rand(5, 3, dtype=F64)))
bad("pathwise-update-not-positive-definite", VE, "gram .* must be symmetric positive definite", lambda c: _pu(gram=-torch.eye(2, dtype=F64)))
bad("pathwise-update-negative-noise", VE, "noise must be non-negative", lambda c: _pu(noise=-torch.ones(2, dtype=F64)))
bad("pathwise-update-jitter-nan", VE, "jitter", lambda c: _pu(jitter=NAN))
bad("pathwise-update-meta", VE, "prior is on the 'meta' device", lambda c: _pu(prior=torch.zeros(5, device="meta")))


@good("pathwise-update-lists-and-ints-equal-tensors")
def _(c):
    args = _pu_args()
    ref = tp.pathwise_update(**args)
    as_lists = {k: v.tolist() for k, v in args.items()}
    as_lists["gram"] = [[2, 0], [0, 2]]
    assert torch.equal(tp.pathwise_update(**as_lists), ref)  # lists of the same values: same ops, same data
    # closed form: h = K_to G^-1 y
    assert torch.allclose(ref, args["cross_covariance"] @ torch.full((2,), 0.5, dtype=F64))

@mutation("adapt-and-evaluate")
def _(c, x):
    times, y = x(torch.tensor([0.3, 0.6], dtype=F64)), x(torch.tensor([[0.1, NAN], [0.2, 0.3]], dtype=F64))
    vias = tp.ViaPoints(t=times, y=y, direction=x(torch.tensor([[1.0, 0.0], [NAN, NAN]], dtype=F64)))
    for name in ("t", "y", "direction"):
        object.__setattr__(vias, name, x(getattr(vias, name)))  # the very tensors adapt reads
    for kernel in ("learned", "posterior"):
        adapted = c.model.adapt(vias, kernel=kernel)
        grid = x(c.grid)
        adapted(grid)
        adapted.derivative(grid, 1)
        adapted.variance(grid)
    c.model.adapt(vias, n_samples=3, generator=torch.Generator().manual_seed(0))(x(c.grid))

@mutation("Adapter")
def _(c, x):
    adapter = c.model.adapter(x(torch.tensor([0.3, 0.6], dtype=F64)), x(c.grid), direction=True)
    adapter.update(x(torch.zeros(2, 2, dtype=F64)), direction=x(torch.ones(2, 2, dtype=F64)))
    adapter.update(x(torch.tensor([[NAN, 0.0], [0.0, 0.0]], dtype=F64)), direction=x(torch.ones(2, 2, dtype=F64)))

@mutation("pathwise_update")
def _(c, x):
    args = {k: x(v) for k, v in _pu_args().items()}
    tp.pathwise_update(**args, noise=x(torch.full((2,), 0.1, dtype=F64)), jitter=1e-6)

# ------------------------------------------------------------------ numerical stress: conditioning and float32
def test_condition_numbers_are_reported_and_grow_as_vias_crowd(ctx):
    """``condition_number()`` is the 2-norm condition number of the (masked) Gram matrix, and the
    via-points are met to about ``cond x eps`` (float64, rbf, lengthscales 0.38 / 0.57 s here)."""
    conds, errors, tols = [], [], []
    for spacing in (0.3, 0.1, 0.03, 0.01):
        times = 0.5 + spacing * torch.arange(-1, 2, dtype=F64)
        y = _y_at(ctx, times, shift=0.3)
        adapted = ctx.model.adapt(tp.ViaPoints(t=times, y=y))
        gram = ctx.model.kernel_(times, times)
        # cond from the factor vs from an SVD of the Gram: the smallest singular value is accurate
        # to ~ eps * cond relative (cond ~1e8 at the tightest spacing)
        cond = adapted.condition_number()
        assert torch.allclose(cond, torch.linalg.cond(gram), rtol=solve_tol(cond, n=3, paths=2), atol=0)
        conds.append(float(cond.max()))
        residual = ((y - adapted.prior(times)) / ctx.model.y_scale).abs().max()
        # met to the solve's forward error plus the learned mean's rounding at the via-points
        tols.append(solve_tol(cond, residual, n=3) + learned_mean_tol(ctx.model, times, paths=1) / float(ctx.model.y_scale.min()))
        errors.append(float(((adapted(times) - y) / ctx.model.y_scale).abs().max()))
    assert conds == sorted(conds) and conds[0] >= 1.0 and conds[-1] > 1e7
    for tol, error in zip(tols, errors):
        assert error <= tol


def _float32_copy(model):
    import copy

    return copy.deepcopy(model).to(torch.float32)


def test_float32_accuracy_against_float64_on_lasa():
    """Measured (GShape, one demonstration, matern52; errors in units of the data's standard
    deviation, ~12 mm): a float64 model converted with ``.to(torch.float32)`` predicts the mean to
    4e-4, meets value via-points to 1e-7 and value + direction via-points to 1e-4, and the adapted
    trajectory on a grid differs from float64's by 5e-4; a model fitted in float32 (its own
    hyperparameters, 4 % off) differs by 1.3e-3. Over GShape/Angle/Sshape/heee with 1 and 3
    demonstrations the grid differences stay below 2e-3 (0.03 mm): float32 is good enough there,
    and no warning is emitted."""
    demos = tp.data.load_lasa("GShape", n_demos=1)
    m64 = tp.GPMovementPrimitive(kernel="matern52").fit(demos)
    m32 = _float32_copy(m64)
    lo, hi = m64.time_range
    grid = torch.linspace(lo, hi, 300, dtype=F64)
    std = m64.y_scale
    mean_error = float(((m32.predict(grid.float())[0].double() - m64.predict(grid)[0]) / std).abs().max())
    tv = torch.tensor([lo, lo + 0.5 * (hi - lo), hi], dtype=F64)
    yv = m64.predict(tv)[0] + torch.tensor([[5.0, -3.0], [4.0, 6.0], [-2.0, 3.0]], dtype=F64)
    direction = torch.tensor([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]], dtype=F64)
    errors, bounds = {}, {}
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)  # float32 is accurate enough here: no warning
        for name, vias in (("values", tp.ViaPoints(t=tv, y=yv)), ("directions", tp.ViaPoints(t=tv, y=yv, direction=direction))):
            a64, a32 = m64.adapt(vias), m32.adapt(vias.to(torch.float32))
            errors[name] = (
                float(((a32(tv.float()).double() - yv) / std).abs().max()),
                float(((a32(grid.float()).double() - a64(grid)) / std).abs().max()),
                float(((a64(tv) - yv) / std).abs().max()),
            )
            # float64 meets them to the solve's forward error plus the learned mean's rounding
            bounds[name] = solve_tol(a64.condition_number(), (yv - a64.prior(tv)) / std, n=a64.weights.shape[-1]) \
                + learned_mean_tol(m64, tv, 0, paths=1) / float(std.min())
    assert mean_error < 2e-3
    assert errors["values"][0] < 1e-5 and errors["directions"][0] < 1e-3
    assert errors["values"][1] < 3e-3 and errors["directions"][1] < 3e-3
    assert errors["values"][2] < bounds["values"] and errors["directions"][2] < bounds["directions"]
    fitted32 = tp.GPMovementPrimitive(kernel="matern52", dtype=torch.float32).fit([d.to(torch.float32) for d in demos])
    fit_error = float(((fitted32.predict(grid.float())[0].double() - m64.predict(grid)[0]) / std).abs().max())
    assert fit_error < 5e-3
    warnings.warn(
        "float32 vs float64 (GShape, std units): mean %.1e, fitted in float32 %.1e; value vias met to %.1e "
        "(grid %.1e), direction vias met to %.1e (grid %.1e)" % (
            mean_error, fit_error, errors["values"][0], errors["values"][1], errors["directions"][0], errors["directions"][1]),
        UserWarning,
    )


@pytest.mark.parametrize("n_vias", [3, 4, 5])
def test_float32_warns_where_it_is_not_good_enough(ctx, n_vias):
    """Via-points 0.05 s apart (rbf, lengthscales 0.38 / 0.57 s; cond 1.6e5, 3e7, 4e9 for 3, 4, 5
    of them): float64 meets them to < 1e-6 of the data's std without a warning. float32 meets 3 to
    3e-5 (no warning: good enough), but misses 4 or 5 by > 1e-3 and says so."""
    times = 0.3 + 0.05 * torch.arange(n_vias, dtype=F64)
    y = _y_at(ctx, times) + 0.1 * torch.randn(n_vias, 2, dtype=F64, generator=torch.Generator().manual_seed(n_vias))
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        a64 = ctx.model.adapt(tp.ViaPoints(t=times, y=y))
    assert float(((a64(times) - y) / ctx.model.y_scale).abs().max()) < 1e-6
    m32 = _float32_copy(ctx.model)
    if n_vias == 3:
        with warnings.catch_warnings():
            warnings.simplefilter("error", UserWarning)
            a32 = m32.adapt(tp.ViaPoints(t=times.float(), y=y.float()))
        assert float(((a32(times.float()).double() - y) / ctx.model.y_scale).abs().max()) < 1e-4
        return
    with pytest.warns(UserWarning, match=r"via-points are met only to .* in torch.float32.*adapt in float64"):
        a32 = m32.adapt(tp.ViaPoints(t=times.float(), y=y.float()))
    assert float(((a32(times.float()).double() - y) / ctx.model.y_scale).abs().max()) > 1e-3
    assert float(a32.condition_number().max()) * torch.finfo(torch.float32).eps > 1e-3


def test_float64_warns_too_when_the_vias_are_beyond_its_precision(ctx):
    times = 0.3 + 0.05 * torch.arange(8, dtype=F64)
    y = _y_at(ctx, times) + 0.1 * torch.randn(8, 2, dtype=F64, generator=torch.Generator().manual_seed(8))
    with pytest.warns(UserWarning, match=r"via-points are met only to .* in torch.float64"):
        adapted = ctx.model.adapt(tp.ViaPoints(t=times, y=y))
    assert bool(torch.isfinite(adapted(ctx.grid)).all())
    assert float(((adapted(times) - y) / ctx.model.y_scale).abs().max()) > 1e-3  # the warning was due
    # noise on the via-points is the remedy the warning names: no warning, finite, close
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        noisy = ctx.model.adapt(tp.ViaPoints(t=times, y=y, noise=1e-4))
    assert bool(torch.isfinite(noisy(ctx.grid)).all())


def test_adapter_warns_once_where_its_updates_would_miss(ctx):
    """The real-time Adapter precomputes ``G^-1``; where that is inaccurate for the dtype it says so at
    construction (measured on this model: float32 with directions at 0.1 / 0.5 / 0.9 s missed the
    via-points by 0.85 std; float64 there, and float32 without directions, by < 1e-6)."""
    times = torch.tensor([0.1, 0.5, 0.9], dtype=F64)
    m32 = _float32_copy(ctx.model)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        for model, dt, direction in ((ctx.model, F64, False), (ctx.model, F64, True), (m32, torch.float32, False)):
            adapter = model.adapter(times.to(dt), times.to(dt), direction=direction)
            y = _y_at(ctx, times).to(dt)
            out = adapter.update(y, direction=torch.ones_like(y) if direction else None)
            assert float(((out.double() - y.double()) / ctx.model.y_scale).abs().max()) < 1e-5
    with pytest.warns(UserWarning, match="via times of this Adapter are ill-conditioned for torch.float32.*use float64"):
        m32.adapter(times.float(), times.float(), direction=True)
    with pytest.warns(UserWarning, match="via times of this Adapter are ill-conditioned for torch.float64"):
        ctx.model.adapter(0.3 + 0.05 * torch.arange(8, dtype=F64), ctx.grid)


test_bad_input = bad_input_test(__name__)
test_caller_tensors_are_never_mutated = mutation_test(__name__)
