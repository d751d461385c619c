"""Baselines: closed forms, cross-checks (sklearn EM, gmr GMR, movement_primitives ProMP), and
reproduction of held-out frames where each method is known to work (several demonstrations in
varied frames), next to its failure with one demonstration."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch

from torchpwlfd import metrics
from torchpwlfd.baselines import (
    Frame,
    SyntheticTaskParameterizedGMM,
    TaskParameterizedGMM,
    TaskParameterizedGPR,
    TaskParameterizedProMP,
    as_frame,
    deform_to_frames,
    endpoint_frames,
    gaussian_mixture_regression,
    gaussian_product,
    perturb_frame,
    rotation_matrix_2d,
)
from torchpwlfd.baselines.tpgmm import fit_task_parameterized_gmm, time_based_initialization

from conftest import rounding_tol, solve_tol

F64 = torch.float64


pytestmark = pytest.mark.usefixtures("one_torch_thread")


# --- a task-parameterized data set: one curve carried by varied start/end frames --------------

N = 100
TAU = torch.linspace(0.0, 1.0, N, dtype=F64)
T = 2.0 * TAU
BASE = torch.stack([10.0 * TAU, 3.0 * torch.sin(math.pi * TAU) * torch.cos(math.pi * TAU)], -1)
BASE_START, BASE_END = Frame([0.0, 0.0], 0.0), Frame([10.0, 0.0], 0.0)


def carried_curve(start: Frame, end: Frame) -> torch.Tensor:
    """The base curve, its beginning attached to ``start`` and its end to ``end`` (linear blend in
    time; written independently of the library's smoothstep deformation)."""
    with_start = (BASE - BASE_START.origin) @ start.rotation.T + start.origin
    with_end = (BASE - BASE_END.origin) @ end.rotation.T + end.origin
    w = TAU.unsqueeze(-1)
    return (1.0 - w) * with_start + w * with_end


def frame_data_set(n_demos=10, spread=2.0, turn=0.3, seed=1):
    g = torch.Generator().manual_seed(seed)

    def u(scale):
        return float((2.0 * torch.rand(1, generator=g, dtype=F64) - 1.0) * scale)

    frames = [
        (Frame([u(spread), u(spread)], u(turn)), Frame([10.0 + u(spread), u(spread)], u(turn))) for _ in range(n_demos)
    ]
    return torch.stack([carried_curve(*f) for f in frames]), [list(f) for f in frames]


HELD_OUT = [Frame([0.7, -0.5], 0.09), Frame([11.0, 1.0], -0.15)]


def relative_error(trajectory, truth):
    return float((trajectory - truth).norm(dim=-1).max() / metrics.trajectory_extent(truth))


# --- frames and Gaussian products -------------------------------------------------------------


def test_frame_round_trip_and_conventions():
    frame = Frame([1.0, 2.0], math.pi / 2)
    # a rotation by fl(pi / 2) (cos = 6e-17) and a shift: a few roundings of the coordinates (<= 3)
    tol = rounding_tol(3.0, n=4)
    np.testing.assert_allclose(frame.to_global(torch.tensor([1.0, 0.0], dtype=F64)).numpy(), [1.0, 3.0], rtol=0, atol=tol)
    np.testing.assert_allclose(frame.to_local(torch.tensor([1.0, 3.0], dtype=F64)).numpy(), [1.0, 0.0], rtol=0, atol=tol)
    np.testing.assert_allclose(frame.direction.numpy(), [0.0, 1.0], rtol=0, atol=tol)
    assert frame.angle == pytest.approx(math.pi / 2)
    x = torch.randn(7, 2, dtype=F64, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(frame.to_local(frame.to_global(x)), x)
    turned = Frame.from_direction([0.0, 0.0], [1.0, 1.0]).moved([1.0, 0.0], math.pi / 4)
    assert turned.angle == pytest.approx(math.pi / 2)
    np.testing.assert_allclose(turned.origin.numpy(), [1.0, 0.0])
    assert as_frame(([0.0, 0.0], 0.3)).angle == pytest.approx(0.3)
    sheared = Frame([0.0, 0.0, 0.0], torch.tensor([[2.0, 1.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 3.0]]))
    torch.testing.assert_close(sheared.to_local(sheared.to_global(x[:, :1].expand(7, 3))), x[:, :1].expand(7, 3))


def test_frame_bad_input():
    with pytest.raises(ValueError, match="rotation"):
        Frame([0.0, 0.0], [[1.0, 2.0], [2.0, 4.0]])
    with pytest.raises(ValueError, match="rotation"):
        Frame([0.0, 0.0], torch.eye(3))
    with pytest.raises(ValueError, match="angle"):
        Frame([0.0, 0.0, 0.0], 0.5)
    with pytest.raises(ValueError, match="origin"):
        Frame(torch.zeros(2, 2), 0.0)
    with pytest.raises(ValueError, match="direction"):
        Frame.from_direction([0.0, 0.0], [0.0, 0.0])
    with pytest.raises(TypeError, match="frame"):
        as_frame("start")


def test_gaussian_product_closed_form_and_batch():
    # 1-D: N(a, s) N(b, r) ∝ N((a r + b s) / (s + r), s r / (s + r)).
    mean, cov = gaussian_product(torch.tensor([[1.0], [3.0]], dtype=F64), torch.tensor([[[1.0]], [[3.0]]], dtype=F64))
    assert float(mean) == pytest.approx((1.0 * 3.0 + 3.0 * 1.0) / 4.0)
    assert float(cov) == pytest.approx(3.0 / 4.0)
    g = torch.Generator().manual_seed(2)
    a = torch.randn(3, 2, 4, 3, 3, generator=g, dtype=F64)
    covs = a @ a.transpose(-1, -2) + 0.1 * torch.eye(3, dtype=F64)
    means = torch.randn(3, 2, 4, 3, generator=g, dtype=F64)
    m, c = gaussian_product(means, covs)
    for i in range(2):
        for j in range(4):
            precision = sum(torch.linalg.inv(covs[p, i, j]) for p in range(3))
            expected_cov = torch.linalg.inv(precision)
            expected_mean = expected_cov @ sum(torch.linalg.solve(covs[p, i, j], means[p, i, j]) for p in range(3))
            torch.testing.assert_close(c[i, j], expected_cov)
            torch.testing.assert_close(m[i, j], expected_mean)


# --- TP-GMM: EM and GMR cross-checks ----------------------------------------------------------


def noisy_curve_data(n=300, seed=0):
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, n)
    return np.c_[t, np.sin(3 * t) + 0.05 * rng.standard_normal(n), np.cos(2 * t) + 0.05 * rng.standard_normal(n)]


def test_em_with_one_frame_equals_sklearn_gaussian_mixture():
    from sklearn.mixture import GaussianMixture

    x = noisy_curve_data()
    data = torch.tensor(x)[None]
    reg = torch.full((1, 3), 1e-5, dtype=F64)
    priors, means, covs = time_based_initialization(data, 5, reg)
    ours = fit_task_parameterized_gmm(data, priors, means, covs, reg, max_iter=25, tol=0.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # tol=0 never "converges"; both run exactly 25 iterations
        reference = GaussianMixture(
            5,
            covariance_type="full",
            reg_covar=1e-5,
            max_iter=25,
            tol=0.0,
            weights_init=priors.numpy(),
            means_init=means[0].numpy(),
            precisions_init=np.linalg.inv(covs[0].numpy()),
            random_state=0,
        ).fit(x)
    assert ours["n_iter"] == 25
    # 25 EM steps, each with 3 x 3 solves of the components' covariances (cond <= C), in two libraries;
    # EM contracts towards its fixed point, so the steps' errors add rather than grow
    cond = torch.linalg.cond(ours["covariances"][0]).max()
    steps = 25 * 3
    np.testing.assert_allclose(ours["priors"].numpy(), reference.weights_, rtol=0, atol=solve_tol(cond, 1.0, n=steps, paths=2))
    np.testing.assert_allclose(ours["means"][0].numpy(), reference.means_, rtol=0,
                               atol=solve_tol(cond, np.abs(x).max(), n=steps, paths=2))
    np.testing.assert_allclose(ours["covariances"][0].numpy(), reference.covariances_, rtol=0,
                               atol=solve_tol(cond, ours["covariances"][0], n=steps, paths=2))


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_em_over_two_frames_never_decreases_the_likelihood(dtype):
    positions, frames = frame_data_set(n_demos=4)
    model = TaskParameterizedGMM(n_components=6)
    local = model._local_data(positions, frames)
    data = torch.cat([T.expand(2, 4, N).unsqueeze(-1), local], -1).reshape(2, 4 * N, 3).to(dtype)
    reg = model._regularization(data)
    init = time_based_initialization(data, 6, reg)
    history = [fit_task_parameterized_gmm(data, *init, reg, max_iter=k, tol=0.0)["log_likelihood"] for k in range(1, 12)]
    # EM never decreases the likelihood in exact arithmetic; each value is the mean of 4N log-sum-exps
    # of nearly one sign (mean |term| within 0.1 % of |mean|, measured), off by c n eps |LL|, n = 4N,
    # both values (rounding_tol). Validated by the float32 case: every step rises by >= 4.4e-3 in both
    # dtypes, above that bound at float32's eps (1.4e-3) and far above it at float64's (2.7e-12)
    assert all(b >= a - rounding_tol(abs(a), dtype, n=4 * N, paths=2) for a, b in zip(history, history[1:]))
    assert history[-1] > history[0] + 1e-3


def test_gmr_equals_gmr_package_for_the_same_mixture():
    from gmr import GMM

    data = torch.tensor(noisy_curve_data())[None]
    fitted = TaskParameterizedGMM(n_components=5, reg_covar=1e-5).fit_data(data)
    priors, means, covs = fitted.priors_, fitted.means_[0], fitted.covariances_[0]
    reference = GMM(5, priors=priors.numpy(), means=means.numpy(), covariances=covs.numpy())
    t_query = np.linspace(-0.1, 1.1, 60)
    mean, cov = gaussian_mixture_regression(priors, means, covs, torch.tensor(t_query))
    # Gaussian conditionals of 5 components (solves of cond <= C) and their responsibilities, two libraries
    cond = torch.linalg.cond(covs).max()
    np.testing.assert_allclose(mean.numpy(), reference.predict(np.array([0]), t_query[:, None]), rtol=0,
                               atol=solve_tol(cond, mean, n=5 * 3, paths=2))
    conditional = reference.condition([0], [0.37]).to_mvn()
    mean_1, cov_1 = gaussian_mixture_regression(priors, means, covs, torch.tensor([0.37], dtype=F64))
    np.testing.assert_allclose(mean_1[0].numpy(), conditional.mean, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(cov_1[0].numpy(), conditional.covariance, rtol=1e-6, atol=1e-9)
    # A single-input GMR of one component is the Gaussian conditional, in closed form.
    m1, c1 = gaussian_mixture_regression([1.0], means[:1], covs[:1], torch.tensor([0.2], dtype=F64))
    s = covs[0]
    expected = means[0, 1:] + s[1:, 0] / s[0, 0] * (0.2 - means[0, 0])
    torch.testing.assert_close(m1[0], expected)
    torch.testing.assert_close(c1[0], s[1:, 1:] - torch.outer(s[1:, 0], s[0, 1:]) / s[0, 0])


def test_tpgmm_global_mixture_is_the_product_of_transformed_frame_gaussians():
    positions, frames = frame_data_set(n_demos=5)
    model = TaskParameterizedGMM(n_components=4).fit(positions, T, frames)
    new = [Frame([1.0, 2.0], 0.4), Frame([9.0, -1.0], -0.2)]
    _, means, covs = model.global_mixture(new)
    c = 2
    precision, information = torch.zeros(3, 3, dtype=F64), torch.zeros(3, dtype=F64)
    for j, frame in enumerate(new):
        a = torch.eye(3, dtype=F64)
        a[1:, 1:] = frame.rotation
        b = torch.cat([torch.zeros(1, dtype=F64), frame.origin])
        sigma = a @ model.covariances_[j, c] @ a.T
        precision += torch.linalg.inv(sigma)
        information += torch.linalg.solve(sigma, a @ model.means_[j, c] + b)
    torch.testing.assert_close(covs[c], torch.linalg.inv(precision))
    torch.testing.assert_close(means[c], torch.linalg.solve(precision, information))


# --- ProMP cross-checks with movement_primitives ------------------------------------------------


def promp_data(n_demos=6):
    rng = np.random.default_rng(0)
    t = np.linspace(0.0, 1.0, 101)
    y = np.stack(
        [np.c_[np.sin(3 * t) * (1 + 0.1 * k), np.cos(2 * t) + 0.05 * k * t] + 0.01 * rng.standard_normal((101, 2)) for k in range(n_demos)]
    )
    return t, y


IDENTITY = Frame([0.0, 0.0], 0.0)


def test_promp_weight_distribution_equals_movement_primitives():
    from movement_primitives.promp import ProMP

    t, y = promp_data()
    ours = TaskParameterizedProMP(n_basis=8, reg_covar=0.0).fit(y, t, [[IDENTITY]] * len(y))
    reference = ProMP(n_dims=2, n_weights_per_dim=8)
    weights = np.stack([reference.weights(t.copy(), demo, lmbda=1e-12) for demo in y])  # copies: it rescales T in place
    # ridge regression on the same normalised basis: normal equations of cond(Phi^T Phi) (~7 here), two
    # libraries; the weights' covariance is off by twice |w| times that; the trajectory Phi w by it (rows sum to 1)
    phi = ours.basis(t)
    cond = torch.linalg.cond(phi.mT @ phi)
    w_tol = solve_tol(cond, weights, n=len(t), paths=2)
    np.testing.assert_allclose(ours.weight_means_[0].numpy(), weights.mean(0), rtol=0, atol=w_tol)
    np.testing.assert_allclose(ours.weight_covariances_[0].numpy(), np.cov(weights.T, bias=True), rtol=0,
                               atol=2 * float(np.abs(weights).max()) * w_tol)
    reference.from_weight_distribution(weights.mean(0), np.cov(weights.T, bias=True))
    np.testing.assert_allclose(ours.adapt([IDENTITY], t).numpy(), reference.mean_trajectory(t.copy()), rtol=0, atol=w_tol)


def test_promp_via_point_conditioning_equals_movement_primitives():
    from movement_primitives.promp import ProMP

    t, y = promp_data()
    ours = TaskParameterizedProMP(n_basis=8, reg_covar=1e-4).fit(y, t, [[IDENTITY]] * len(y))
    mean, cov = ours.weight_distribution([IDENTITY])
    via_t, via_y = [0.3, 0.8], [[0.2, 0.5], [0.9, -0.1]]
    reference = ProMP(n_dims=2, n_weights_per_dim=8).from_weight_distribution(mean.numpy().copy(), cov.numpy().copy())
    for tv, yv in zip(via_t, via_y):
        reference = reference.condition_position(np.array(yv), 1e-6 * np.eye(2), t=tv, t_max=1.0)
    cond_mean, cond_cov = ours.weight_distribution([IDENTITY], via_t=via_t, via_y=via_y, via_noise=1e-6)
    # conditioning solves H Sigma H^T + sigma^2 I; the basis rows have norm <= 1, so its condition
    # number is at most 1 + |Sigma| / sigma^2; we condition on both via-points at once, the reference in turn
    sys_cond = 1.0 + float(torch.linalg.eigvalsh(cov).max()) / 1e-6
    mean_tol = solve_tol(sys_cond, cond_mean, n=4, paths=2)
    np.testing.assert_allclose(cond_mean.numpy(), reference.weight_mean, rtol=0, atol=mean_tol)
    np.testing.assert_allclose(cond_cov.numpy(), reference.weight_cov, rtol=0, atol=solve_tol(sys_cond, cov, n=4, paths=2))
    trajectory = ours.adapt([IDENTITY], t, via_t=via_t, via_y=via_y, via_noise=1e-6)
    np.testing.assert_allclose(trajectory.numpy(), reference.mean_trajectory(t.copy()), rtol=0, atol=mean_tol)  # Phi w, rows sum to 1


def test_promp_exact_via_points_and_free_coordinates():
    t, y = promp_data()
    model = TaskParameterizedProMP(n_basis=8).fit(y, t, [[IDENTITY]] * len(y))
    times = torch.tensor([0.3, 0.8], dtype=F64)
    trajectory = model.adapt([IDENTITY], times, via_t=times, via_y=[[0.2, 0.5], [0.9, -0.1]], via_noise=0.0)
    np.testing.assert_allclose(trajectory.numpy(), [[0.2, 0.5], [0.9, -0.1]], atol=1e-8)
    free = model.adapt([IDENTITY], times, via_t=times, via_y=[[0.2, float("nan")], [float("nan"), float("nan")]])
    unconditioned = model.adapt([IDENTITY], times)
    assert float(free[0, 0]) == pytest.approx(0.2, abs=1e-8)
    assert abs(float(free[0, 1] - unconditioned[0, 1])) > 1e-4  # correlated with x, so it moves
    with pytest.raises(ValueError, match="via_y"):
        model.weight_distribution([IDENTITY], via_t=[0.3], via_y=[[0.1, 0.2, 0.3]])
    with pytest.raises(ValueError, match="via_noise"):
        model.weight_distribution([IDENTITY], via_t=[0.3], via_y=[[0.1, 0.2]], via_noise=-1.0)


def test_promp_frame_transform_in_weight_space_is_exact():
    # One frame: adapting to a moved frame is the rigid motion of the original reproduction.
    t, y = promp_data()
    model = TaskParameterizedProMP(n_basis=8).fit(y, t, [[IDENTITY]] * len(y))
    moved = Frame([2.0, -1.0], 0.7)
    expected = moved.to_global(model.adapt([IDENTITY], t))
    torch.testing.assert_close(model.adapt([moved], t), expected)


# --- reproduction where the methods are known to work ---------------------------------------


@pytest.mark.parametrize(
    "make, tolerance",
    [
        (lambda: TaskParameterizedGMM(n_components=8), 0.04),
        (lambda: TaskParameterizedProMP(n_basis=15), 0.012),
        (lambda: TaskParameterizedGPR(n_components=8), 0.025),
    ],
    ids=["tp-gmm", "tp-promp", "tp-gpr"],
)
def test_held_out_frames_are_reproduced_from_varied_demonstrations(make, tolerance):
    positions, frames = frame_data_set()
    truth = carried_curve(*HELD_OUT)
    many = relative_error(make().fit(positions, T, frames).adapt(HELD_OUT, T), truth)
    one = relative_error(make().fit(positions[0], T, frames[0]).adapt(HELD_OUT, T), truth)
    assert many < tolerance
    assert one > 2.5 * many  # one demonstration carries no information on how the frames matter


def test_tpgmm_and_tppromp_are_equivariant_under_a_common_rigid_motion():
    positions, frames = frame_data_set(n_demos=6)
    motion = Frame([5.0, -3.0], 1.1)
    moved_positions = motion.to_global(positions)
    moved_frames = [[Frame(motion.to_global(f.origin), motion.rotation @ f.rotation) for f in pair] for pair in frames]
    moved_held_out = [Frame(motion.to_global(f.origin), motion.rotation @ f.rotation) for f in HELD_OUT]
    for make in (lambda: TaskParameterizedGMM(n_components=6), lambda: TaskParameterizedProMP(n_basis=12)):
        original = make().fit(positions, T, frames).adapt(HELD_OUT, T)
        moved = make().fit(moved_positions, T, moved_frames).adapt(moved_held_out, T)
        torch.testing.assert_close(moved, motion.to_global(original), rtol=1e-6, atol=1e-6)


def test_tpgpr_interpolates_its_training_tasks_and_ignores_frames_with_one_demonstration():
    positions, frames = frame_data_set()
    model = TaskParameterizedGPR(n_components=10, noise=1e-8).fit(positions, T, frames)
    # At a training task the GPR returns that demonstration's own GMM: its GMR is close to it.
    assert relative_error(model.adapt(frames[3], T), positions[3]) < 0.01
    single = TaskParameterizedGPR(n_components=10).fit(positions[0], T, frames[0])
    torch.testing.assert_close(single.adapt(HELD_OUT, T), single.adapt(frames[0], T))
    zero_mean = TaskParameterizedGPR(n_components=10, prior_mean="zero").fit(positions[0], T, frames[0])
    far = [Frame([30.0, 30.0], 2.0), Frame([40.0, 30.0], 2.0)]
    assert float(zero_mean.adapt(far, T).norm(dim=-1).max()) < 1e-3  # shrinks to the zero prior mean


# --- synthetic demonstrations -------------------------------------------------------------------


def test_deformation_carries_the_ends_with_their_frames():
    y = carried_curve(BASE_START, BASE_END)
    source = endpoint_frames(y)
    target = [source[0].moved([1.0, -2.0], 0.5), source[1].moved([-1.5, 1.0], -0.8)]
    deformed = deform_to_frames(y, T, source, target)
    # the ends are moved by the frames' rigid motions: a few roundings of the coordinates
    tol = rounding_tol(y.abs().max() + 3.0, n=8)
    np.testing.assert_allclose(deformed[0].numpy(), target[0].origin.numpy(), rtol=0, atol=tol)
    np.testing.assert_allclose(deformed[-1].numpy(), target[1].origin.numpy(), rtol=0, atol=tol)
    # The smoothstep is flat to second order at the ends: the end directions turn with the frames.
    assert float(metrics.start_cos(deformed, target[0].direction)) > 0.9999
    assert float(metrics.end_cos(deformed, target[1].direction)) > 0.9999
    torch.testing.assert_close(deform_to_frames(y, T, source, source), y)
    with pytest.raises(ValueError, match="source_frames"):
        deform_to_frames(y, T, source[:1], target)


def test_synthetic_tpgmm_reproduces_a_new_deformation_of_its_single_demonstration():
    y = carried_curve(BASE_START, BASE_END)
    source = endpoint_frames(y)
    extent = float(metrics.trajectory_extent(y))
    model = SyntheticTaskParameterizedGMM(
        n_synthetic=30, max_offset=0.3, max_rotation=0.8, generator=torch.Generator().manual_seed(0), n_components=8
    ).fit(y, T, source)
    assert model.synthetic_positions_.shape == (31, N, 2)
    g = torch.Generator().manual_seed(5)
    target = [perturb_frame(f, 0.15 * extent, 0.4, g) for f in source]
    truth = deform_to_frames(y, T, source, target)
    assert relative_error(model.adapt(target, T), truth) < 0.05
    plain = TaskParameterizedGMM(n_components=8).fit(y, T, source)
    assert relative_error(plain.adapt(target, T), truth) > 3 * relative_error(model.adapt(target, T), truth)


def test_synthetic_tpgmm_is_reproducible_for_a_seed():
    y = carried_curve(BASE_START, BASE_END)
    source = endpoint_frames(y)

    def run(seed):
        model = SyntheticTaskParameterizedGMM(n_synthetic=5, generator=torch.Generator().manual_seed(seed), n_components=5)
        return model.fit(y, T, source).adapt(HELD_OUT, T)

    torch.testing.assert_close(run(3), run(3), rtol=0.0, atol=0.0)
    assert float((run(3) - run(4)).abs().max()) > 1e-6


# --- the common interface's input checks -------------------------------------------------------


def test_interface_rejects_bad_input():
    positions, frames = frame_data_set(n_demos=2)
    model = TaskParameterizedGMM(n_components=4)
    with pytest.raises(ValueError, match="fitted"):
        model.adapt(HELD_OUT, T)
    with pytest.raises(ValueError, match="t"):
        model.fit(positions, T[:-1], frames)
    with pytest.raises(ValueError, match="frames"):
        model.fit(positions, T, frames[:1])
    with pytest.raises(ValueError, match="same number of frames"):
        model.fit(positions, T, [frames[0], frames[1][:1]])
    with pytest.raises(ValueError, match="positions"):
        model.fit(positions[..., 0], T, frames)
    model.fit(positions, T, frames)
    with pytest.raises(ValueError, match="frames"):
        model.adapt(HELD_OUT[:1], T)
    with pytest.raises(ValueError, match="t must"):
        model.adapt(HELD_OUT, T.reshape(2, -1))
    with pytest.raises(ValueError, match="n_components"):
        TaskParameterizedGMM(n_components=0)
    with pytest.raises(ValueError, match="too many"):
        TaskParameterizedGMM(n_components=150).fit(positions, T, frames)
    with pytest.raises(ValueError, match="prior_mean"):
        TaskParameterizedGPR(prior_mean="median")
    with pytest.raises(ValueError, match="overlap"):
        TaskParameterizedProMP(overlap=1.5)
    with pytest.raises(TypeError, match="generator"):
        SyntheticTaskParameterizedGMM(generator=0)
    with pytest.raises(ValueError, match="two frames"):
        SyntheticTaskParameterizedGMM(n_synthetic=2).fit(positions[0], T, frames[0][:1])


def test_rotation_matrix_2d_batches():
    angles = torch.tensor([[0.0, math.pi / 2], [math.pi, -math.pi / 2]], dtype=F64)
    r = rotation_matrix_2d(angles)
    assert r.shape == (2, 2, 2, 2)
    np.testing.assert_allclose(r[0, 1].numpy(), [[0.0, -1.0], [1.0, 0.0]], rtol=0, atol=rounding_tol(1.0))  # cos(fl(pi / 2)) = 6e-17
    torch.testing.assert_close(r @ r.transpose(-1, -2), torch.eye(2, dtype=F64).expand(2, 2, 2, 2))


# --- device discipline -------------------------------------------------------------------------


def test_baselines_adapt_under_a_meta_default_device():
    """Models fitted on CPU adapt to new CPU frames under ``torch.set_default_device("meta")``:
    every tensor they make follows their inputs, none lands on the default device."""
    positions, frames = frame_data_set(n_demos=4)
    y = carried_curve(BASE_START, BASE_END)
    models = {
        "tp-gmm": TaskParameterizedGMM(n_components=4, max_iter=30).fit(positions, T, frames),
        "tp-gmm-reg": TaskParameterizedGMM(n_components=4, reg_covar=1e-3, max_iter=30).fit(positions, T, frames),
        "tp-promp": TaskParameterizedProMP(n_basis=8).fit(positions, T, frames),
        "tp-gpr": TaskParameterizedGPR(n_components=4, max_iter=30).fit(positions, T, frames),
        "tp-gmm-synthetic": SyntheticTaskParameterizedGMM(
            n_synthetic=3, generator=torch.Generator().manual_seed(0), n_components=4, max_iter=30
        ).fit(y, T, endpoint_frames(y)),
    }
    via_t = torch.tensor([0.4, 1.6], dtype=F64)
    via_y = torch.tensor([[3.0, 0.5], [8.0, float("nan")]], dtype=F64)
    expected = {name: model.adapt(HELD_OUT, T) for name, model in models.items()}
    expected_via = models["tp-promp"].adapt(HELD_OUT, T, via_t=via_t, via_y=via_y, via_noise=1e-6)
    moved_frame = HELD_OUT[0].moved(torch.tensor([0.5, -0.2], dtype=F64), 0.3)
    perturbed = perturb_frame(HELD_OUT[1], 1.0, 0.4, torch.Generator().manual_seed(1))
    try:
        torch.set_default_device("meta")
        got = {name: model.adapt(HELD_OUT, T) for name, model in models.items()}
        got_via = models["tp-promp"].adapt(HELD_OUT, T, via_t=via_t, via_y=via_y, via_noise=1e-6)
        got_moved = HELD_OUT[0].moved(torch.tensor([0.5, -0.2], dtype=F64, device="cpu"), 0.3)
        got_perturbed = perturb_frame(HELD_OUT[1], 1.0, 0.4, torch.Generator().manual_seed(1))
    finally:
        torch.set_default_device("cpu")
    for name, trajectory in [*got.items(), ("tp-promp via-points", got_via)]:
        assert trajectory.device.type == "cpu", name
        assert bool(torch.isfinite(trajectory).all()), name
    for name in models:
        torch.testing.assert_close(got[name], expected[name], rtol=0, atol=0, msg=name)
    torch.testing.assert_close(got_via, expected_via, rtol=0, atol=0)
    for before, after in ((moved_frame, got_moved), (perturbed, got_perturbed)):
        assert after.origin.device.type == "cpu" and after.rotation.device.type == "cpu"
        torch.testing.assert_close(after.origin, before.origin, rtol=0, atol=0)
        torch.testing.assert_close(after.rotation, before.rotation, rtol=0, atol=0)
