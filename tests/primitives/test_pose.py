"""Full pose: real robot demonstrations adapted to displaced and rotated via-poses on the rotation
manifold (exact via-poses, unit quaternions, no sign jumps, locality), the paper's component-wise
quaternion variant side by side, 2D headings on LASA, batch-vs-loop, bad input.

Run as a script (``PYTHONPATH=tests python tests/primitives/test_pose.py``) for the heading check on
all 30 LASA shapes.
"""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest
import torch

import torchpwlfd as tp
from torchpwlfd import metrics
from torchpwlfd.orientation import compose_rotation_vector, geodesic_distance, quaternion_exp

from conftest import learned_mean_tol, lebesgue_constant, solve_tol, unit_quaternion_tol

F64 = torch.float64
NAN = float("nan")

# three via-poses: displaced by 5, 10 and 15 cm, rotated by 20, 40 and 60 degrees about mixed axes
DISPLACEMENT = torch.tensor([[0.03, -0.04, 0.0], [0.0, -0.06, 0.08], [0.1, 0.05, 0.1]], dtype=F64)
DISPLACEMENT = DISPLACEMENT / DISPLACEMENT.norm(dim=-1, keepdim=True) * torch.tensor([[0.05], [0.10], [0.15]], dtype=F64)
AXES = torch.tensor([[1.0, 0.0, 0.0], [0.0, 1.0, 1.0], [1.0, -1.0, 2.0]], dtype=F64)
ANGLES = torch.tensor([20.0, 40.0, 60.0], dtype=F64) * math.pi / 180
ROTATION = AXES / AXES.norm(dim=-1, keepdim=True) * ANGLES[:, None]
FRACTIONS = (0.25, 0.5, 0.8)  # of the demonstrated time range


def via_poses(model, demo):
    t0, t1 = float(demo.t[0]), float(demo.t[-1])
    t_via = torch.tensor([t0 + f * (t1 - t0) for f in FRACTIONS], dtype=F64)
    position, quaternion = model.predict(t_via)
    return tp.PoseViaPoints(t=t_via, position=position + DISPLACEMENT, quaternion=compose_rotation_vector(quaternion, ROTATION))


def dense_grid(demo, n=2000):
    return torch.linspace(float(demo.t[0]), float(demo.t[-1]), n, dtype=F64)


def correlation_with_via_points(kernel, t, t_via):
    """``k(t, t_v) / sqrt(k(t, t) k(t_v, t_v))`` `(D, T, M)` of the correction kernel."""
    return kernel(t, t_via) / (kernel.diag(t).unsqueeze(-1) * kernel.diag(t_via).unsqueeze(-2)).sqrt()


@pytest.fixture(scope="module")
def demos(shared_data):
    return {"iiwa": tp.data.load_pose_csv(shared_data / "iiwa" / "obstacle_1.csv"),
            "adam": tp.data.load_pose_csv(shared_data / "adam" / "Libro1.csv")}


@pytest.fixture(scope="module")
def models(demos):
    """The default pose primitive (tangent space, kernel="auto") per data set, and the paper's variant on iiwa."""
    out = {name: tp.PoseMovementPrimitive().fit([demo]) for name, demo in demos.items()}
    out["iiwa-quaternion"] = tp.PoseMovementPrimitive(orientation="quaternion").fit([demos["iiwa"]])
    return out


def test_the_adam_recording_has_a_sign_flip_that_loading_removes(shared_data, demos):
    raw = np.loadtxt(shared_data / "adam" / "Libro1.csv", delimiter=",", skiprows=1)[:, 3:7]
    assert int((np.sum(raw[1:] * raw[:-1], axis=1) < 0).sum()) >= 1
    q = demos["adam"].quaternion
    assert float((q[1:] * q[:-1]).sum(-1).min()) > 0.99


@pytest.mark.parametrize("name", ["iiwa", "adam"])
def test_adapted_pose_meets_rotated_and_displaced_via_poses(name, demos, models):
    demo, model = demos[name], models[name]
    vias = via_poses(model, demo)
    adapted = model.adapt(vias)
    position, quaternion = adapted(vias.t)
    position_error = (position - vias.position).norm(dim=-1).max()
    orientation_error = geodesic_distance(quaternion, vias.quaternion).max()
    grid = dense_grid(demo)
    p, q = adapted(grid)
    p0, q0 = model.predict(grid)
    norm = (q.norm(dim=-1) - 1).abs().max()
    dots = (q[1:] * q[:-1]).sum(-1)
    print(f"\n{name} ({model.gp.kernel_.spec}): via position error {float(position_error):.2e} m, orientation "
          f"{float(orientation_error):.2e} rad, |q| - 1 {float(norm):.1e}, least consecutive dot {float(dots.min()):.6f}")
    assert position_error <= 1e-6 and orientation_error <= 1e-6
    assert norm <= unit_quaternion_tol()  # q_ref exp(v): c n eps, n = 16 (conftest; validated in float32 below)
    assert float(dots.min()) > 0
    # the via-poses really moved the trajectory (5-15 cm, 20-60 degrees)
    assert float((p - p0).norm(dim=-1).max()) > 0.04 and float(geodesic_distance(q, q0).max()) > 0.3
    # ... and the model was not changed by adapting
    torch.testing.assert_close(model.predict(grid)[0], p0, rtol=0, atol=0)  # unchanged model, same grid: same ops
    # where the correction kernel's correlation with every via-point is below 1e-6 the pose is the
    # prior. On these demonstrations no such time exists in the demonstrated range (lengthscales of
    # 0.1-2.6 s on 5.7-7.9 s, and a linear part never decays): the check that can fail is the next test
    far = (correlation_with_via_points(model.gp.kernel_, grid, vias.t).abs() < 1e-6).all(-1).all(0)
    print(f"{int(far.sum())} of {grid.numel()} grid times uncorrelated with every via-point "
          f"(lengthscales {[round(float(v), 3) for v in model.gp.kernel_.lengthscale]} s)")
    if far.any():
        assert float((p - p0)[far].abs().max()) <= 1e-6 and float(geodesic_distance(q, q0)[far].max()) <= 1e-6


@pytest.mark.parametrize("name", ["iiwa", "adam"])
def test_pose_equals_the_prior_where_the_correction_kernel_has_decayed(name, demos, models):
    """On a grid reaching 40 s beyond the demonstration, where the learned kernel has decayed."""
    demo = demos[name]
    model = models[name]
    if model.gp.kernel_.linear:  # a linear part never decays: take the stationary family alone
        model = tp.PoseMovementPrimitive(kernel=model.gp.kernel_.family).fit([demo])
    vias = via_poses(model, demo)
    t0, t1 = float(demo.t[0]), float(demo.t[-1])
    grid = torch.linspace(t0 - 40, t1 + 40, 2001, dtype=F64)  # the adapted module is defined at any time
    corr = correlation_with_via_points(model.gp.kernel_, grid, vias.t).abs()  # (6, T, 3)
    adapted = model.adapt(vias)
    p, q = adapted(grid)
    p0, q0 = model.predict(grid)
    far_position = (corr[:3] < 1e-6).all(-1)  # (3, T), per dimension: each position is its own GP
    far_orientation = (corr[3:] < 1e-6).all(-1).all(0)  # the rotation vector's three GPs together
    assert int(far_position.sum()) > 500 and int(far_orientation.sum()) > 500  # the region exists
    for d in range(3):
        assert float((p[:, d] - p0[:, d])[far_position[d]].abs().max()) <= 1e-6
    assert float(geodesic_distance(q, q0)[far_orientation].max()) <= 1e-6
    # near the via-points the correction is not small: the check above could fail
    near = (corr.amax(-1) > 0.5).all(0)
    assert float((p - p0)[near].norm(dim=-1).max()) > 0.04


def test_component_wise_quaternion_variant_side_by_side(demos, models, record_property):
    demo = demos["iiwa"]
    grid = dense_grid(demo)
    rows = {}
    for name in ("iiwa", "iiwa-quaternion"):
        model = models[name]
        vias = via_poses(model, demo)
        adapted = model.adapt(vias)
        position, quaternion = adapted(vias.t)
        p, q = adapted(grid)
        rows[name] = dict(
            position=float((position - vias.position).norm(dim=-1).max()),
            orientation=float(geodesic_distance(quaternion, vias.quaternion).max()),
            violation=float(adapted.norm_violation(grid).max()),
            norm=float((q.norm(dim=-1) - 1).abs().max()),
            dot=float((q[1:] * q[:-1]).sum(-1).min()),
            q=q,
        )
    print("\nvariant            via pos (m)  via ori (rad)  max ||q|-1| before renorm.  least dot")
    for name, r in rows.items():
        print(f"{name:18s} {r['position']:.2e}     {r['orientation']:.2e}       {r['violation']:.2e}                 {r['dot']:.6f}")
        record_property(f"{name}_norm_violation", r["violation"])
        record_property(f"{name}_via_orientation_error", r["orientation"])
    tangent, component = rows["iiwa"], rows["iiwa-quaternion"]
    assert tangent["violation"] == 0.0 and tangent["norm"] <= unit_quaternion_tol()  # q_ref exp(v): unit to rounding (conftest)
    # the paper's variant meets the via orientations too (renormalising a matched component vector),
    # but leaves the unit sphere in between: measured 0.024 on this case
    assert component["position"] <= 1e-6 and component["orientation"] <= 1e-6
    assert 1e-4 < component["violation"] < 0.5
    assert component["norm"] <= unit_quaternion_tol() and component["dot"] > 0  # renormalised (conftest)
    # both meet the same via-poses from (slightly) different priors: close, not equal
    gap = float(geodesic_distance(tangent["q"], component["q"]).max())
    print(f"largest orientation difference between the variants {gap:.3f} rad")
    assert gap < 0.5


# --- batch vs loop -----------------------------------------------------------------------------------


def batched_via_poses(model, demo, batch, seed, per_set_times=False):
    g = torch.Generator().manual_seed(seed)
    t0, t1 = float(demo.t[0]), float(demo.t[-1])
    m = 3
    if per_set_times:
        t_via = t0 + (t1 - t0) * (0.1 + 0.8 * torch.rand(*batch, m, generator=g, dtype=F64)).sort(-1).values
    else:
        t_via = torch.tensor([t0 + f * (t1 - t0) for f in FRACTIONS], dtype=F64)
    base_p, base_q = model.predict(t_via.reshape(-1))
    base_p, base_q = base_p.reshape(*t_via.shape, 3), base_q.reshape(*t_via.shape, 4)
    position = base_p.expand(*batch, m, 3) + 0.05 * torch.randn(*batch, m, 3, generator=g, dtype=F64)
    quaternion = compose_rotation_vector(base_q.expand(*batch, m, 4), 0.5 * torch.randn(*batch, m, 3, generator=g, dtype=F64))
    return t_via, position, quaternion


def assert_batch_equals_loop(model, t_via, position, quaternion, grid, batch, **adapt_kwargs):
    seed = adapt_kwargs.pop("seed", None)
    gen = (lambda: torch.Generator().manual_seed(seed)) if seed is not None else (lambda: None)
    p_batch, q_batch = model.adapt(tp.PoseViaPoints(t=t_via, position=position, quaternion=quaternion),
                                   generator=gen(), **adapt_kwargs)(grid)
    lead = (adapt_kwargs["n_samples"],) if "n_samples" in adapt_kwargs else ()
    assert p_batch.shape == (*lead, *batch, grid.numel(), 3) and q_batch.shape == (*lead, *batch, grid.numel(), 4)
    for index in np.ndindex(*batch):
        t_i = t_via[index] if t_via.dim() > 1 else t_via
        p_i, q_i = model.adapt(tp.PoseViaPoints(t=t_i, position=position[index], quaternion=quaternion[index]),
                               generator=gen(), **adapt_kwargs)(grid)
        sel = (slice(None),) * len(lead) + index
        # the same via-point solves batched and alone (cond of the learned kernel's Gram at the
        # via-points; value observations of the position and rotation-vector GPs): both solves' bounds
        # and the learned mean at the via-points rounded two ways; quaternions = exp of rotation vectors
        # of up to pi, so the same bound on that scale
        gp = model.gp
        spread = learned_mean_tol(gp, t_i, 0, lebesgue_constant(gp, t_i, grid))
        cond = torch.linalg.cond(gp.kernel_(t_i, t_i))
        torch.testing.assert_close(p_batch[sel], p_i, rtol=0, atol=solve_tol(cond, p_i, n=t_i.numel(), paths=2) + spread)
        torch.testing.assert_close(q_batch[sel], q_i, rtol=0, atol=solve_tol(cond, math.pi, n=t_i.numel(), paths=2) + spread)


def test_pose_batch_4x3_equals_loop(demos, models):
    demo, model = demos["iiwa"], models["iiwa"]
    t_via, position, quaternion = batched_via_poses(model, demo, (4, 3), seed=1)
    assert_batch_equals_loop(model, t_via, position, quaternion, dense_grid(demo, 200), (4, 3))


def test_pose_batch_2x2_with_per_set_times_and_free_coordinates_equals_loop(demos, models):
    demo, model = demos["iiwa"], models["iiwa"]
    t_via, position, quaternion = batched_via_poses(model, demo, (2, 2), seed=2, per_set_times=True)
    position[0, 1, 2, 1] = NAN  # one free coordinate
    position[1, 0, 0] = NAN  # a via-point with a free position ...
    quaternion[1, 1, 1] = NAN  # ... and one with a free orientation
    assert_batch_equals_loop(model, t_via, position, quaternion, dense_grid(demo, 200), (2, 2))


def test_pose_sample_paths_batch_equals_loop_with_the_same_seed(demos, models):
    demo, model = demos["iiwa"], models["iiwa"]
    t_via, position, quaternion = batched_via_poses(model, demo, (2, 2), seed=3)
    grid = dense_grid(demo, 150)
    assert_batch_equals_loop(model, t_via, position, quaternion, grid, (2, 2), n_samples=3, seed=11)
    # sample paths meet the via-poses too, and differ from each other
    p, q = model.adapt(tp.PoseViaPoints(t=t_via, position=position[0, 0], quaternion=quaternion[0, 0]), n_samples=3,
                       generator=torch.Generator().manual_seed(11))(t_via)
    assert float((p - position[0, 0]).abs().max()) < 1e-6
    assert float(geodesic_distance(q, quaternion[0, 0]).max()) < 1e-6
    paths, _ = model.adapt(tp.PoseViaPoints(t=t_via, position=position[0, 0], quaternion=quaternion[0, 0]), n_samples=3,
                           generator=torch.Generator().manual_seed(11))(grid)
    assert float((paths[0] - paths[1]).abs().max()) > 1e-4


# --- 2D headings on LASA ----------------------------------------------------------------------------

HEADING_TURN = math.radians(60)


def _rotate(v: torch.Tensor, angle: float) -> torch.Tensor:
    c, s = math.cos(angle), math.sin(angle)
    return torch.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], -1)


def heading_case(shape: str) -> dict:
    """Fit one demonstration (all 1000 samples), move start and end by 20 % of the extent and turn
    their headings by 60 degrees; measure on a 2000-point grid."""
    demo = tp.data.load_lasa(shape, n_demos=1)[0]
    model = tp.GPMovementPrimitive().fit([demo])
    t, y = demo.t, demo.y
    extent = float(metrics.trajectory_extent(y))
    d_s = _rotate(metrics.start_direction(y), HEADING_TURN)
    d_e = _rotate(metrics.end_direction(y), HEADING_TURN)
    p_s = y[0] + 0.2 * extent * torch.tensor([math.cos(0.5), math.sin(0.5)], dtype=F64)
    p_e = y[-1] + 0.2 * extent * torch.tensor([math.cos(3.5), math.sin(3.5)], dtype=F64)
    vias = tp.ViaPoints(t=t[[0, -1]], y=torch.stack([p_s, p_e]), direction=torch.stack([d_s, d_e]))
    path = model.adapt(vias)(torch.linspace(float(t[0]), float(t[-1]), 2000, dtype=F64))
    return dict(
        shape=shape,
        kernel=model.kernel_.spec,
        start_cos=float(metrics.start_cos(path, d_s)),
        end_cos=float(metrics.end_cos(path, d_e)),
        end_error=max(float((path[0] - p_s).norm()), float((path[-1] - p_e).norm())) / extent,
        prior_start_cos=float(metrics.cosine_similarity(metrics.start_direction(y), d_s)),
    )


# A representative subset in the test, with the worst start and end cosines of the 30 (Snake,
# RShape, Multi_Models_4); all 30 take 10-40 s more (machine load): run this file as a script.
HEADING_SHAPES = ["heee", "GShape", "Snake", "RShape", "Multi_Models_4", "Saeghe", "Sine", "Angle"]


@pytest.mark.parametrize("shape", HEADING_SHAPES)
def test_lasa_headings_turned_by_60_degrees(shape):
    r = heading_case(shape)
    print(f"\n{shape}: start cos {r['start_cos']:.6f}, end cos {r['end_cos']:.6f}, end error {r['end_error']:.1e} x extent")
    assert r["prior_start_cos"] < 0.51  # the demo's own heading is 60 degrees off: the constraint does the work
    assert r["start_cos"] >= 0.999 and r["end_cos"] >= 0.999
    assert r["end_error"] <= 1e-6


# --- bad input ----------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def small_pose_model():
    t = torch.linspace(0, 1, 60, dtype=F64)
    position = 0.1 * torch.stack([torch.sin(3 * t), torch.cos(2 * t), t], -1)
    quaternion = quaternion_exp(torch.stack([0.3 * t, 0.2 * torch.sin(2 * t), 0.1 * t], -1))
    return tp.PoseMovementPrimitive(kernel="rbf", optimizer_iterations=5).fit([tp.PoseDemonstration(t, position, quaternion)])


UNIT = [[0.0, 0.0, 0.0, 1.0]]


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(quaternion=[[0.0, 0.0, 0.0, 0.0]]), r"^quaternion must hold unit quaternions .* norm 0"),
        (dict(quaternion=[[0.0, 0.0, 2.0, 0.0]]), r"^quaternion must hold unit quaternions .* norm 2"),
        (dict(quaternion=[[0.0, math.inf, 0.0, 1.0]]), "^quaternion contains Inf"),
        (dict(quaternion=[[0.0, NAN, 0.0, 1.0]]), "^quaternion rows must be all finite or all NaN"),
        (dict(position=[[0.0, 0.0, 0.0]], direction=[[1.0, NAN, 0.0]]), "^direction rows must be all finite or all NaN"),
        (dict(position=[[0.0, 0.0, 0.0]], direction=[[0.0, 0.0, 0.0]]), "^direction has a zero-length row"),
        (dict(position=[[0.0, 0.0]]), r"^position must have shape \(\*B, M, 3\)"),
        (dict(quaternion=[[0.0, 0.0, 1.0]]), r"^quaternion must have shape \(\*B, M, 4\)"),
        (dict(position=[[0.0, 0.0, 0.0]], quaternion=UNIT * 2), r"^quaternion has batch/points \(2,\)"),
        (dict(position=[[[0.0, 0.0, 0.0]]] * 2, direction=[[1.0, 0.0, 0.0]]), r"^direction has batch/points \(1,\)"),
        (dict(position=[[0.0, 0.0, 0.0]], speed=1.0), "^speed is given but no direction is"),
        (dict(position=[[0.0, 0.0, 0.0]], direction=[[1.0, 0.0, 0.0]], speed=-0.1), "^speed must be positive"),
        (dict(position=[[0.0, 0.0, 0.0]], position_noise=-1e-4), "^position_noise must be non-negative"),
        (dict(position=[[0.0, 0.0, 0.0]], orientation_noise=[0.1, 0.2]), r"^orientation_noise must broadcast to \(1,\)"),
        (dict(), "needs a position, a quaternion or a direction"),
    ],
)
def test_bad_pose_via_points_raise(kwargs, message):
    with pytest.raises(ValueError, match=message):
        tp.PoseViaPoints(t=[0.5], **kwargs)


def test_bad_pose_via_point_times():
    with pytest.raises(ValueError, match="^t has 2 times but the via-poses have M = 1"):
        tp.PoseViaPoints(t=[0.1, 0.2], position=[[0.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match="^t contains NaN or Inf"):
        tp.PoseViaPoints(t=[NAN], quaternion=UNIT)


def test_adapt_rejects_the_wrong_kind_of_via_points(small_pose_model):
    positions_only = tp.GPMovementPrimitive(kernel="rbf", optimizer_iterations=0).fit(
        [tp.Demonstration(torch.linspace(0, 1, 30, dtype=F64), torch.rand(30, 3, generator=torch.Generator().manual_seed(0), dtype=F64))])
    with pytest.raises(TypeError, match="^via_points must be ViaPoints, got PoseViaPoints"):
        positions_only.adapt(tp.PoseViaPoints(t=[0.5], position=[[0.0, 0.0, 0.0]], quaternion=UNIT))
    with pytest.raises(TypeError, match="^via_points must be PoseViaPoints, got ViaPoints"):
        small_pose_model.adapt(tp.ViaPoints(t=[0.5], y=[[0.0, 0.0, 0.0]]))
    with pytest.raises(ValueError, match="^t with shape"):  # per-set times for a different batch
        small_pose_model.adapt(tp.PoseViaPoints(t=[[0.1], [0.2], [0.3]], position=[[[0.0, 0.0, 0.0]]] * 2))
    with pytest.raises(ValueError, match="outside the demonstrated range"):
        small_pose_model.adapt(tp.PoseViaPoints(t=[1.5], position=[[0.0, 0.0, 0.0]]))
    with pytest.raises(ValueError, match="^direction rows must be all finite or all NaN"):  # 2D heading
        tp.ViaPoints(t=[0.5], y=[[0.0, 0.0]], direction=[[NAN, 1.0]])


def test_bad_pose_demonstrations_and_fits(small_pose_model):
    t = torch.linspace(0, 1, 10, dtype=F64)
    position = torch.zeros(10, 3, dtype=F64)
    quaternion = torch.tensor(UNIT, dtype=F64).expand(10, 4).clone()
    with pytest.raises(ValueError, match="^quaternion must hold unit quaternions .* norm 0"):
        tp.PoseDemonstration(t, position, torch.where(torch.arange(10)[:, None] == 3, 0.0, quaternion))
    with pytest.raises(ValueError, match="^quaternion contains NaN or Inf"):
        tp.PoseDemonstration(t, position, torch.where(torch.arange(10)[:, None] == 3, NAN, quaternion))
    with pytest.raises(ValueError, match=r"^quaternion must have shape \(N, 4\)"):
        tp.PoseDemonstration(t, position, quaternion[:, :3])
    with pytest.raises(TypeError, match=r"^demos\[0\] must be a PoseDemonstration"):
        tp.PoseMovementPrimitive().fit([tp.Demonstration(t, position)])
    with pytest.raises(ValueError, match="^orientation must be 'tangent' or 'quaternion'"):
        tp.PoseMovementPrimitive(orientation="euler")
    with pytest.raises(ValueError, match="not fitted yet"):
        tp.PoseMovementPrimitive().predict(t)
    # a failing fit leaves a fitted pose model as it was
    grid = torch.linspace(0, 1, 33, dtype=F64)
    before = small_pose_model.predict(grid)
    q_ref = small_pose_model.q_ref.clone()
    with pytest.raises(ValueError):
        small_pose_model.fit([tp.PoseDemonstration(t, position, quaternion)],
                             via_points=tp.PoseViaPoints(t=[3.0], position=[[0.0, 0.0, 0.0]]))
    assert torch.equal(small_pose_model.q_ref, q_ref)  # identity: a refused fit writes nothing
    for a, b in zip(before, small_pose_model.predict(grid)):
        assert torch.equal(a, b)  # unchanged model, same grid: same ops, same data


def main() -> int:
    """All 30 LASA shapes: the heading check, its distribution and the worst case."""
    import time

    rows, start = [], time.perf_counter()
    for shape in tp.data.lasa_shapes():
        r = heading_case(shape)
        rows.append(r)
        print(f"{shape:18s} {r['kernel']:16s} start cos {r['start_cos']:.6f}  end cos {r['end_cos']:.6f}  "
              f"end error {r['end_error']:.1e} x extent", flush=True)
    worst = min(rows, key=lambda r: min(r["start_cos"], r["end_cos"]))
    cosines = np.array([[r["start_cos"], r["end_cos"]] for r in rows])
    print(f"\n{len(rows)} shapes in {time.perf_counter() - start:.0f} s")
    for label, column in (("start cos", cosines[:, 0]), ("end cos", cosines[:, 1])):
        print(f"{label}: min {column.min():.6f}  5% {np.quantile(column, 0.05):.6f}  median {np.median(column):.6f}  "
              f"max {column.max():.6f}")
    print(f"worst: {worst['shape']} (start {worst['start_cos']:.6f}, end {worst['end_cos']:.6f}); "
          f"largest end error {max(r['end_error'] for r in rows):.1e} x extent")
    failed = [r["shape"] for r in rows if min(r["start_cos"], r["end_cos"]) < 0.999 or r["end_error"] > 1e-6]
    print("failed:", failed or "none")
    return 1 if failed else 0


def test_unit_quaternion_bound_in_float32():
    """The pose route's decoding (``q_ref exp(v)``, rotation vectors up to pi) in float32 stays
    inside :func:`unit_quaternion_tol` at float32's eps."""
    g = torch.Generator().manual_seed(2)
    q_ref = torch.randn(1000, 4, generator=g, dtype=torch.float32)
    q_ref = q_ref / q_ref.norm(dim=-1, keepdim=True)
    v = torch.randn(1000, 3, generator=g, dtype=torch.float32)
    v = v / v.norm(dim=-1, keepdim=True) * torch.rand(1000, 1, generator=g) * torch.pi
    q = compose_rotation_vector(q_ref, v)
    assert float((q.norm(dim=-1) - 1).abs().max()) <= unit_quaternion_tol(torch.float32)


if __name__ == "__main__":
    sys.exit(main())
