"""Bad input to the pose primitive: PoseMovementPrimitive (used before fit, predict, fit, adapt)
and PoseViaPoints."""

from __future__ import annotations

import warnings

import torch

import torchpwlfd as tp
from torchpwlfd.orientation import geodesic_distance

from conftest import learned_mean_tol, lebesgue_constant, rounding_tol, solve_tol

from .battery import bad, bad_input_test, F64, _finite, good, INF, mutation, mutation_test, NAN, _NOT_FITTED, TE, VE, _with


bad("unfitted-pose-predict", VE, _NOT_FITTED, lambda c: tp.PoseMovementPrimitive().predict(c.pose_t))
bad("unfitted-pose-adapt", VE, _NOT_FITTED,
    lambda c: tp.PoseMovementPrimitive().adapt(tp.PoseViaPoints(t=[0.5], position=[[0.5, 0.0, 0.4]])))
bad("unfitted-pose-save", VE, _NOT_FITTED, lambda c: tp.PoseMovementPrimitive().save("unused.pt"))
bad("unfitted-pose-variance", VE, _NOT_FITTED, lambda c: tp.PoseMovementPrimitive().predict_variance(c.pose_t))

bad("pose-predict-nan-t", VE, "t contains NaN", lambda c: c.pose_model.predict(_with(c.pose_grid, 0, NAN)))

# --- PoseViaPoints and pose adaptation ---------------------------------------------------------
def _pvias(c, **changes):
    tv, p, q = c.pose_vias()
    args = dict(t=tv, position=p, quaternion=q)
    args.update(changes)
    return tp.PoseViaPoints(**args)


bad("pose-vias-zero-quaternion", VE, "quaternion must hold unit quaternions.*norm 0",
    lambda c: _pvias(c, quaternion=torch.zeros(2, 4, dtype=F64)))
bad("pose-vias-nonunit-quaternion", VE, "quaternion must hold unit quaternions.*norm 1.1",
    lambda c: _pvias(c, quaternion=c.pose_vias()[2] * 1.1))
bad("pose-vias-partly-nan-quaternion", VE, "quaternion rows must be all finite or all NaN",
    lambda c: _pvias(c, quaternion=_with(c.pose_vias()[2], (0, 1), NAN)))
bad("pose-vias-inf-position", VE, "position contains Inf", lambda c: _pvias(c, position=_with(c.pose_vias()[1], (0, 0), INF)))
bad("pose-vias-t-length", VE, "t has 1 times but the via-poses have M = 2", lambda c: _pvias(c, t=[0.6]))
bad("pose-vias-M-mismatch", VE, "quaternion has batch/points", lambda c: _pvias(c, quaternion=c.pose_vias()[2][:1]))
bad("pose-vias-quaternion-shape", VE, r"quaternion must have shape \(\*B, M, 4\)", lambda c: _pvias(c, quaternion=c.pose_vias()[2][:, :3]))
bad("pose-vias-speed-negative", VE, "speed must be positive",
    lambda c: _pvias(c, direction=torch.ones(2, 3, dtype=F64), speed=-1.0))
bad("pose-vias-speed-without-direction", VE, "speed is given but no direction", lambda c: _pvias(c, speed=1.0))
bad("pose-vias-position-noise-negative", VE, "position_noise must be non-negative", lambda c: _pvias(c, position_noise=-1.0))
bad("pose-vias-orientation-noise-negative", VE, "orientation_noise must be non-negative", lambda c: _pvias(c, orientation_noise=-1.0))
bad("pose-vias-position-noise-shape", VE, "position_noise must broadcast", lambda c: _pvias(c, position_noise=torch.ones(5)))
bad("pose-vias-position-noise-nan", VE, "position_noise contains NaN", lambda c: _pvias(c, position_noise=NAN))
bad("pose-vias-zero-direction", VE, "direction has a zero-length row", lambda c: _pvias(c, direction=torch.zeros(2, 3, dtype=F64)))
bad("pose-vias-nothing", VE, "PoseViaPoints needs", lambda c: tp.PoseViaPoints(t=[0.5]))
bad("pose-vias-meta", VE, "position is on the 'meta' device", lambda c: _pvias(c, position=torch.zeros(2, 3, device="meta")))
bad("pose-adapt-gp-viapoints", TE, "via_points must be PoseViaPoints", lambda c: c.pose_model.adapt(tp.ViaPoints(t=[0.5], y=[[0.0] * 6])))
bad("pose-adapt-outside-range", VE, "via_points time 2.5 s lies outside", lambda c: c.pose_model.adapt(_pvias(c, t=[0.6, 2.5])))
bad("pose-adapt-close-conflicting", VE, "via_points 0 and 1 are",
    lambda c: c.pose_model.adapt(_pvias(c, t=torch.tensor([1.0, 1.0 + 1e-10], dtype=F64))))
bad("pose-fit-empty", VE, "demos must be a PoseDemonstration or a non-empty list", lambda c: tp.PoseMovementPrimitive().fit([]))
bad("pose-fit-wrong-type", TE, r"demos\[0\] must be a PoseDemonstration", lambda c: tp.PoseMovementPrimitive().fit([c.demo]))
bad("pose-fit-one-sample", VE, r"demos\[0\] has 1 sample",
    lambda c: tp.PoseMovementPrimitive(kernel="rbf").fit(tp.PoseDemonstration(c.pose_t[:1], c.position[:1], c.quaternion[:1])))
bad("pose-ctor-orientation", VE, "orientation must be 'tangent' or 'quaternion'", lambda c: tp.PoseMovementPrimitive(orientation="euler"))
bad("pose-fit-via-direction", VE, "directions belong in adapt",
    lambda c: c.pose_model.fit(c.pose_demo, via_points=_pvias(c, direction=torch.ones(2, 3, dtype=F64))))
bad("pose-fit-via-batch", VE, "via_points in fit must be one set",
    lambda c: c.pose_model.fit(c.pose_demo, via_points=tp.PoseViaPoints(t=[0.6], position=torch.zeros(2, 1, 3, dtype=F64))))


def _pose_met(c, adapted, tv, p, q, tol_p=1e-8, tol_q=1e-8):
    position, quaternion = adapted(tv)
    _finite(position, quaternion)
    assert torch.allclose(quaternion.norm(dim=-1), torch.ones((), dtype=F64), rtol=0, atol=rounding_tol(1.0, n=8))  # normalised
    assert float((position - p).abs().max()) < tol_p
    assert float(geodesic_distance(quaternion, q).max()) < tol_q


@good("pose-adapt-nearly-unit-quaternion-renormalised")
def _(c):
    tv, p, q = c.pose_vias()
    _pose_met(c, c.pose_model.adapt(tp.PoseViaPoints(t=tv, position=p, quaternion=q * (1 + 5e-4))), tv, p, q)


@good("pose-adapt-negated-quaternion-same-rotation")
def _(c):
    tv, p, q = c.pose_vias()
    a = c.pose_model.adapt(tp.PoseViaPoints(t=tv, position=p, quaternion=q))(c.pose_grid)
    b = c.pose_model.adapt(tp.PoseViaPoints(t=tv, position=p, quaternion=-q))(c.pose_grid)
    gp = c.pose_model.gp  # positions do not see the quaternion's sign: the same position solve twice
    tol = solve_tol(torch.linalg.cond(gp.kernel_(tv, tv)), a[0], n=tv.numel(), paths=2) + learned_mean_tol(
        gp, tv, 0, lebesgue_constant(gp, tv, c.pose_grid))
    assert torch.allclose(a[0], b[0], rtol=0, atol=tol)
    assert float(geodesic_distance(a[1], b[1]).max()) < 1e-6


@good("pose-adapt-free-orientation-row")
def _(c):
    tv, p, q = c.pose_vias()
    q = q.clone()
    q[0] = NAN
    adapted = c.pose_model.adapt(tp.PoseViaPoints(t=tv, position=p, quaternion=q))
    position, quaternion = adapted(tv)
    assert float((position - p).abs().max()) < 1e-8 and float(geodesic_distance(quaternion[1], q[1])) < 1e-8
    _finite(*adapted(c.pose_grid))


@good("pose-adapt-float32-and-float16-vias")
def _(c):
    tv, p, q = c.pose_vias()
    for dtype, tol in ((torch.float32, 1e-5), (torch.float16, 2e-3)):
        vias = tp.PoseViaPoints(t=tv.to(dtype), position=p.to(dtype), quaternion=q.to(dtype))
        position, quaternion = c.pose_model.adapt(vias)(tv)
        _finite(position, quaternion)
        assert float((position - p).abs().max()) < tol and float(geodesic_distance(quaternion, q).max()) < 10 * tol


@good("pose-adapt-1000-vias-consistent")
def _(c):
    tv = torch.linspace(0.0, 2.0, 1000, dtype=F64)
    p, q = c.pose_model.predict(tv)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        adapted = c.pose_model.adapt(tp.PoseViaPoints(t=tv, position=p, quaternion=q))
        _pose_met(c, adapted, tv, p, q, tol_p=1e-3, tol_q=1e-3)
        _finite(*adapted(c.pose_grid))

@mutation("PoseViaPoints")
def _(c, x):
    tv, p, q = c.pose_vias()
    tp.PoseViaPoints(t=x(tv), position=x(p), quaternion=x(q * (1 + 1e-4)), direction=x(torch.ones(2, 3, dtype=F64)),
                     speed=x(torch.ones(2, dtype=F64)), position_noise=x(torch.zeros(2, 3, dtype=F64)),
                     orientation_noise=x(torch.zeros(2, dtype=F64)))

@mutation("PoseMovementPrimitive")
def _(c, x):
    tv, p, q = c.pose_vias()
    vias = tp.PoseViaPoints(t=tv, position=p, quaternion=q, direction=torch.tensor([[1.0, 0, 0], [NAN] * 3], dtype=F64))
    for name in ("t", "position", "quaternion", "direction"):
        object.__setattr__(vias, name, x(getattr(vias, name)))
    adapted = c.pose_model.adapt(vias)
    adapted(x(c.pose_grid))
    c.pose_model.predict(x(c.pose_grid))
    demo = tp.PoseDemonstration(c.pose_t, c.position, c.quaternion)
    for name in ("t", "position", "quaternion"):
        object.__setattr__(demo, name, x(getattr(demo, name)))
    tp.PoseMovementPrimitive(kernel="rbf", optimizer_iterations=1).fit([demo])


test_bad_input = bad_input_test(__name__)
test_caller_tensors_are_never_mutated = mutation_test(__name__)
