"""GPMovementPrimitive: learning from LASA demonstrations (via-points, heteroscedastic noise,
outlier envelope), the posterior against an explicit Cholesky closed form and GPyTorch's own,
batch-of-D against a loop over dimensions, save/load, bad input, kernel selection, float32."""

from __future__ import annotations

import math
import pickle
import warnings

import pytest
import torch

import torchpwlfd as tp

from conftest import learned_mean_tol, rounding_tol, solve_tol

F64 = torch.float64


@pytest.fixture(scope="module")
def heee():
    return tp.data.load_lasa("heee")  # 7 demonstrations, (1000,) s and (1000, 2) mm


@pytest.fixture(scope="module")
def one_demo_model(heee):
    """The default primitive (kernel="auto") on one demonstration, its end points as via-points."""
    demo = heee[0]
    vias = tp.ViaPoints(t=demo.t[[0, -1]], y=demo.y[[0, -1]])
    return tp.GPMovementPrimitive().fit([demo], via_points=vias)


@pytest.fixture(scope="module")
def seven(heee):
    """All 7 demonstrations; fit aligns them by DTW."""
    return tp.GPMovementPrimitive(kernel="matern52").fit(heee)


@pytest.fixture(scope="module")
def aligned(heee):
    return tp.data.align(heee)


def curve3(t: torch.Tensor) -> torch.Tensor:
    return torch.stack([torch.sin(3 * t) + 0.3 * t, 2 * torch.cos(2.3 * t) - 0.2 * t * t, 0.5 * torch.sin(7 * t) + t], -1)


@pytest.fixture(scope="module")
def small():
    """A fast primitive on a synthetic 2-D curve, for the input checks."""
    t = torch.linspace(0, 2, 80, dtype=F64)
    return tp.GPMovementPrimitive(kernel="rbf", optimizer_iterations=5).fit([tp.Demonstration(t, curve3(t)[:, :2])])


# --- learning from one demonstration --------------------------------------------------------------


def test_one_demonstration_passes_its_via_points_and_reproduces_the_demonstration(heee, one_demo_model, record_property):
    demo = heee[0]
    t, y = demo.t, demo.y
    data_range = y.amax(0) - y.amin(0)
    mean, var = one_demo_model.predict(t)
    via_error = ((mean[[0, -1]] - y[[0, -1]]).abs() / data_range).max()
    via_variance = (var[[0, -1]] / y.var(0)).max()
    rmse = ((mean - y).pow(2).mean(0).sqrt() / data_range).max()
    print(f"\nheee, 1 demo, kernel {one_demo_model.kernel_.spec}: via error {float(via_error):.2e} of range, "
          f"variance {float(via_variance):.2e} of data variance, RMSE {float(rmse):.2e} of range")
    record_property("heee_one_demo_rmse_over_range", float(rmse))
    assert via_error < 1e-6
    assert via_variance < 1e-8
    assert rmse < 1e-3  # measured 7e-5..9e-5 (per dimension)
    # away from the via-points the variance is larger: the via-points, not the floor, pin the ends
    assert float((var[400:600] / y.var(0)).min()) > 10 * float(via_variance)


def test_heteroscedastic_noise_follows_the_spread_of_the_aligned_demonstrations(seven, aligned):
    from scipy.stats import spearmanr

    assert seven.noise_.shape == (1000, 2)
    torch.testing.assert_close(seven.demo_t, aligned[0].t, rtol=0, atol=0)  # fit aligned exactly as align() does
    spread = torch.stack([a.y for a in aligned]).var(0)  # (N, D) empirical variance across demonstrations
    for d in range(2):
        rho = spearmanr(seven.noise_[:, d].numpy(), spread[:, d].numpy()).statistic
        pearson = torch.corrcoef(torch.stack([seven.noise_[:, d], spread[:, d]]))[0, 1]
        print(f"\ndim {d}: Spearman {rho:.3f}, Pearson {float(pearson):.3f}")
        assert rho > 0.8 and pearson > 0.8  # measured 0.93 / 0.99 and 0.94 / 0.95
    total = spread.sum(-1)
    high, low = total > total.quantile(0.8), total < total.quantile(0.2)
    ratio = seven.noise_[high].mean(0) / seven.noise_[low].mean(0)
    assert bool((ratio > 5).all()), ratio  # measured 44 and 22


def outlier_demo(aligned, offset):
    """A demonstration equal to the per-time mean of the others, shifted by ``offset`` on a segment."""
    y = torch.stack([a.y for a in aligned]).mean(0)
    y[400:550] += offset
    return tp.Demonstration(aligned[0].t, y)


def test_outlier_segment_is_rejected_by_the_envelope(seven, aligned):
    data = torch.stack([a.y for a in aligned])
    offset = 0.3 * (data.amax((0, 1)) - data.amin((0, 1)))
    demos = aligned + [outlier_demo(aligned, offset)]
    robust = tp.GPMovementPrimitive(kernel="matern52", align=False).fit(demos)
    t = aligned[0].t
    without, _ = seven.predict(t)
    with_outlier, _ = robust.predict(t)
    shift = ((with_outlier - without).abs() / offset).max()
    # a plain mean over 8 demonstrations would move by offset / 8 on the segment
    print(f"\noutlier: largest change of the mean {float(shift):.4f} x offset (a plain mean: 0.125)")
    assert shift < 0.05  # measured 0.021
    # the envelope rejects the whole offset segment and nothing else of that demonstration
    inliers = tp.noise.local_statistics(demos).inliers[7]
    assert not bool(inliers[400:550].any())
    assert bool(inliers[:400].all()) and bool(inliers[550:].all())


def test_outlier_segment_is_rejected_through_dtw_alignment(heee, seven):
    """The same through fit's own alignment: raw demonstrations plus one with an offset segment."""
    data = torch.stack([d.y for d in heee])
    offset = 0.3 * (data.amax((0, 1)) - data.amin((0, 1)))
    y = heee[3].y.clone()
    y[400:550] += offset
    robust = tp.GPMovementPrimitive(kernel="matern52").fit(heee + [tp.Demonstration(heee[3].t, y)])
    t = seven.demo_t
    change = ((robust.predict(t)[0] - seven.predict(t)[0]).abs() / offset).max(-1).values
    print(f"\noutlier through DTW: largest change {float(change.max()):.4f}, on the segment "
          f"{float(change[420:530].max()):.4f}, mean {float(change.mean()):.4f} x offset")
    assert float(change[420:530].max()) < 0.25 * 0.125  # measured 0.009; a plain mean: 0.125
    assert float(change.max()) < 0.1 and float(change.mean()) < 0.02  # measured 0.033, 0.008 (an 8th demo re-weights)


# --- posterior against closed forms ----------------------------------------------------------------


def test_posterior_matches_explicit_cholesky_closed_form(heee, one_demo_model):
    m = one_demo_model
    x, y, r, k = m.train_t, m.train_y, m.train_noise, m.kernel_
    t = torch.linspace(0, float(heee[0].t[-1]), 333, dtype=F64)
    chol = torch.linalg.cholesky(k(x, x) + torch.diag_embed(r))  # (D, N, N), no jitter
    kxs = k(t, x)  # (D, T, N)
    mean = m.y_offset + m.y_scale * (kxs @ torch.cholesky_solve(y.unsqueeze(-1), chol)).squeeze(-1).T
    var = m.y_scale.pow(2) * (k.diag(t) - (kxs * torch.cholesky_solve(kxs.mT, chol).mT).sum(-1)).T
    ours_mean, ours_var = m.predict(t)
    # two Cholesky solves of one Gram, each backward stable: the means k(t, X) alpha differ by the
    # rounding of sums of |k| |alpha| (which cancel to the data's size)
    assert float((ours_mean - mean).abs().max()) < learned_mean_tol(m, t)
    prior = m.y_scale.pow(2) * k.diag(t).T  # the cancellation k(t,t) - v'v loses digits relative to this
    # an N-term sum bounded by the prior variance (|v|^2 <= k(t, t)), rounded twice
    assert float(((ours_var - var).abs() / prior).max()) < rounding_tol(n=x.shape[0], paths=2)


def test_posterior_matches_gpytorch(heee, one_demo_model):
    import gpytorch

    m = one_demo_model
    t = torch.linspace(0, float(heee[0].t[-1]), 333, dtype=F64)
    gp = m.gpytorch_model()
    assert not gp.training and not gp.likelihood.training
    x = (t - m.kernel_.center).reshape(1, -1, 1).expand(m.n_dims, -1, 1)
    with torch.no_grad(), warnings.catch_warnings(), gpytorch.settings.max_cholesky_size(100_000), \
            gpytorch.settings.fast_pred_var(False):
        warnings.simplefilter("ignore")
        posterior = gp(x)
    mean = posterior.mean.T * m.y_scale + m.y_offset
    var = posterior.variance.T * m.y_scale.pow(2)
    ours_mean, ours_var = m.predict(t)
    # GPyTorch's own Cholesky solve of the same Gram: as against the closed form above
    assert float((ours_mean - mean).abs().max()) < learned_mean_tol(m, t)
    prior = m.y_scale.pow(2) * m.kernel_.diag(t).T
    assert float(((ours_var - var).abs() / prior).max()) < rounding_tol(n=m.train_t.shape[0], paths=2)


# --- batch of D against a loop over dimensions --------------------------------------------------------


@pytest.mark.parametrize("spec", ["rbf", "matern52+linear"])
def test_batch_of_dimensions_equals_loop_without_refinement(spec):
    t = torch.linspace(0, 2, 200, dtype=F64)
    y = curve3(t)
    tq = torch.linspace(-0.1, 2.1, 157, dtype=F64)
    batch = tp.GPMovementPrimitive(kernel=spec, optimizer_iterations=0).fit([tp.Demonstration(t, y)])
    mean, var = batch.predict(tq)
    for d in range(3):
        alone = tp.GPMovementPrimitive(kernel=spec, optimizer_iterations=0).fit([tp.Demonstration(t, y[:, d:d + 1])])
        m1, v1 = alone.predict(tq)
        # the starting lengthscale is a statistic of the N samples per dimension: an N-term reduction
        torch.testing.assert_close(alone.kernel_.lengthscale[0], batch.kernel_.lengthscale[d], rtol=rounding_tol(n=t.numel(), paths=2), atol=0)
        # batched vs single Cholesky of the same Gram: the mean's and the variance's rounding, as above
        torch.testing.assert_close(m1[:, 0], mean[:, d], rtol=0, atol=learned_mean_tol(alone, tq))
        prior = float((batch.kernel_.diag(tq)[d] * batch.y_scale[d] ** 2).max())
        torch.testing.assert_close(v1[:, 0], var[:, d], rtol=0, atol=rounding_tol(prior, n=t.numel(), paths=2))


def test_batch_of_dimensions_equals_loop_with_refinement():
    """The marginal likelihood is a sum over dimensions, so the joint optimum is the per-dimension one;
    L-BFGS takes joint steps, hence a looser tolerance (measured: mean 3e-7 of range, lengthscale 4e-4)."""
    t = torch.linspace(0, 2, 200, dtype=F64)
    y = curve3(t)
    tq = torch.linspace(0, 2, 157, dtype=F64)
    batch = tp.GPMovementPrimitive(kernel="rbf", optimizer_iterations=30).fit([tp.Demonstration(t, y)])
    start = tp.GPMovementPrimitive(kernel="rbf", optimizer_iterations=0).fit([tp.Demonstration(t, y)])
    mean, var = batch.predict(tq)
    for d in range(3):
        alone = tp.GPMovementPrimitive(kernel="rbf", optimizer_iterations=30).fit([tp.Demonstration(t, y[:, d:d + 1])])
        m1, v1 = alone.predict(tq)
        assert abs(float(alone.kernel_.lengthscale[0] / batch.kernel_.lengthscale[d]) - 1) < 1e-2
        assert float((m1[:, 0] - mean[:, d]).abs().max()) < 1e-5 * float(y[:, d].max() - y[:, d].min())
        assert float((v1[:, 0] - var[:, d]).abs().max()) < 1e-2 * float(var[:, d].max())
    # the refinement did move the hyperparameters (else this test would be the one above)
    assert float((batch.kernel_.lengthscale / start.kernel_.lengthscale - 1).abs().max()) > 1e-2


# --- save / load ----------------------------------------------------------------------------------


def test_save_load_round_trip_is_exact(one_demo_model, tmp_path):
    path = tmp_path / "model.pt"
    one_demo_model.save(path)
    loaded = tp.GPMovementPrimitive.load(path)
    t = torch.linspace(-0.5, 5.0, 301, dtype=F64)
    (mean, var), (mean2, var2) = one_demo_model.predict(t), loaded.predict(t)
    assert torch.equal(mean, mean2)  # the saved weights: the same product
    # the variance comes from the factor, recomputed on load (not saved): the same matrix factored
    # again agrees to a backward-stable solve's bound, n eps cond(K + R) of the prior variance
    k = one_demo_model.kernel_
    gram = k(one_demo_model.train_t, one_demo_model.train_t) + torch.diag_embed(one_demo_model.train_noise)
    n = one_demo_model.train_t.shape[0]
    bound = solve_tol(torch.linalg.cond(gram), (k.diag(t) * one_demo_model.y_scale[:, None] ** 2).max(), n=n, paths=2)
    assert float((var - var2).abs().max()) <= bound
    assert loaded.kernel_.spec == one_demo_model.kernel_.spec
    assert loaded.selection_summary_ == one_demo_model.selection_summary_
    assert loaded.time_range == one_demo_model.time_range
    vias = tp.ViaPoints(t=[1.0, 3.0], y=[[0.0, 0.0], [-10.0, 5.0]])
    assert torch.equal(one_demo_model.adapt(vias)(t), loaded.adapt(vias)(t))  # restored bit for bit: same ops, same data
    # the file holds tensors and plain data only
    state = torch.load(path, weights_only=True)
    assert isinstance(state, dict) and state["_extra_state"]["class"] == "GPMovementPrimitive"
    assert torch.equal(state["alpha"], one_demo_model.alpha)  # saved and read back: no arithmetic
    with pytest.raises(ValueError, match="^map_location 'gpu'"):
        tp.GPMovementPrimitive.load(path, map_location="gpu")
    assert torch.equal(tp.GPMovementPrimitive.load(path, map_location="cpu").predict(t)[0], one_demo_model.predict(t)[0])  # same ops, same data


class _Payload:
    """Unpickling this would run code (set a flag): a weights_only load must refuse it."""

    ran = False

    def __reduce__(self):
        return (_mark_ran, ())


def _mark_ran():
    _Payload.ran = True
    return {}


def test_load_never_unpickles_code(small, tmp_path):
    path = tmp_path / "evil.pt"
    state = small.state_dict()
    state["payload"] = _Payload()
    torch.save(state, path)
    with pytest.raises(pickle.UnpicklingError):
        tp.GPMovementPrimitive.load(path)
    assert not _Payload.ran


def test_loading_a_foreign_or_tampered_state_raises(small, tmp_path):
    t = torch.linspace(0, 1, 40, dtype=F64)
    pose = tp.PoseDemonstration(t, torch.stack([t, t * t, 1 - t], -1),
                                tp.orientation.quaternion_exp(torch.stack([0.3 * t, 0 * t, 0.1 * t], -1)))
    pose_model = tp.PoseMovementPrimitive(kernel="rbf", optimizer_iterations=0).fit([pose])
    with pytest.raises(ValueError, match="not from a GPMovementPrimitive"):
        tp.GPMovementPrimitive().load_state_dict(pose_model.state_dict())
    pose_model.save(tmp_path / "pose.pt")
    with pytest.raises(ValueError, match="not from a GPMovementPrimitive"):
        tp.GPMovementPrimitive.load(tmp_path / "pose.pt")

    good = small.state_dict()
    tampered = dict(good, train_noise=good["train_noise"][:, :-1])
    with pytest.raises(ValueError, match=r"state_dict\['train_noise'\] has shape"):
        tp.GPMovementPrimitive().load_state_dict(tampered)
    tampered = dict(good, y_scale=torch.ones(3, dtype=F64))
    with pytest.raises(ValueError, match=r"state_dict\['y_scale'\] has shape \(3,\), expected \(2,\)"):
        tp.GPMovementPrimitive().load_state_dict(tampered)
    tampered = {k: v for k, v in good.items() if k != "alpha"}
    with pytest.raises(ValueError, match="missing \\['alpha'\\]"):
        tp.GPMovementPrimitive().load_state_dict(tampered)
    with pytest.raises(ValueError, match="unfitted"):
        tp.GPMovementPrimitive().load_state_dict(tp.GPMovementPrimitive().state_dict())
    # a failed load leaves the target as it was
    target = tp.GPMovementPrimitive(kernel="rbf", optimizer_iterations=5).fit(
        [tp.Demonstration(t, torch.stack([torch.sin(t), t], -1))])
    before = target.predict(t)[0]
    with pytest.raises(ValueError):
        target.load_state_dict(dict(good, train_y=good["train_y"][:1]))
    assert torch.equal(target.predict(t)[0], before)  # a refused load leaves the state: same ops, same data


# --- bad input ---------------------------------------------------------------------------------------

T = torch.linspace(0, 2, 80, dtype=F64)
Y = curve3(T)[:, :2]


def _with(tensor, index, value):
    out = tensor.clone()
    out[index] = value
    return out


@pytest.mark.parametrize(
    "make, error, message",
    [
        (lambda: tp.Demonstration(_with(T, 5, float("nan")), Y), ValueError, "^t contains NaN or Inf"),
        (lambda: tp.Demonstration(_with(T, 5, math.inf), Y), ValueError, "^t contains NaN or Inf"),
        (lambda: tp.Demonstration(T, _with(Y, (3, 1), float("nan"))), ValueError, "^y contains NaN or Inf"),
        (lambda: tp.Demonstration(T, _with(Y, (3, 0), -math.inf)), ValueError, "^y contains NaN or Inf"),
        (lambda: tp.Demonstration(T.flip(0), Y), ValueError, "^t must be strictly increasing"),
        (lambda: tp.Demonstration(_with(T, 7, float(T[6])), Y), ValueError, "^t has duplicate times"),
        (lambda: tp.Demonstration(T, Y[:-1]), ValueError, "^t and y must have the same length"),
        (lambda: tp.Demonstration(T, Y.reshape(80, 1, 2)), ValueError, r"^y must have shape \(N, D\)"),
        (lambda: tp.Demonstration(T[:0], Y[:0]), ValueError, "^t must hold at least 1"),
        (lambda: tp.Demonstration(["a"], [[1.0]]), TypeError, "^t must be a real numeric array"),
        (lambda: tp.GPMovementPrimitive().fit([tp.Demonstration(T[:1], Y[:1])]), ValueError, r"^demos\[0\] has 1 sample"),
        (lambda: tp.GPMovementPrimitive().fit([tp.Demonstration(T, Y), tp.Demonstration(T, Y[:, :1])]), ValueError,
         "^demos must all have the same output dimension D"),
        (lambda: tp.GPMovementPrimitive().fit([]), ValueError, "^demos is empty"),
        (lambda: tp.GPMovementPrimitive().fit("heee"), TypeError, "^demos must be"),
        (lambda: tp.GPMovementPrimitive().fit([tp.Demonstration(T, Y), Y]), TypeError, r"^demos\[1\] must be a Demonstration"),
        (lambda: tp.GPMovementPrimitive(align=False).fit([tp.Demonstration(T, Y), tp.Demonstration(2 * T, Y)]),
         ValueError, "^demos have different time stamps"),
        (lambda: tp.GPMovementPrimitive(kernel="rbf").fit([tp.Demonstration(T, Y)], via_points=tp.ViaPoints(t=[2.5], y=[[0.0, 0.0]])),
         ValueError, r"^via_points times must lie in the demonstrated range \[0, 2\]"),
        (lambda: tp.GPMovementPrimitive(kernel="rbf").fit([tp.Demonstration(T, Y)], via_points=tp.ViaPoints(t=[1.0], y=[[0.0, 0, 0]])),
         ValueError, "^via_points have D = 3"),
        (lambda: tp.GPMovementPrimitive(kernel="rbf").fit([tp.Demonstration(T, Y)], via_points=[1.0]), TypeError, "^via_points must be"),
        (lambda: tp.GPMovementPrimitive(noise_floor=float("nan")).fit([tp.Demonstration(T, Y)]), ValueError, "^noise_floor contains NaN"),
        (lambda: tp.GPMovementPrimitive(noise_floor=math.inf).fit([tp.Demonstration(T, Y)]), ValueError, "^noise_floor contains NaN"),
        (lambda: tp.GPMovementPrimitive(noise_floor=[1e-3, -1e-3]).fit([tp.Demonstration(T, Y)]), ValueError, "^noise_floor must be positive"),
        (lambda: tp.GPMovementPrimitive(envelope_k=float("nan")), ValueError, "^envelope_k must be positive and finite"),
        (lambda: tp.GPMovementPrimitive(via_noise=-1.0), ValueError, "^via_noise"),
        (lambda: tp.GPMovementPrimitive(kernel="gaussian"), ValueError, "^kernel 'gaussian' is not supported"),
        (lambda: tp.GPMovementPrimitive(dtype=torch.float16), TypeError, "^dtype must be"),
        (lambda: tp.GPMovementPrimitive().predict(T), ValueError, "not fitted yet"),
        (lambda: tp.GPMovementPrimitive().adapt(tp.ViaPoints(t=[1.0], y=[[0.0, 0.0]])), ValueError, "not fitted yet"),
        (lambda: tp.GPMovementPrimitive().save("never-written.pt"), ValueError, "not fitted yet"),
    ],
)
def test_bad_input_raises_naming_the_argument(make, error, message):
    with pytest.raises(error, match=message):
        make()


def test_bad_times_for_a_fitted_model(small):
    with pytest.raises(ValueError, match="^t contains NaN or Inf"):
        small.predict(torch.tensor([0.5, float("nan")], dtype=F64))
    with pytest.raises(ValueError, match=r"^t must be 1-D \(T,\)"):
        small.predict(torch.zeros(2, 3, dtype=F64))
    with pytest.raises(ValueError, match="^t is on the 'meta' device"):
        small.predict(T.to("meta"))
    with pytest.raises(ValueError, match="^via_points time 2.5 s lies outside the demonstrated range"):
        small.adapt(tp.ViaPoints(t=[2.5], y=[[0.0, 0.0]]))
    with pytest.raises(ValueError, match="^order must be"):
        small.predict_derivative(T, order=3)


def test_via_point_outside_the_range_is_allowed_with_extrapolate():
    model = tp.GPMovementPrimitive(kernel="rbf", optimizer_iterations=5).fit(
        [tp.Demonstration(T, Y)], via_points=tp.ViaPoints(t=[2.3], y=[[1.0, -1.0]]), extrapolate=True)
    mean, var = model.predict(torch.tensor([2.3], dtype=F64))
    torch.testing.assert_close(mean, torch.tensor([[1.0, -1.0]], dtype=F64), rtol=0, atol=1e-6)
    assert model.time_range == (0.0, 2.0)  # the demonstrated range is still the demonstration's


def test_cuda_device_mismatch_raises():
    from conftest import cuda_or_skip

    device = cuda_or_skip()
    model = tp.GPMovementPrimitive(kernel="rbf", optimizer_iterations=0).fit([tp.Demonstration(T, Y)])
    with pytest.raises(ValueError, match="^t is on cuda"):
        model.predict(T.to(device))


def test_a_failing_fit_leaves_the_model_unchanged(small):
    t = torch.linspace(0, 2, 301, dtype=F64)
    mean0, var0 = small.predict(t)
    state0 = {k: v.clone() for k, v in small.state_dict().items() if isinstance(v, torch.Tensor)}
    failing = [
        lambda: small.fit([tp.Demonstration(T, Y)], via_points=tp.ViaPoints(t=[3.0], y=[[0.0, 0.0]])),
        lambda: small.fit([tp.Demonstration(T, Y)], via_points=tp.ViaPoints(t=[1.0], y=[[0.0, 0.0]], direction=[[1.0, 0]])),
        lambda: small.fit([tp.Demonstration(T, 3 * Y), tp.Demonstration(T, Y[:, :1])]),
        lambda: small.fit([tp.Demonstration(T[:1], 3 * Y[:1])]),
    ]
    for fit in failing:
        with pytest.raises(ValueError):
            fit()
        mean, var = small.predict(t)
        assert torch.equal(mean, mean0) and torch.equal(var, var0)  # a failed fit leaves the state: same ops, same data
    for key, value in small.state_dict().items():
        if isinstance(value, torch.Tensor):
            assert torch.equal(value, state0[key]), key  # identity: a failed fit writes nothing


def test_caller_tensors_are_never_modified():
    t = torch.linspace(0, 2, 80, dtype=F64)
    y = curve3(t)[:, :2].clone()
    t_via, y_via = torch.tensor([0.0, 2.0], dtype=F64), torch.tensor([[0.5, 0.5], [float("nan"), 1.0]], dtype=F64)
    grid = torch.linspace(0, 2, 50, dtype=F64)
    copies = [x.clone() for x in (t, y, t_via, y_via, grid)]
    demo = tp.Demonstration(t, y)
    model = tp.GPMovementPrimitive(kernel="rbf", optimizer_iterations=5).fit([demo], via_points=tp.ViaPoints(t=t_via, y=y_via))
    model.predict(grid)
    model.adapt(tp.ViaPoints(t=t_via, y=y_via))(grid)
    for x, x0 in zip((t, y, t_via, y_via, grid), copies):
        torch.testing.assert_close(x, x0, rtol=0, atol=0, equal_nan=True)
    # nor aliased: changing them afterwards changes nothing
    before = model.predict(grid)[0]
    y.add_(100.0)
    t_via.add_(1.0)
    assert torch.equal(demo.y, copies[1]) and torch.equal(model.predict(grid)[0], before)  # no aliasing: same ops, same data


# --- kernel selection, reproducibility, float32 --------------------------------------------------------


def test_auto_kernel_selection_is_reported_and_reproducible():
    t = torch.linspace(0, 2, 150, dtype=F64)
    demo = tp.Demonstration(t, curve3(t)[:, :2])
    first = tp.GPMovementPrimitive(seed=3).fit([demo])
    second = tp.GPMovementPrimitive(seed=3).fit([demo])
    selection = first.selection_
    assert abs(sum(selection.probabilities.values()) - 1) < rounding_tol(n=len(selection.probabilities))  # normalised
    assert set(selection.probabilities) == set(first.candidates)
    assert selection.chosen == first.kernel_.spec == first.selection_summary_["kernel"]
    assert selection.chosen not in selection.discarded
    assert selection.probabilities[selection.chosen] == max(selection.probabilities[c] for c in first.candidates
                                                             if c not in selection.discarded)
    report = selection.summary()
    assert f"chosen {selection.chosen!r}" in report and all(c in report for c in first.candidates)
    print("\n" + report)
    assert second.selection_.probabilities == selection.probabilities
    for a, b in zip(first.predict(t), second.predict(t)):
        assert torch.equal(a, b)  # the same deterministic fit of the same data: same ops
    # a fixed kernel reports itself with probability 1
    fixed = tp.GPMovementPrimitive(kernel="matern52", optimizer_iterations=0).fit([demo])
    assert fixed.selection_ is None and fixed.selection_summary_ == {"kernel": "matern52", "probabilities": {"matern52": 1.0}}


def test_float32_demonstrations():
    t = torch.linspace(0, 2, 120, dtype=torch.float32)
    y = curve3(t.double()).float()[:, :2]
    model = tp.GPMovementPrimitive(kernel="rbf", optimizer_iterations=5).fit([tp.Demonstration(t, y)])
    reference = tp.GPMovementPrimitive(kernel="rbf", optimizer_iterations=5).fit([tp.Demonstration(t.double(), y.double())])
    assert model.train_t.dtype == F64 and model.chol.dtype == F64  # numerics in float64
    grid = torch.linspace(0, 2, 77, dtype=torch.float32)
    mean, var = model.predict(grid)
    assert mean.dtype == torch.float32 and var.dtype == torch.float32
    mean64, _ = model.predict(grid.double())
    assert mean64.dtype == F64
    # float32 output of the float64 computation on the same times: eps32 x |y| (~1e-7), with a margin
    torch.testing.assert_close(mean, mean64.float(), rtol=0, atol=1e-5)
    # float32 demonstrations: their rounding (eps32) moves the 5-step fit's hyperparameters and the mean
    torch.testing.assert_close(mean64, reference.predict(grid.double())[0], rtol=0, atol=1e-5)
    assert model.adapt(tp.ViaPoints(t=[1.0], y=[[0.0, 0.0]]))(grid).dtype == torch.float32
