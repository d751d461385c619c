"""Obstacle-aware adaptation: exact via-points, clearance on a dense grid, smoothness, failures, batching."""

from __future__ import annotations

import math

import pytest
import torch

import torchpwlfd as tp
from torchpwlfd.obstacles import Box, Capsule, ObstacleAvoidanceError, Sphere, adapt, adapt_pose, signed_distances

pytestmark = pytest.mark.usefixtures("one_torch_thread")

EPS = torch.finfo(torch.float64).eps


def _demo_2d() -> tp.Demonstration:
    t = torch.linspace(0, 2, 200, dtype=torch.float64)
    y = torch.stack([40 * t - 10 * torch.sin(math.pi * t), 15 * torch.sin(math.pi * t / 2) * (2 - t)], -1)
    return tp.Demonstration(t, y)


@pytest.fixture(scope="module")
def model_2d():
    return tp.GPMovementPrimitive(kernel="matern52").fit([_demo_2d()])


@pytest.fixture(scope="module")
def grid():
    return torch.linspace(0, 2, 1000, dtype=torch.float64)


def _vias(shift=(2.0, -1.5, -2.0, 3.0)) -> tp.ViaPoints:
    demo = _demo_2d()
    y = torch.stack([demo.y[0] + torch.tensor(shift[:2], dtype=torch.float64),
                     demo.y[-1] + torch.tensor(shift[2:], dtype=torch.float64)])
    return tp.ViaPoints(t=torch.tensor([0.0, 2.0], dtype=torch.float64), y=y)


def _on_path(model, vias, grid, index, radius):
    return Sphere(model.adapt(vias)(grid)[index].clone(), radius)


def _scene(model, grid):
    vias = _vias()
    obstacles = [_on_path(model, vias, grid, 300, 5.0), _on_path(model, vias, grid, 650, 4.0),
                 Box([3.0, 2.0], model.adapt(vias)(grid)[480].clone(), angle=0.5)]
    return vias, obstacles, 1.5


def test_via_points_exact_clearance_on_a_denser_grid_and_smooth(model_2d, grid):
    vias, obstacles, clearance = _scene(model_2d, grid)
    plain = model_2d.adapt(vias)
    phi_plain, _ = signed_distances(obstacles, plain(grid))
    assert float(phi_plain.min()) < 0  # the obstacle-free path runs through them
    result = adapt(model_2d, vias, obstacles, clearance, t=grid)
    assert result.report.all_solved and int(result.report.iterations) >= 1
    # via-points met as accurately as without obstacles: the correction vanishes there up to
    # cond(G) x eps x the data scale (G the 2 x 2 via Gram matrix, well conditioned here)
    scale = float(vias.y.abs().max())
    err_plain = float((plain(vias.t) - vias.y).abs().max())
    err = float((result(vias.t) - vias.y).abs().max())
    # cond(G) x eps x scale for the solve, eps x the correction's term size for its cancellation there
    # (validated in float32: test_the_via_point_bounds_hold_in_float32, at 0.2 % of the bound)
    assert err <= err_plain + 10 * float(plain.condition_number().max()) * EPS * scale \
        + 100 * EPS * float(result.report.term_magnitude)
    # the clearance holds on the check grid and on a 7x denser one (the 5 % margin covers the gaps)
    dense = torch.linspace(0, 2, 7001, dtype=torch.float64)
    phi, _ = signed_distances(obstacles, result(dense))
    assert float(phi.min()) >= clearance
    assert float(result.report.min_clearance) >= clearance
    # no spike: the largest acceleration at most 5x the obstacle-free one
    acc = result.derivative(dense, 2).norm(dim=-1).max()
    acc_plain = plain.derivative(dense, 2).norm(dim=-1).max()
    assert float(acc) <= 5 * float(acc_plain)
    assert float(result.report.max_acceleration_ratio) <= 5


def test_derivative_matches_finite_differences(model_2d, grid):
    vias, obstacles, clearance = _scene(model_2d, grid)
    result = adapt(model_2d, vias, obstacles, clearance, t=grid)
    t = torch.linspace(0.1, 1.9, 50, dtype=torch.float64)
    h = 1e-5
    fd = (result(t + h) - result(t - h)) / (2 * h)
    # central differences: h^2 x third derivative (~1e4 here) plus eps x |y| / h
    assert torch.allclose(result.derivative(t, 1), fd, atol=1e-4, rtol=1e-6)


def test_clear_scene_is_the_plain_adaptation(model_2d, grid):
    vias = _vias()
    far = Sphere([500.0, 500.0], 3.0)
    result = adapt(model_2d, vias, [far], 1.0, t=grid)
    assert int(result.report.iterations) == 0 and int(result.report.n_constraints) == 0
    assert torch.equal(result(grid), model_2d.adapt(vias)(grid))  # no constraint: the same model.adapt on the same vias, plus an exact zero correction


def test_no_obstacles_is_the_plain_adaptation(model_2d, grid):
    # an obstacle set can be empty (a moving set with nothing near this tick): nothing to clear
    vias = _vias()
    result = model_2d.adapt(vias, obstacles=[], clearance=1.0, t=grid)
    assert int(result.report.iterations) == 0 and math.isinf(float(result.report.min_clearance))
    assert torch.equal(result(grid), model_2d.adapt(vias)(grid))  # no obstacle: the same model.adapt on the same vias, plus an exact zero


def test_via_point_inside_an_obstacle_raises_naming_both(model_2d, grid):
    vias = _vias()
    blocker = Sphere(vias.y[1], 2.0)
    with pytest.raises(ValueError, match=r"via-point 1 .*inside obstacles\[1\]"):
        adapt(model_2d, vias, [Sphere([500.0, 500.0], 1.0), blocker], 0.5, t=grid)
    near = Sphere(vias.y[0] + torch.tensor([2.5, 0.0], dtype=torch.float64), 2.0)
    with pytest.raises(ValueError, match=r"via-point 0 .*closer than clearance"):
        adapt(model_2d, vias, [near], 1.0, t=grid)


def test_an_enclosed_via_point_is_flagged_or_raises(model_2d, grid):
    # four discs around the goal, overlapping: no path reaches it with the clearance
    vias = _vias()
    goal = vias.y[1]
    ring = [Sphere(goal + 4.0 * torch.tensor([math.cos(a), math.sin(a)], dtype=torch.float64), 3.5)
            for a in (0.0, math.pi / 2, math.pi, 3 * math.pi / 2)]
    result = adapt(model_2d, vias, ring, 0.3, t=grid, on_failure="flag", max_iterations=8)
    assert not result.report.all_solved
    assert float(result.report.penetration) > 0
    # the kept attempt's iterations: the budget, or fewer where the coarse grid's iteration stopped
    # clear at its points but not between them (then judged wild, and left to the other attempts)
    assert 0 < int(result.report.iterations) <= 8 and result.report.time_s > 0
    phi, _ = signed_distances(ring, result(grid))
    # the report's path is the sum over kernel rows on the grid, result(grid) the kernel expansion:
    # the same function, rounded differently; an infeasible QP has large multipliers (~1e3) times
    # kernel values ~1e2 cancelling, so ~1e5 x eps x 50 apart
    assert float(phi.min()) == pytest.approx(float(result.report.min_clearance), abs=1e-6)
    with pytest.raises(ObstacleAvoidanceError, match="no clear and smooth path") as info:
        adapt(model_2d, vias, ring, 0.3, t=grid, max_iterations=8)
    assert not info.value.report.all_solved


def test_batch_equals_loop_with_a_2d_batch(model_2d, grid):
    g = torch.Generator().manual_seed(3)
    base = _vias()
    shifts = (torch.rand((2, 3, 2, 2), generator=g, dtype=torch.float64) - 0.5) * 4
    y = base.y + shifts  # (2, 3, 2, 2)
    vias = tp.ViaPoints(t=base.t, y=y)
    paths = model_2d.adapt(vias)(grid)  # (2, 3, T, 2)
    centers = torch.stack([paths[..., 300, :], paths[..., 600, :]])  # (2 obstacles, 2, 3, 2)
    radii = 3.0 + torch.rand((2, 2, 3), generator=g, dtype=torch.float64) * 2
    obstacles = [Sphere(centers[k], radii[k]) for k in range(2)]
    batched = adapt(model_2d, vias, obstacles, 1.0, t=grid)
    out = batched(grid)
    assert out.shape == (2, 3, 1000, 2) and batched.report.solved.shape == (2, 3)
    for i in range(2):
        for j in range(3):
            single = adapt(model_2d, tp.ViaPoints(t=base.t, y=y[i, j]),
                           [Sphere(centers[k, i, j], radii[k, i, j]) for k in range(2)], 1.0, t=grid)
            # the same arithmetic on padded problems: rounding of a few QP solves on values ~50
            assert torch.allclose(out[i, j], single(grid), atol=1e-8 * 50, rtol=0)
            assert int(batched.report.iterations[i, j]) == int(single.report.iterations)


def test_empty_batch_and_shared_obstacles(model_2d, grid):
    vias = _vias()
    batched_vias = tp.ViaPoints(t=vias.t, y=vias.y.expand(3, 2, 2).clone())
    obstacle = _on_path(model_2d, vias, grid, 400, 4.0)
    one = adapt(model_2d, vias, obstacle, 1.0, t=grid)
    many = adapt(model_2d, batched_vias, [obstacle], 1.0, t=grid)
    assert one(grid).shape == (1000, 2) and many(grid).shape == (3, 1000, 2)
    # identical sets in a batch: the same result to rounding
    assert torch.allclose(many(grid), one(grid).expand(3, -1, -1), atol=1e-8 * 50, rtol=0)


def test_three_dimensional_primitive_with_a_capsule_and_a_box():
    t = torch.linspace(0, 1, 150, dtype=torch.float64)
    y = torch.stack([t, 0.3 * torch.sin(math.pi * t), 0.2 * t * t], -1)
    model = tp.GPMovementPrimitive(kernel="rbf").fit([tp.Demonstration(t, y)])
    vias = tp.ViaPoints(t=torch.tensor([0.0, 1.0], dtype=torch.float64), y=y[[0, -1]] + 0.02)
    grid = torch.linspace(0, 1, 800, dtype=torch.float64)
    path = model.adapt(vias)(grid)
    obstacles = [Capsule(path[300] - torch.tensor([0.0, 0.0, 0.1], dtype=torch.float64),
                         path[300] + torch.tensor([0.0, 0.0, 0.1], dtype=torch.float64), 0.05),
                 Box([0.04, 0.04, 0.04], path[550].clone(), torch.tensor([0.0, 0.0, 0.3826834, 0.9238795], dtype=torch.float64))]
    result = adapt(model, vias, obstacles, 0.01, t=grid)
    phi, _ = signed_distances(obstacles, result(grid))
    assert float(phi.min()) >= 0.01
    # a stiff (RBF) correction needs large terms that cancel at the via times: met to eps x their size
    # (c = 100, the term size as scale; validated in float32 with an RBF model in
    # test_the_via_point_bounds_hold_in_float32)
    bound = float((model.adapt(vias)(vias.t) - vias.y).abs().max()) + 100 * EPS * float(result.report.term_magnitude)
    assert float((result(vias.t) - vias.y).abs().max()) <= bound


def test_pose_primitive_tool_point_keeps_the_clearance():
    t = torch.linspace(0, 2, 200, dtype=torch.float64)
    position = torch.stack([0.5 + 0.2 * t, 0.1 * torch.sin(math.pi * t), 0.4 + 0.05 * t], -1)
    angle = 0.3 * t
    quaternion = torch.stack([torch.zeros_like(t), torch.zeros_like(t), torch.sin(angle / 2), torch.cos(angle / 2)], -1)
    pmodel = tp.PoseMovementPrimitive(kernel="matern52").fit([tp.PoseDemonstration(t, position, quaternion)])
    pv = tp.PoseViaPoints(t=torch.tensor([0.0, 2.0], dtype=torch.float64), position=position[[0, -1]] + 0.01,
                          quaternion=quaternion[[0, -1]])
    grid = torch.linspace(0, 2, 1000, dtype=torch.float64)
    pos0, quat0 = pmodel.adapt(pv)(grid)
    obstacles = [Sphere(pos0[500].clone(), 0.04), Box([0.02, 0.03, 0.02], pos0[250].clone())]
    result = adapt_pose(pmodel, pv, obstacles, 0.01, t=grid)
    pos, quat = result(grid)
    phi, _ = signed_distances(obstacles, pos)
    assert float(phi.min()) >= 0.01
    # orientation untouched; via positions and orientations met as before, to the position
    # case's bound (its float32 validation: test_the_via_point_bounds_hold_in_float32)
    assert torch.equal(quat, quat0)  # the orientation is the base's: the same pmodel.adapt(pv) on the same grid
    pos_v, quat_v = result(pv.t)
    plain_err = float((pmodel.adapt(pv)(pv.t)[0] - pv.position).abs().max())
    assert float((pos_v - pv.position).abs().max()) <= plain_err + 100 * EPS * float(result.report.term_magnitude)
    # "solved" covers the tool point alone: the report and its summary say so and name the whole-arm route
    assert result.report.solved and result.report.kept_clear == "tool point"
    summary = result.report.summary()
    assert "only the tool point is kept clear, not the arm's links" in summary
    assert "JointMovementPrimitive.adapt(..., obstacles=...)" in summary and "torchpwlfd.obstacles.adapt_joint" in summary


def test_position_report_says_the_path_is_kept_clear(model_2d, grid):
    vias, obstacles, clearance = _scene(model_2d, grid)
    report = adapt(model_2d, vias, obstacles, clearance, t=grid).report
    assert report.kept_clear == "path"
    assert report.summary().endswith("; the path's points are kept clear")
    assert "tool point" not in report.summary() and "adapt_joint" not in report.summary()
    with pytest.raises(ValueError, match="kept_clear must be 'path', 'tool point' or 'arm', got 'links'"):
        type(report)(**{**report.__dict__, "kept_clear": "links"})


@pytest.mark.parametrize("kwargs, error, match", [
    (dict(clearance=-1.0), ValueError, "clearance must be"),
    (dict(clearance=float("nan")), ValueError, "clearance must be"),
    (dict(margin=-0.1), ValueError, "margin must be"),
    (dict(max_iterations=-1), ValueError, "max_iterations"),
    (dict(on_failure="ignore"), ValueError, "on_failure"),
    (dict(n_samples=4), ValueError, "n_samples"),
    (dict(obstacles=[Sphere([0.0, 0.0, 0.0], 1.0)]), ValueError, r"obstacles\[0\] is 3-D"),
    (dict(obstacles=["sphere"]), TypeError, r"obstacles\[0\] must be"),
    (dict(t=torch.tensor([0.0, 1.0, 0.5], dtype=torch.float64)), ValueError, "t "),
])
def test_bad_arguments_raise_naming_them(model_2d, kwargs, error, match):
    args = dict(obstacles=[Sphere([500.0, 500.0], 1.0)], clearance=1.0)
    args.update(kwargs)
    obstacles, clearance = args.pop("obstacles"), args.pop("clearance")
    with pytest.raises(error, match=match):
        adapt(model_2d, _vias(), obstacles, clearance, **args)


def test_a_smoothness_bound_flags_a_clear_but_sharp_path(model_2d, grid):
    vias, obstacles, clearance = _scene(model_2d, grid)
    ratio = float(adapt(model_2d, vias, obstacles, clearance, t=grid).report.max_acceleration_ratio)
    # half the ratio of the default answer: the later attempts (other sides, the check grid) find
    # other paths, none of them that much smoother
    result = adapt(model_2d, vias, obstacles, clearance, t=grid, on_failure="flag", max_acceleration_ratio=0.5 * ratio)
    assert bool(result.report.clear)
    assert not bool(result.report.smooth) and not result.report.all_solved


def test_cpu_inputs_under_a_meta_default_device(model_2d, grid):
    vias, obstacles, clearance = _scene(model_2d, grid)
    expected = adapt(model_2d, vias, obstacles, clearance, t=grid)(grid)
    torch.set_default_device("meta")
    try:
        out = adapt(model_2d, vias, obstacles, clearance, t=grid)(grid)
    finally:
        torch.set_default_device(None)
    assert out.device.type == "cpu" and torch.equal(out, expected)  # the same operations on the same CPU inputs: the default device only allocates


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["f64", "f32"])
def test_headings_and_free_coordinates_are_kept(model_2d, grid, dtype):
    # float32 (f32): the validation of the eps x term size floors below, the same formulas at eps32
    model = model_2d if dtype == torch.float64 else tp.GPMovementPrimitive(kernel="matern52", dtype=dtype).fit([_demo_2d()])
    EPS = torch.finfo(dtype).eps  # noqa: N806 - the floors below at this dtype's eps
    grid = grid.to(dtype)
    demo = _demo_2d().to(dtype)
    nan = float("nan")
    y = torch.stack([demo.y[0] + 2, demo.y[-1] - 2, torch.tensor([nan, 5.0], dtype=dtype)])
    direction = torch.tensor([[1.0, 0.0], [1.0, 1.0], [nan, nan]], dtype=dtype)
    vias = tp.ViaPoints(t=torch.tensor([0.0, 2.0, 1.0], dtype=dtype), y=y, direction=direction)
    plain = model.adapt(vias)
    path = plain(grid)
    obstacles = [Sphere(path[300].clone(), 4.0), Sphere(path[700].clone(), 3.0)]
    result = adapt(model, vias, obstacles, 1.0, t=grid)
    assert result.report.all_solved
    # the correction vanishes on every via observation: values (the given coordinate only),
    # velocities and the zero accelerations of the headings, to eps x its term size (times
    # 1/lengthscale per derivative order: the lengthscale is ~0.1-1 s here)
    floor = 100 * EPS * float(result.report.term_magnitude)
    given = ~torch.isnan(y)
    assert float((result(vias.t) - plain(vias.t))[given].abs().max()) <= floor
    assert float((result.derivative(vias.t[:2], 1) - plain.derivative(vias.t[:2], 1)).abs().max()) <= 10 * floor
    assert float((result.derivative(vias.t[:2], 2) - plain.derivative(vias.t[:2], 2)).abs().max()) <= 100 * floor


def test_a_large_batch_equals_the_loop(model_2d):
    # enough sets that the solver takes k(grid, grid) as a table, shares the via terms and the QP
    # pivots on shrinking sets of rows: every set still gets what it gets alone
    grid = torch.linspace(0, 2, 200, dtype=torch.float64)
    g = torch.Generator().manual_seed(5)
    base = _vias()
    n = 60
    y = base.y + (torch.rand((n, 2, 2), generator=g, dtype=torch.float64) - 0.5) * 4
    vias = tp.ViaPoints(t=base.t, y=y)
    paths = model_2d.adapt(vias)(grid)  # (n, T, 2)
    centers = torch.stack([paths[:, 60], paths[:, 135]])  # (2, n, 2)
    radii = 3.0 + torch.rand((2, n), generator=g, dtype=torch.float64) * 2
    batched = adapt(model_2d, vias, [Sphere(centers[k], radii[k]) for k in range(2)], 1.0, t=grid, on_failure="flag")
    out = batched(grid)
    assert bool(batched.report.solved.all())
    scale = float(out.abs().max())
    t_dense = torch.linspace(0, 2, 777, dtype=torch.float64)
    dense = batched(t_dense)
    for i in range(n):
        single = adapt(model_2d, tp.ViaPoints(t=base.t, y=y[i]), [Sphere(centers[k, i], radii[k, i]) for k in range(2)],
                       1.0, t=grid, on_failure="flag")
        assert int(batched.report.iterations[i]) == int(single.report.iterations)
        assert int(batched.report.n_constraints[i]) == int(single.report.n_constraints)
        # the same constraints and pivots; the columns come from the table (batch) or the kernel
        # (one set), equal to rounding, through a few QP solves: 1e-8 relative of the path's size
        assert torch.allclose(out[i], single(grid), atol=1e-8 * scale, rtol=0)
        assert torch.allclose(dense[i], single(t_dense), atol=1e-8 * scale, rtol=0)


def test_a_large_batch_reads_the_table_and_equals_the_loop_also_under_a_meta_default_device(model_2d, monkeypatch):
    """Enough sets that the solver takes its table mode (kernel rows summed from the k(grid, grid)
    table, no columns kept) while every single set keeps its own columns: the same paths, and
    no tensor made without the inputs' device."""
    from torchpwlfd.obstacles.solver import _ClearanceSolver

    grid = torch.linspace(0, 2, 300, dtype=torch.float64)
    g = torch.Generator().manual_seed(4)
    base = _vias()
    n = 48
    vias = tp.ViaPoints(t=base.t, y=base.y + (torch.rand((n, 2, 2), generator=g, dtype=torch.float64) - 0.5) * 4)
    paths = model_2d.adapt(vias)(grid)  # (n, T, 2)
    obstacles = [Sphere(paths[:, i], 3.0 + torch.rand(n, generator=g, dtype=torch.float64) * 2) for i in (90, 180)]
    tabled = []
    original = _ClearanceSolver._correction_from_table
    monkeypatch.setattr(_ClearanceSolver, "_correction_from_table",
                        lambda self, *args: tabled.append(1) or original(self, *args))
    batched = adapt(model_2d, vias, obstacles, 1.0, t=grid, on_failure="flag")
    out = batched(grid)
    assert tabled, "the batch did not take the table mode"
    assert bool(batched.report.solved.all())
    scale = float(out.abs().max())
    tabled.clear()
    for i in range(0, n, 7):
        single = adapt(model_2d, tp.ViaPoints(t=base.t, y=vias.y[i]), [Sphere(o.center[i], o.radius[i]) for o in obstacles],
                       1.0, t=grid, on_failure="flag")
        assert int(batched.report.iterations[i]) == int(single.report.iterations)
        # table rows (batch) or kernel values (one set), equal to rounding, through a few QP solves
        assert torch.allclose(out[i], single(grid), atol=1e-8 * scale, rtol=0)
    assert not tabled  # one set keeps its own columns
    torch.set_default_device("meta")
    try:
        on_meta = adapt(model_2d, vias, obstacles, 1.0, t=grid, on_failure="flag")(grid)
    finally:
        torch.set_default_device(None)
    assert on_meta.device.type == "cpu" and torch.equal(on_meta, out)  # the same operations on the same CPU inputs


def test_kernel_columns_from_the_table_equal_the_direct_ones(model_2d):
    from torchpwlfd.obstacles.adaptation import _correction_state
    from torchpwlfd.obstacles.constraints import _Rows
    from torchpwlfd.obstacles.solver import _ClearanceSolver

    grid = torch.linspace(0, 2, 400, dtype=torch.float64)
    vias = _vias()
    base = model_2d.adapt(vias)
    x0 = base(grid).unsqueeze(0)
    solver = _ClearanceSolver(_correction_state(base), grid, x0, torch.Size([]), 2)
    idx = torch.tensor([[3, 150, 399]])
    rows = _Rows(torch.arange(1), 1)
    direct = solver.columns(idx, rows)  # (P, 1, 3, T) from kernel evaluations
    assert solver.table is None and not solver._table_mode(10)
    assert solver._table_mode(400)  # enough columns to build the table
    assert solver.table is not None
    tabled = solver.columns(idx, rows)
    # the same kernel values (k symmetric in its arguments) minus the same via term: a few
    # roundings of terms no larger than s^2 k(0), the table's largest entry; the grid is uniform
    # so the table is Toeplitz and takes |i - j| h for t_i - t_j: the slope term of the Toeplitz
    # test below (16 eps max|t| x s^2 sqrt(5) / l). The model runs in float64 here, so validated
    # by perturbation (measured): the grid moved by 1 or 4 ulps gives 4 % and 5 % of this bound.
    slope = math.sqrt(5) / float(base.kc.lengthscale.min())
    tol = float(solver.table.abs().max()) * (16 * EPS + 16 * EPS * float(grid.abs().max()) * slope)
    assert torch.allclose(tabled, direct, atol=tol, rtol=0)
    # the table mode's Gram entries and weighted sums against the direct columns
    at = torch.tensor([[7, 150, 260, 399]])
    kp = solver._kp_from_table(idx, at, rows)  # (1, P, 3, 4)
    assert torch.allclose(kp, direct[:, :, :, at[0]].permute(1, 0, 2, 3), atol=tol, rtol=0)
    w = torch.randn((1, 3, 2), generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    summed = solver._correction_from_table(idx, w, rows)  # (1, T, P)
    expected = torch.einsum("pact,acp->atp", direct, w)
    # three weighted terms of the above, each weight ~1
    assert torch.allclose(summed, expected, atol=3 * tol * float(w.abs().max()), rtol=0)


@pytest.mark.parametrize("uniform", [True, False])
def test_the_toeplitz_table_equals_the_direct_kernel_table(model_2d, uniform):
    from torchpwlfd.obstacles.adaptation import _correction_state
    from torchpwlfd.obstacles.solver import _ClearanceSolver

    grid = torch.linspace(0, 2, 300, dtype=torch.float64)
    if not uniform:  # one point off the uniform step by far more than rounding: the direct table
        grid[150] += 1e-3
    base = model_2d.adapt(_vias())
    solver = _ClearanceSolver(_correction_state(base), grid, base(grid).unsqueeze(0), torch.Size([]), 2)
    table, flipped = solver._build_table()
    assert flipped == uniform
    rows = table.flip(1) if flipped else table  # row i of k at row T - 1 - i of a flipped table
    direct = base.kc(grid, grid, 0, 0)[:2] * solver.s2[:, None, None]
    kc = base.kc
    # the Toeplitz values take |i - j| h for t_i - t_j: the grid is uniform to 8 eps max|t|
    # (uniform_step), so r differs by ~16 eps max|t| and k by that times its largest slope,
    # at most s^2 sqrt(5) / l for these families, plus a few roundings of s^2 k(0)
    # Validated by perturbation (the model is float64 here; measured): the grid moved by 1 or 4
    # ulps gives 4 % and 5 % of this bound (uniform), 0 (the direct table).
    s2k0 = float(direct.abs().max())
    slope = math.sqrt(5) / float(kc.lengthscale.min())
    tol = s2k0 * (16 * EPS + 16 * EPS * float(grid.abs().max()) * slope)
    assert torch.allclose(rows, direct, atol=tol, rtol=0)
    assert bool((rows == rows.transpose(-1, -2)).all())  # k(|t_i - t_j|) of the same pair both ways: the same operations


def test_a_toeplitz_table_is_reused_only_for_the_same_kernel_row(model_2d):
    """The table a solver built is handed to the next solver of the same kernel on the same grid
    (a control loop's ticks), and never to one whose row differs (another grid or output scale)."""
    from dataclasses import replace

    from torchpwlfd.obstacles.adaptation import _correction_state
    from torchpwlfd.obstacles.solver import _ClearanceSolver

    base = model_2d.adapt(_vias())
    state = _correction_state(base)

    def table_of(grid, state=state):
        solver = _ClearanceSolver(state, grid, base(grid).unsqueeze(0), torch.Size([]), 2)
        return solver._build_table()[0]

    grid = torch.linspace(0, 2, 300, dtype=torch.float64)
    first = table_of(grid)
    assert table_of(grid.clone()) is first
    longer = torch.linspace(0, 1.5, 300, dtype=torch.float64)  # another step
    other = table_of(longer)
    assert other is not first
    assert not torch.equal(other, first)  # another grid step: another table (an inequality, no rounding claim)
    scaled = table_of(longer, replace(state, y_scale=2 * state.y_scale))
    assert scaled is not other
    # twice the output scale: four times the table, exactly (a power of two)
    assert torch.equal(scaled, 4 * other)  # the same table built twice, scaled by 4: a power of two is exact


@pytest.mark.parametrize("radius_shape", [(4, 1), (1, 3)])
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["f64", "f32"])
def test_the_large_batch_sphere_distance_equals_signed_distance(radius_shape, dtype):
    # the values-only path (coordinate by coordinate, in place) of a batch above _LARGE elements,
    # also where the radius batch is wider than the centre's (the result cannot be its buffer)
    from torchpwlfd.obstacles.shapes import _LARGE

    g = torch.Generator().manual_seed(3)
    x = torch.randn((4, 1, _LARGE // 4, 2), generator=g, dtype=torch.float64).to(dtype)
    center = torch.randn((4, 1, 2), generator=g, dtype=torch.float64) if radius_shape[0] == 4 else \
        torch.randn((2,), generator=g, dtype=torch.float64)
    sphere = Sphere(center, 0.5 + torch.rand(radius_shape, generator=g, dtype=torch.float64)).to(dtype=dtype)
    values = sphere.distance(x)
    assert values.shape == (4, radius_shape[1], _LARGE // 4)
    # the same differences, squares and square root, summed in the same order: equal to rounding
    # of the last place of values of order |x - c| ~ 3 (EPS x 4 covers a different summation order)
    # (c x n x eps x scale with c n = 4, validated in float32: f32)
    e = torch.finfo(dtype).eps
    assert torch.allclose(values, sphere.signed_distance(x)[0], atol=4 * e * float(values.abs().max()), rtol=0)


@pytest.mark.parametrize("kernel", ["matern52", "rbf"])
def test_the_via_point_bounds_hold_in_float32(kernel):
    """The float32 validation of the via-point bounds above (the 2-D scene's cond x eps x scale +
    100 eps x term size, the RBF one's and the headings' 100 eps x term size): the same
    comparisons with the model, via-points and obstacles in float32 fall inside the same formulas
    at eps32 (measured: the Matern scene at 0.2 % of its bound)."""
    dtype = torch.float32
    e = torch.finfo(dtype).eps
    model = tp.GPMovementPrimitive(kernel=kernel, dtype=dtype).fit([_demo_2d().to(dtype)])
    grid = torch.linspace(0, 2, 1000, dtype=dtype)
    vias = tp.ViaPoints(t=_vias().t.to(dtype), y=_vias().y.to(dtype))
    plain = model.adapt(vias)
    path = plain(grid)
    obstacles = [Sphere(path[300].clone(), 5.0), Sphere(path[650].clone(), 4.0),
                 Box(torch.tensor([3.0, 2.0], dtype=dtype), path[480].clone(), angle=0.5)]
    result = adapt(model, vias, obstacles, 1.5, t=grid, on_failure="flag")
    assert int(result.report.iterations) >= 1  # the correction is not zero: the bound is tested
    floor = 100 * e * float(result.report.term_magnitude)
    err_plain = float((plain(vias.t) - vias.y).abs().max())
    err = float((result(vias.t) - vias.y).abs().max())
    assert err <= err_plain + 10 * float(plain.condition_number().max()) * e * float(vias.y.abs().max()) + floor
    assert float((result(vias.t) - plain(vias.t)).abs().max()) <= floor
