"""Property-based tests (hypothesis) of the pathwise update and of pose composition.

Random kernels (rbf / matern52 with random lengthscales and output scales), random via-point
times and values: the via-points are met, outputs are finite, quaternions are unit, and a batch
gives what a loop over its members gives. Examples are few (2-core machine), deadlines off.
"""

from __future__ import annotations

import math
import warnings

import pytest
import torch

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

import torchpwlfd as tp  # noqa: E402
from conftest import eps, learned_mean_tol, lebesgue_constant, rounding_tol, solve_tol  # noqa: E402
from torchpwlfd.kernels import TimeKernel  # noqa: E402
from torchpwlfd.orientation import (  # noqa: E402
    compose_rotation_vector,
    geodesic_distance,
    make_sign_continuous,
    quaternion_exp,
    quaternion_multiply,
    relative_rotation_vector,
)

F64 = torch.float64
SETTINGS = settings(max_examples=25, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
FAMILY = st.sampled_from(["rbf", "matern52"])


@st.composite
def kernels(draw, max_dims: int = 3):
    d = draw(st.integers(1, max_dims))
    log_ls = draw(st.lists(st.floats(math.log(0.05), math.log(2.0)), min_size=d, max_size=d))
    log_s = draw(st.lists(st.floats(math.log(0.1), math.log(10.0)), min_size=d, max_size=d))
    return TimeKernel(draw(FAMILY), torch.tensor(log_s, dtype=F64).exp(), torch.tensor(log_ls, dtype=F64).exp())


@st.composite
def observation_times(draw, lengthscale: float, max_points: int = 6):
    """Distinct times at least half the (largest) lengthscale apart, so the Gram matrix stays well conditioned."""
    m = draw(st.integers(1, max_points))
    gaps = draw(st.lists(st.floats(0.5, 3.0), min_size=m, max_size=m))
    start = draw(st.floats(-2.0, 2.0))
    return start + lengthscale * torch.tensor(gaps, dtype=F64).cumsum(0)


def _prior(t: torch.Tensor, d: int, seed: int) -> torch.Tensor:
    """A smooth random prior `(D, T)`: a few sines per dimension."""
    g = torch.Generator().manual_seed(seed)
    a, b, c = (torch.rand(3, d, 1, generator=g, dtype=F64) * torch.tensor([3.0, 4.0, 6.0], dtype=F64).reshape(3, 1, 1))
    return a * torch.sin(b * t + c)


# ------------------------------------------------------------------ pathwise_update with random kernels
@SETTINGS
@given(data=st.data())
def test_pathwise_update_meets_observations_with_random_kernels(data):
    kernel = data.draw(kernels())
    d = kernel.n_dims
    t_o = data.draw(observation_times(float(kernel.lengthscale.max())))
    m = t_o.numel()
    seed = data.draw(st.integers(0, 2**16))
    g = torch.Generator().manual_seed(seed)
    y_o = 10 * torch.rand(d, m, generator=g, dtype=F64) - 5
    grid = torch.linspace(float(t_o.min()) - 1, float(t_o.max()) + 1, 50, dtype=F64)
    t_all = torch.cat([grid, t_o])  # the grid, then the observation times themselves
    prior = _prior(t_all, d, seed)
    gram = kernel(t_o, t_o)  # (D, M, M)
    out = tp.pathwise_update(prior, _prior(t_o, d, seed), y_o, kernel(t_all, t_o), gram)
    assert out.shape == (d, t_all.numel()) and bool(torch.isfinite(out).all())
    cond = torch.linalg.cond(gram)
    scale = float((y_o - _prior(t_o, d, seed)).abs().max()) + float(prior.abs().max())  # residual and prior
    # the observations are met to the solve's forward error (backward-stable Cholesky)
    assert float((out[:, -m:] - y_o).abs().max()) <= solve_tol(cond, scale, n=m)
    # closed form, independently: h = prior + K_to (K_oo)^-1 (y - prior(t_o)); LU vs Cholesky: both bounds
    weights = torch.linalg.solve(gram, (y_o - _prior(t_o, d, seed)).unsqueeze(-1))
    expected = prior + (kernel(t_all, t_o) @ weights).squeeze(-1)
    assert torch.allclose(out, expected, rtol=0, atol=solve_tol(cond, scale, n=m, paths=2))


@SETTINGS
@given(data=st.data())
def test_pathwise_update_with_noise_is_the_gp_posterior_mean(data):
    kernel = data.draw(kernels(max_dims=2))
    d = kernel.n_dims
    t_o = data.draw(observation_times(float(kernel.lengthscale.max()), max_points=5))
    m = t_o.numel()
    noise = torch.tensor(data.draw(st.lists(st.floats(1e-4, 1.0), min_size=d * m, max_size=d * m)), dtype=F64).reshape(d, m)
    y_o = torch.tensor(data.draw(st.lists(st.floats(-3, 3), min_size=d * m, max_size=d * m)), dtype=F64).reshape(d, m)
    grid = torch.linspace(float(t_o.min()) - 1, float(t_o.max()) + 1, 40, dtype=F64)
    zero_prior = torch.zeros(d, grid.numel(), dtype=F64)
    out = tp.pathwise_update(zero_prior, torch.zeros(d, m, dtype=F64), y_o, kernel(grid, t_o), kernel(t_o, t_o), noise=noise)
    system = kernel(t_o, t_o) + torch.diag_embed(noise)
    expected = (kernel(grid, t_o) @ torch.linalg.solve(system, y_o.unsqueeze(-1))).squeeze(-1)
    # the noisy system's solve, ours (Cholesky) and LU: both forward-error bounds
    tol = solve_tol(torch.linalg.cond(system), y_o.abs().max(), n=m, paths=2)
    assert bool(torch.isfinite(out).all()) and torch.allclose(out, expected, rtol=0, atol=tol)


@SETTINGS
@given(data=st.data())
def test_pathwise_update_batch_equals_loop_and_vanishes_far_away(data):
    kernel = data.draw(kernels(max_dims=2))
    d = kernel.n_dims
    ls = float(kernel.lengthscale.max())
    n_sets = data.draw(st.integers(1, 4))
    m = data.draw(st.integers(1, 4))
    sets = [data.draw(observation_times(ls, max_points=m)) for _ in range(n_sets)]
    sets = [torch.cat([s, s[-1:] + ls * (1 + torch.arange(m - s.numel(), dtype=F64))]) for s in sets]  # all M long
    far = max(float(s.max()) for s in sets) + 40 * ls + 20.0
    grid = torch.cat([torch.linspace(-3.0, 3.0, 20, dtype=F64), torch.tensor([far], dtype=F64)])
    g = torch.Generator().manual_seed(data.draw(st.integers(0, 2**16)))
    y = torch.randn(n_sets, d, m, generator=g, dtype=F64)
    t_o = torch.stack(sets)  # (B, M)
    prior = torch.zeros(n_sets, d, grid.numel(), dtype=F64)
    batch = tp.pathwise_update(prior, torch.zeros(n_sets, d, m, dtype=F64), y, kernel(grid.expand(n_sets, -1), t_o),
                               kernel(t_o, t_o))
    for b in range(n_sets):
        one = tp.pathwise_update(prior[b], torch.zeros(d, m, dtype=F64), y[b], kernel(grid, t_o[b]), kernel(t_o[b], t_o[b]))
        # the same solve batched and alone: each within c * M * eps * cond * |y|
        tol = solve_tol(torch.linalg.cond(kernel(t_o[b], t_o[b])), y[b].abs().max(), n=m, paths=2)
        assert torch.allclose(batch[b], one, rtol=0, atol=tol)
    weights = torch.linalg.solve(kernel(t_o, t_o), y.unsqueeze(-1)).abs().sum()
    # far from every via-point the correction k(far, t_o) w is at most max|k(far, .)| x sum|w| (~0)
    reach = float(kernel(torch.tensor([far], dtype=F64), t_o.reshape(-1)).abs().max())
    assert float(batch[..., -1].abs().max()) <= reach * float(weights) * (1 + solve_tol(1.0, n=m))


# ------------------------------------------------------------------ a small fitted model
@pytest.fixture(scope="module")
def models():
    t = torch.linspace(0.0, 1.0, 50, dtype=F64)
    y = torch.stack([torch.sin(2 * math.pi * t), 0.5 * t + 0.2 * torch.cos(3 * math.pi * t)], -1)
    demo = tp.Demonstration(t, y)
    return {family: tp.GPMovementPrimitive(kernel=family, optimizer_iterations=5).fit(demo) for family in ("rbf", "matern52")}


@st.composite
def via_sets(draw, n_sets: int = 1, max_points: int = 3, dims: int = 2):
    """`M` via times in [0.05, 0.95], at least 0.2 s apart, and `B` sets of values (in std units)."""
    m = draw(st.integers(1, max_points))
    slots = draw(st.lists(st.integers(0, 4), min_size=m, max_size=m, unique=True))
    jitter = draw(st.lists(st.floats(-0.02, 0.02), min_size=m, max_size=m))
    t = torch.tensor([0.1 + 0.2 * s + j for s, j in zip(sorted(slots), jitter)], dtype=F64)
    y = torch.tensor(draw(st.lists(st.floats(-2.0, 2.0), min_size=n_sets * m * dims, max_size=n_sets * m * dims)),
                     dtype=F64).reshape(n_sets, m, dims)
    return t, y


GRID = torch.linspace(0.0, 1.0, 33, dtype=F64)


@pytest.mark.parametrize("family", ["rbf", "matern52"])
@SETTINGS
@given(data=st.data())
def test_adapted_primitive_meets_random_vias_and_directions(models, family, data):
    model = models[family]
    t_v, y = data.draw(via_sets())
    y = model.y_offset + y[0] * model.y_scale
    with_direction = data.draw(st.booleans())
    direction = None
    if with_direction:
        angle = torch.tensor(data.draw(st.lists(st.floats(-math.pi, math.pi), min_size=t_v.numel(), max_size=t_v.numel())), dtype=F64)
        direction = torch.stack([angle.cos(), angle.sin()], -1)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)  # a well-separated set must not warn
        adapted = model.adapt(tp.ViaPoints(t=t_v, y=y, direction=direction))
    out = adapted(GRID)
    assert out.shape == (33, 2) and bool(torch.isfinite(out).all())
    at_vias = adapted(t_v)
    # met to the solve's forward error, c * K * eps * cond of the residual (values, velocities and
    # accelerations at nearby times make cond reach ~1e9 here), plus the learned mean's rounding
    cond, k = adapted.condition_number(), adapted.weights.shape[-1]
    residual = ((y - adapted.prior(t_v)) / model.y_scale).abs().max()
    tol = solve_tol(cond, residual, n=k) + learned_mean_tol(model, t_v, 0, paths=1) / float(model.y_scale.min())
    assert float(((at_vias - y) / model.y_scale).abs().max()) < tol
    if with_direction:
        velocity = adapted.derivative(t_v, 1)
        speed = 2.0 * float(model.mean_speed_)
        # the velocity observations (speed x direction) are met like the values, in data units
        vel_tol = solve_tol(cond, speed, n=k) + learned_mean_tol(model, t_v, 1, paths=1)
        unit = velocity / velocity.norm(dim=-1, keepdim=True)
        assert float((unit * direction).sum(-1).min()) > 1 - 2 * vel_tol / speed  # |delta unit| <= 2 |delta v| / speed
        assert torch.allclose(velocity.norm(dim=-1), torch.full_like(velocity[:, 0], speed), rtol=0, atol=vel_tol)
        # zero acceleration, on the scale speed / lengthscale
        acc_tol = solve_tol(cond, speed / float(model.kernel_.lengthscale.min()), n=k) + learned_mean_tol(model, t_v, 2, paths=1)
        assert float(adapted.derivative(t_v, 2).abs().max()) < acc_tol


@pytest.mark.parametrize("family", ["rbf", "matern52"])
@SETTINGS
@given(data=st.data())
def test_adapted_primitive_batch_equals_loop(models, family, data):
    model = models[family]
    n_sets = data.draw(st.integers(1, 4))
    t_v, y = data.draw(via_sets(n_sets=n_sets))
    y = model.y_offset + y * model.y_scale
    # pad some sets with a free (all-NaN) via-point: a batch of different sizes
    free = torch.tensor(data.draw(st.lists(st.booleans(), min_size=n_sets, max_size=n_sets)))
    if t_v.numel() > 1:
        y[free, -1] = float("nan")
    batch = model.adapt(tp.ViaPoints(t=t_v, y=y))(GRID)
    assert batch.shape == (n_sets, 33, 2) and bool(torch.isfinite(batch).all())
    for b in range(n_sets):
        keep = ~torch.isnan(y[b]).all(-1)
        alone = model.adapt(tp.ViaPoints(t=t_v[keep], y=y[b, keep]))
        one = alone(GRID)
        # masked (general path) vs reduced (fast path): both solves' bounds, and the learned mean at the
        # via-points evaluated two ways, carried to the grid by the correction's weights
        tol = solve_tol(alone.condition_number(), one, n=t_v.numel(), paths=2) + learned_mean_tol(
            model, t_v, 0, lebesgue_constant(model, t_v, GRID))
        assert torch.allclose(batch[b], one, rtol=0, atol=tol)
    # one row of times per set gives the same as the shared times (the same solves: both bounds)
    per_set = model.adapt(tp.ViaPoints(t=t_v.expand(n_sets, -1).clone(), y=y))(GRID)
    tol = solve_tol(model.adapt(tp.ViaPoints(t=t_v, y=y)).condition_number(), batch, n=t_v.numel(), paths=2)
    assert torch.allclose(per_set, batch, rtol=0, atol=tol + learned_mean_tol(model, t_v, 0, lebesgue_constant(model, t_v, GRID)))


# ------------------------------------------------------------------ pose composition
@st.composite
def unit_quaternions(draw, n: int):
    q = torch.tensor(draw(st.lists(st.floats(-1.0, 1.0), min_size=4 * n, max_size=4 * n)), dtype=F64).reshape(n, 4)
    q = q + torch.tensor([0.0, 0.0, 0.0, 1e-3], dtype=F64)  # never the zero vector
    return q / q.norm(dim=-1, keepdim=True)


@st.composite
def rotation_vectors(draw, n: int, max_angle: float = math.pi - 1e-3):
    axis = torch.tensor(draw(st.lists(st.floats(-1.0, 1.0), min_size=3 * n, max_size=3 * n)), dtype=F64).reshape(n, 3)
    axis = (axis + torch.tensor([1e-3, 0.0, 0.0], dtype=F64))
    angle = torch.tensor(draw(st.lists(st.floats(0.0, max_angle), min_size=n, max_size=n)), dtype=F64)
    return axis / axis.norm(dim=-1, keepdim=True) * angle.unsqueeze(-1)


@SETTINGS
@given(data=st.data())
def test_compose_and_relative_rotation_are_inverse(data):
    n = data.draw(st.integers(1, 8))
    q = data.draw(unit_quaternions(n))
    r = data.draw(rotation_vectors(n))
    composed = compose_rotation_vector(q, r)
    # a product of unit quaternions: a few roundings of 1 per component
    assert torch.allclose(composed.norm(dim=-1), torch.ones(n, dtype=F64), rtol=0, atol=rounding_tol(1.0, n=8))
    # log near the angle pi and acos near 1 lose half the digits: sqrt(eps) ~ 1.5e-8
    assert torch.allclose(relative_rotation_vector(q, composed), r, rtol=0, atol=10 * eps() ** 0.5)
    assert torch.allclose(geodesic_distance(q, composed), r.norm(dim=-1), rtol=0, atol=10 * eps() ** 0.5)
    # composing twice = composing the sum for parallel rotation vectors
    half = compose_rotation_vector(compose_rotation_vector(q, r / 2), r / 2)
    assert torch.allclose(geodesic_distance(half, composed), torch.zeros(n, dtype=F64), rtol=0, atol=10 * eps() ** 0.5)  # acos at 1


@SETTINGS
@given(data=st.data())
def test_sign_continuity_keeps_rotations_and_removes_jumps(data):
    n = data.draw(st.integers(2, 30))
    steps = data.draw(rotation_vectors(n, max_angle=0.5))
    q = torch.empty(n, 4, dtype=F64)
    q[0] = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=F64)
    for i in range(1, n):
        q[i] = compose_rotation_vector(q[i - 1], steps[i])
    flips = torch.tensor(data.draw(st.lists(st.sampled_from([-1.0, 1.0]), min_size=n, max_size=n)), dtype=F64)
    flipped = q * flips.unsqueeze(-1)
    continuous = make_sign_continuous(flipped)
    assert float((continuous[1:] * continuous[:-1]).sum(-1).min()) >= 0
    # sign flips are exact (|x| kept); else the same rotations, to acos's sqrt(eps) at 1
    assert torch.allclose(continuous * continuous[:1, 3:].sign(), q * q[:1, 3:].sign() * flips[0], rtol=0, atol=0) or torch.allclose(
        geodesic_distance(continuous, q), torch.zeros(n, dtype=F64), rtol=0, atol=10 * eps() ** 0.5)
    assert torch.allclose(continuous[0], flipped[0])


@pytest.fixture(scope="module")
def pose_models():
    t = torch.linspace(0.0, 2.0, 41, dtype=F64)
    s = (t / 2.0).unsqueeze(-1)
    position = torch.tensor([0.55, -0.2, 0.45], dtype=F64) + s * torch.tensor([-0.05, 0.5, -0.07], dtype=F64)
    turn = torch.zeros(41, 3, dtype=F64)
    turn[:, 2] = 1.2 * s[:, 0]
    turn[:, 0] = 0.3 * torch.sin(math.pi * s[:, 0])
    quaternion = quaternion_multiply(quaternion_exp(turn), torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=F64).expand(41, 4))
    demo = tp.PoseDemonstration(t, position, quaternion)
    return {o: tp.PoseMovementPrimitive(orientation=o, kernel="rbf", optimizer_iterations=5).fit(demo)
            for o in ("tangent", "quaternion")}


POSE_GRID = torch.linspace(0.0, 2.0, 41, dtype=F64)


@st.composite
def via_poses(draw, model, n_sets: int = 1, max_points: int = 3):
    m = draw(st.integers(1, max_points))
    slots = sorted(draw(st.lists(st.integers(0, 4), min_size=m, max_size=m, unique=True)))
    t = torch.tensor([0.2 + 0.4 * s for s in slots], dtype=F64)
    p0, q0 = model.predict(t)
    offsets = torch.tensor(draw(st.lists(st.floats(-0.05, 0.05), min_size=n_sets * m * 3, max_size=n_sets * m * 3)),
                           dtype=F64).reshape(n_sets, m, 3)
    turns = draw(rotation_vectors(n_sets * m, max_angle=0.6)).reshape(n_sets, m, 3)
    quaternion = compose_rotation_vector(q0.expand(n_sets, m, 4), turns)
    signs = torch.tensor(draw(st.lists(st.sampled_from([-1.0, 1.0]), min_size=n_sets * m, max_size=n_sets * m)),
                         dtype=F64).reshape(n_sets, m, 1)
    return t, p0 + offsets, quaternion * signs  # either sign of each quaternion: the same rotation


@pytest.mark.parametrize("orientation", ["tangent", "quaternion"])
@SETTINGS
@given(data=st.data())
def test_pose_adaptation_meets_via_poses_with_unit_quaternions(pose_models, orientation, data):
    model = pose_models[orientation]
    t, p, q = data.draw(via_poses(model))
    adapted = model.adapt(tp.PoseViaPoints(t=t, position=p[0], quaternion=q[0]))
    position, quaternion = adapted(POSE_GRID)
    assert bool(torch.isfinite(position).all()) and bool(torch.isfinite(quaternion).all())
    assert torch.allclose(quaternion.norm(dim=-1), torch.ones(41, dtype=F64), rtol=0, atol=rounding_tol(1.0, n=8))  # normalised
    assert float((quaternion[1:] * quaternion[:-1]).sum(-1).min()) >= 0  # sign-continuous
    at_p, at_q = adapted(t)
    assert float((at_p - p[0]).abs().max()) < 1e-8
    assert float(geodesic_distance(at_q, q[0]).max()) < 1e-7


@SETTINGS
@given(data=st.data())
def test_pose_adaptation_batch_equals_loop(pose_models, data):
    model = pose_models["tangent"]
    n_sets = data.draw(st.integers(2, 4))
    t, p, q = data.draw(via_poses(model, n_sets=n_sets))
    batch_p, batch_q = model.adapt(tp.PoseViaPoints(t=t, position=p, quaternion=q))(POSE_GRID)
    assert batch_p.shape == (n_sets, 41, 3) and batch_q.shape == (n_sets, 41, 4)
    for b in range(n_sets):
        one_p, one_q = model.adapt(tp.PoseViaPoints(t=t, position=p[b], quaternion=q[b]))(POSE_GRID)
        # the same via-point solve (cond of the learned kernel's Gram) batched and alone: both bounds
        gp = model.gp
        tol = solve_tol(torch.linalg.cond(gp.kernel_(t, t)), one_p, n=3 * t.numel(), paths=2) + learned_mean_tol(
            gp, t, 0, lebesgue_constant(gp, t, POSE_GRID))
        assert torch.allclose(batch_p[b], one_p, rtol=0, atol=tol)
        assert float(geodesic_distance(batch_q[b], one_q).max()) < 1e-8
