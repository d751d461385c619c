"""Bad input to the demonstrations (Demonstration, PoseDemonstration) and torchpwlfd.data
(resampling, alignment, loaders)."""

from __future__ import annotations

import pytest
import torch

import torchpwlfd as tp

from conftest import rounding_tol

from .battery import bad, bad_input_test, _demo_data, F64, good, INF, mutation, mutation_test, NAN, TE, VE, VT, _with


# --- Demonstration --------------------------------------------------------------------------
_t, _y = _demo_data()

bad("demo-nan-y", VE, "y contains NaN", lambda c: tp.Demonstration(c.t, _with(c.y, (3, 1), NAN)))
bad("demo-inf-y", VE, "y contains NaN or Inf", lambda c: tp.Demonstration(c.t, _with(c.y, (3, 0), INF)))
bad("demo-nan-t", VE, "t contains NaN", lambda c: tp.Demonstration(_with(c.t, 5, NAN), c.y))
bad("demo-inf-t", VE, "t contains NaN or Inf", lambda c: tp.Demonstration(_with(c.t, 5, -INF), c.y))
bad("demo-empty", VE, "t must hold at least 1", lambda c: tp.Demonstration(torch.empty(0, dtype=F64), torch.empty(0, 2, dtype=F64)))
bad("demo-unsorted-t", VE, "t must be strictly increasing", lambda c: tp.Demonstration(c.t.flip(0), c.y))
bad("demo-duplicate-t", VE, "t has duplicate times", lambda c: tp.Demonstration(_with(c.t, 4, c.t[3]), c.y))
bad("demo-length-mismatch", VE, "t and y must have the same length", lambda c: tp.Demonstration(c.t[:-1], c.y))
bad("demo-y-3d", VE, r"y must have shape \(N, D\)", lambda c: tp.Demonstration(c.t, c.y.unsqueeze(-1)))
bad("demo-y-no-dims", VE, "y must have at least one output dimension", lambda c: tp.Demonstration(c.t, c.y[:, :0]))
bad("demo-t-2d", VE, "t must be 1-D", lambda c: tp.Demonstration(c.t.reshape(6, 10), c.y[:6]))
bad("demo-complex", TE, "y must be real", lambda c: tp.Demonstration(c.t, c.y.to(torch.complex128)))
bad("demo-string", TE, "y must be a real numeric array", lambda c: tp.Demonstration([0.0, 1.0], ["a", "b"]))
bad("demo-ragged", VT, "y", lambda c: tp.Demonstration([0.0, 1.0], [[1.0, 2.0], [3.0]]))
bad("demo-meta-y", VE, "y is on the 'meta' device", lambda c: tp.Demonstration(c.t, c.y.to("meta")))
bad("demo-meta-t", VE, "t is on the 'meta' device", lambda c: tp.Demonstration(c.t.to("meta"), c.y))


@good("demo-int-promoted-to-float64")
def _(c):
    d = tp.Demonstration(torch.arange(5), torch.arange(10).reshape(5, 2))
    assert d.t.dtype == F64 and d.y.dtype == F64
    assert torch.equal(d.y, torch.arange(10, dtype=F64).reshape(5, 2))  # bit for bit: small integers are exact in float64


@good("demo-float16-promoted-to-float32")
def _(c):
    d = tp.Demonstration(c.t.half(), c.y.half())
    assert d.y.dtype == torch.float32 and torch.equal(d.y, c.y.half().float())  # bit for bit: the same half -> float cast of the same data


@good("demo-noncontiguous-expanded-copied")
def _(c):
    y = torch.zeros(60, 4, dtype=F64)
    y[:, ::2] = c.y  # non-contiguous view
    t = c.t.clone()
    d = tp.Demonstration(t, y[:, ::2])
    e = tp.Demonstration(c.t, torch.tensor([1.0, 2.0], dtype=F64).expand(60, 2))
    assert torch.equal(d.y, c.y) and d.y.is_contiguous() and torch.equal(e.y[:, 1], torch.full((60,), 2.0, dtype=F64))  # bit for bit: a contiguous copy of the same values
    t[0] = -1.0  # the demonstration keeps its own copy
    assert float(d.t[0]) == 0.0


@good("demo-negative-times-fit-equals-shifted")
def _(c):
    shifted = tp.GPMovementPrimitive(kernel="rbf", optimizer_iterations=5).fit(tp.Demonstration(c.t - 5.0, c.y))
    assert shifted.time_range == pytest.approx((-5.0, -4.0))
    mean, _ = shifted.predict(c.grid - 5.0)
    assert torch.allclose(mean, c.model.predict(c.grid)[0], atol=1e-6)


# --- PoseDemonstration ----------------------------------------------------------------------
bad("pose-demo-zero-quaternion", VE, "quaternion must hold unit quaternions.*norm 0",
    lambda c: tp.PoseDemonstration(c.pose_t, c.position, _with(c.quaternion, 4, 0.0)))
bad("pose-demo-nonunit-quaternion", VE, "quaternion must hold unit quaternions",
    lambda c: tp.PoseDemonstration(c.pose_t, c.position, c.quaternion * 1.1))
bad("pose-demo-nan-quaternion", VE, "quaternion contains NaN",
    lambda c: tp.PoseDemonstration(c.pose_t, c.position, _with(c.quaternion, (2, 0), NAN)))
bad("pose-demo-quaternion-shape", VE, r"quaternion must have shape \(N, 4\)",
    lambda c: tp.PoseDemonstration(c.pose_t, c.position, c.quaternion[:, :3]))
bad("pose-demo-position-shape", VE, r"position must have shape \(N, 3\)",
    lambda c: tp.PoseDemonstration(c.pose_t, c.position[:, :2], c.quaternion))
bad("pose-demo-length-mismatch", VE, "same length", lambda c: tp.PoseDemonstration(c.pose_t[:-1], c.position, c.quaternion))
bad("pose-demo-unsorted-t", VE, "t must be strictly increasing",
    lambda c: tp.PoseDemonstration(c.pose_t.flip(0), c.position, c.quaternion))
bad("pose-demo-meta", VE, "position is on the 'meta' device",
    lambda c: tp.PoseDemonstration(c.pose_t, c.position.to("meta"), c.quaternion))


@good("pose-demo-sign-flips-made-continuous")
def _(c):
    q = c.quaternion.clone()
    q[10:20] *= -1
    d = tp.PoseDemonstration(c.pose_t, c.position, q * (1 + 5e-4))  # rounding-size norm error: renormalised
    assert torch.allclose(d.quaternion, c.quaternion, rtol=0, atol=rounding_tol(1.0, n=8))  # q / |q|: a few roundings of 1

# --- data: alignment, resampling, loaders ----------------------------------------------------
bad("resample-nan", VE, "t_new contains NaN", lambda c: tp.data.resample(c.demo, torch.tensor([NAN])))
bad("resample-outside", VE, "t_new must lie within", lambda c: tp.data.resample(c.demo, torch.tensor([2.0])))
bad("resample-pose-outside", VE, "t_new must lie within", lambda c: tp.data.resample_pose(c.pose_demo, torch.tensor([-1.0])))
bad("align-empty", VE, "demos must hold at least one", lambda c: tp.data.align([]))
bad("align-mixed-D", VE, r"demos\[1\] has dimension D=1", lambda c: tp.data.align([c.demo, tp.Demonstration(c.t, c.y[:, :1])]))
bad("align-one-sample", VE, r"demos\[1\] has 1 sample", lambda c: tp.data.align([c.demo, tp.Demonstration(c.t[:1], c.y[:1])]))
bad("lasa-unknown-shape", VE, "shape 'nope' is not a LASA shape", lambda c: tp.data.load_lasa("nope"))
bad("lasa-n-demos-zero", VE, "n_demos must be in", lambda c: tp.data.load_lasa("GShape", n_demos=0))
bad("pose-csv-missing", FileNotFoundError, "does not exist", lambda c: tp.data.load_pose_csv("/nonexistent/pose.csv"))

@mutation("Demonstration")
def _(c, x):
    tp.Demonstration(x(c.t), x(c.y))

@mutation("PoseDemonstration")
def _(c, x):
    q = c.quaternion.clone()
    q[5:9] *= -1  # sign flips, made continuous on a copy
    tp.PoseDemonstration(x(c.pose_t), x(c.position), x(q))

@mutation("data")
def _(c, x):
    tp.data.resample(c.demo, x(torch.linspace(0.1, 0.9, 7, dtype=F64)))
    tp.data.resample_pose(c.pose_demo, x(torch.linspace(0.1, 1.9, 7, dtype=F64)))
    tp.data.align([c.demo, tp.Demonstration(c.t, c.y * 1.1)])
    tp.noise.envelope(x(torch.stack([c.y, c.y + 0.1, c.y - 0.1])))


test_bad_input = bad_input_test(__name__)
test_caller_tensors_are_never_mutated = mutation_test(__name__)
