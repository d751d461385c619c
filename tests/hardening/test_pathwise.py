"""Bad input, everywhere: every public entry point either raises a clear error naming the argument
or returns a documented, correct result. Never a silent wrong answer, a NaN output, or a corrupted
model (after every case the shared fitted models are compared with their snapshots).

Also: caller tensors are never mutated (values and version counters), and loading a saved model
never executes code from the file.

The battery's size is in a test id (``test_battery_size[<n>_cases]``) and in a warning of the
warnings summary, so it shows in any pytest output.
"""

from __future__ import annotations

import math
import pickle
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pytest
import torch

import torchpwlfd as tp
from torchpwlfd.orientation import geodesic_distance, quaternion_exp, quaternion_multiply

from conftest import learned_mean_tol, lebesgue_constant, rounding_tol, solve_tol

F64 = torch.float64
NAN = float("nan")
INF = float("inf")


# ------------------------------------------------------------------ shared fitted models
def _demo_data():
    t = torch.linspace(0.0, 1.0, 60, dtype=F64)
    y = torch.stack([torch.sin(2 * math.pi * t), torch.cos(math.pi * t)], -1)
    return t, y


def _pose_data():
    t = torch.linspace(0.0, 2.0, 41, dtype=F64)
    s = (t / 2.0).unsqueeze(-1)
    position = torch.tensor([0.55, -0.2, 0.45], dtype=F64) + s * torch.tensor([-0.05, 0.5, -0.07], dtype=F64)
    yaw = torch.zeros(41, 3, dtype=F64)
    yaw[:, 2] = 0.5 * s[:, 0]
    quaternion = quaternion_multiply(quaternion_exp(yaw), torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=F64).expand(41, 4))
    return t, position, quaternion


def _state_snapshot(module: torch.nn.Module) -> dict[str, Any]:
    return {k: (v.detach().clone() if isinstance(v, torch.Tensor) else v) for k, v in module.state_dict().items()}


def _same_state(a: dict[str, Any], b: dict[str, Any]) -> bool:
    if a.keys() != b.keys():
        return False
    for k in a:
        x, y = a[k], b[k]
        if isinstance(x, torch.Tensor):
            if not (isinstance(y, torch.Tensor) and x.dtype == y.dtype and x.shape == y.shape and torch.equal(x, y)):
                return False
        elif x != y:
            return False
    return True


@dataclass
class Context:
    t: torch.Tensor
    y: torch.Tensor
    demo: tp.Demonstration
    model: Any
    pose_t: torch.Tensor
    position: torch.Tensor
    quaternion: torch.Tensor
    pose_demo: tp.PoseDemonstration
    pose_model: Any
    grid: torch.Tensor
    pose_grid: torch.Tensor
    snapshots: dict = field(default_factory=dict)
    _robot: Any = None

    @property
    def robot(self):
        if self._robot is None:
            pytest.importorskip("pybullet_data")
            self._robot = tp.robots.IIWA()
        return self._robot

    def vias(self, times=(0.3, 0.7), shift=0.2) -> tp.ViaPoints:
        tv = torch.tensor(times, dtype=F64)
        return tp.ViaPoints(t=tv, y=self.model.predict(tv)[0] + shift)

    def pose_vias(self, times=(0.6, 1.4)) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        tv = torch.tensor(times, dtype=F64)
        p, q = self.pose_model.predict(tv)
        return tv, p + 0.02, q

    def snapshot(self) -> None:
        self.snapshots = {
            "model": _state_snapshot(self.model),
            "pose_model": _state_snapshot(self.pose_model),
            "predict": self.model.predict(self.grid)[0].clone(),
            "pose_predict": tuple(x.clone() for x in self.pose_model.predict(self.pose_grid)),
        }

    def assert_unchanged(self) -> None:
        assert _same_state(self.snapshots["model"], _state_snapshot(self.model)), "the GP model was modified"
        assert _same_state(self.snapshots["pose_model"], _state_snapshot(self.pose_model)), "the pose model was modified"
        assert torch.equal(self.model.predict(self.grid)[0], self.snapshots["predict"])
        for a, b in zip(self.pose_model.predict(self.pose_grid), self.snapshots["pose_predict"]):
            assert torch.equal(a, b)


@pytest.fixture(scope="module")
def ctx() -> Context:
    t, y = _demo_data()
    demo = tp.Demonstration(t, y)
    model = tp.GPMovementPrimitive(kernel="rbf", optimizer_iterations=5).fit(demo)
    pt, position, quaternion = _pose_data()
    pose_demo = tp.PoseDemonstration(pt, position, quaternion)
    pose_model = tp.PoseMovementPrimitive(kernel="rbf", optimizer_iterations=5).fit(pose_demo)
    context = Context(t, y, demo, model, pt, position, quaternion, pose_demo, pose_model,
                      grid=torch.linspace(0.0, 1.0, 37, dtype=F64), pose_grid=torch.linspace(0.0, 2.0, 23, dtype=F64))
    context.snapshot()
    return context


# ------------------------------------------------------------------ the battery
@dataclass(frozen=True)
class Case:
    id: str
    fn: Callable[[Context], Any]
    raises: Any = None  # exception type(s), or None: fn asserts a documented result itself
    match: str | None = None  # must appear in the message (the argument's name)


CASES: list[Case] = []


def bad(id: str, raises: Any, match: str, fn: Callable[[Context], Any]) -> None:
    CASES.append(Case(id, fn, raises, match))


def good(id: str):
    def register(fn):
        CASES.append(Case(id, fn))
        return fn

    return register


VE, TE = ValueError, TypeError
VT = (ValueError, TypeError)


def _finite(*tensors) -> None:
    for x in tensors:
        assert bool(torch.isfinite(x).all()), "non-finite output"


# --- Demonstration --------------------------------------------------------------------------
_t, _y = _demo_data()


def _with(x: torch.Tensor, index, value) -> torch.Tensor:
    x = x.clone()
    x[index] = value
    return x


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
    assert torch.equal(d.y, torch.arange(10, dtype=F64).reshape(5, 2))


@good("demo-float16-promoted-to-float32")
def _(c):
    d = tp.Demonstration(c.t.half(), c.y.half())
    assert d.y.dtype == torch.float32 and torch.equal(d.y, c.y.half().float())


@good("demo-noncontiguous-expanded-copied")
def _(c):
    y = torch.zeros(60, 4, dtype=F64)
    y[:, ::2] = c.y  # non-contiguous view
    t = c.t.clone()
    d = tp.Demonstration(t, y[:, ::2])
    e = tp.Demonstration(c.t, torch.tensor([1.0, 2.0], dtype=F64).expand(60, 2))
    assert torch.equal(d.y, c.y) and d.y.is_contiguous() and torch.equal(e.y[:, 1], torch.full((60,), 2.0, dtype=F64))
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


# --- GPMovementPrimitive construction and fit (on the shared model: a failed fit changes nothing)
bad("ctor-kernel-unknown", VE, "kernel 'foo' is not supported", lambda c: tp.GPMovementPrimitive(kernel="foo"))
bad("ctor-kernel-not-str", TE, "kernel must be a string", lambda c: tp.GPMovementPrimitive(kernel=3))
bad("ctor-via-noise-negative", VE, "via_noise", lambda c: tp.GPMovementPrimitive(via_noise=-1.0))
bad("ctor-via-noise-nan", VE, "via_noise", lambda c: tp.GPMovementPrimitive(via_noise=NAN))
bad("ctor-envelope-k-zero", VE, "envelope_k", lambda c: tp.GPMovementPrimitive(envelope_k=0.0))
bad("ctor-dtype-int", TE, "dtype", lambda c: tp.GPMovementPrimitive(dtype=torch.int64))
bad("ctor-dtype-float16", TE, "dtype", lambda c: tp.GPMovementPrimitive(dtype=torch.float16))
bad("ctor-hyperparameter-points-1", VE, "max_hyperparameter_points", lambda c: tp.GPMovementPrimitive(max_hyperparameter_points=1))
bad("fit-demos-empty", VE, "demos is empty", lambda c: c.model.fit([]))
bad("fit-demos-tensor", TE, "demos must be a Demonstration", lambda c: c.model.fit(c.y))
bad("fit-demos-wrong-item", TE, r"demos\[1\] must be a Demonstration", lambda c: c.model.fit([c.demo, c.y]))
bad("fit-demos-mismatched-D", VE, "same output dimension",
    lambda c: c.model.fit([c.demo, tp.Demonstration(c.t, c.y[:, :1])]))
bad("fit-one-sample", VE, r"demos\[0\] has 1 sample", lambda c: c.model.fit(tp.Demonstration(c.t[:1], c.y[:1])))
bad("fit-unaligned-clocks", VE, "different time stamps",
    lambda c: tp.GPMovementPrimitive(kernel="rbf", align=False).fit([c.demo, tp.Demonstration(c.t * 2, c.y)]))
bad("fit-via-not-viapoints", TE, "via_points must be ViaPoints", lambda c: c.model.fit(c.demo, via_points=(c.t[:2], c.y[:2])))
bad("fit-via-outside-range", VE, "via_points times must lie in the demonstrated range",
    lambda c: c.model.fit(c.demo, via_points=tp.ViaPoints(t=[1.5], y=[[0.0, 0.0]])))
bad("fit-via-negative-time", VE, "via_points times must lie",
    lambda c: c.model.fit(c.demo, via_points=tp.ViaPoints(t=[-0.1], y=[[0.0, 0.0]])))
bad("fit-via-direction", VE, "via_points in fit must give values y only",
    lambda c: c.model.fit(c.demo, via_points=tp.ViaPoints(t=[0.5], y=[[0.0, 0.0]], direction=[[1.0, 0.0]])))
bad("fit-via-batch", VE, "via_points in fit must be one set",
    lambda c: c.model.fit(c.demo, via_points=tp.ViaPoints(t=[0.5], y=torch.zeros(2, 1, 2, dtype=F64))))
bad("fit-via-wrong-D", VE, "via_points have D = 3",
    lambda c: c.model.fit(c.demo, via_points=tp.ViaPoints(t=[0.5], y=[[0.0, 0.0, 0.0]])))
bad("fit-noise-floor-negative", VE, "noise_floor must be positive",
    lambda c: tp.GPMovementPrimitive(kernel="rbf", noise_floor=-1.0).fit(c.demo))
bad("fit-noise-floor-nan", VE, "noise_floor contains NaN", lambda c: tp.GPMovementPrimitive(kernel="rbf", noise_floor=NAN).fit(c.demo))
bad("fit-noise-floor-shape", VE, "floor must be a float or broadcast",
    lambda c: tp.GPMovementPrimitive(kernel="rbf", noise_floor=torch.ones(5, dtype=F64)).fit(c.demo))
bad("fit-candidates-empty", VE, "candidates", lambda c: tp.GPMovementPrimitive(candidates=()).fit(c.demo))
bad("fit-envelope-unknown", VE, "method must be one of", lambda c: tp.GPMovementPrimitive(kernel="rbf", envelope="foo").fit(c.demo))

# --- used before fit -------------------------------------------------------------------------
_NOT_FITTED = "not fitted yet"
bad("unfitted-predict", VE, _NOT_FITTED, lambda c: tp.GPMovementPrimitive().predict(c.t))
bad("unfitted-predict-derivative", VE, _NOT_FITTED, lambda c: tp.GPMovementPrimitive().predict_derivative(c.t))
bad("unfitted-adapt", VE, _NOT_FITTED, lambda c: tp.GPMovementPrimitive().adapt(c.vias()))
bad("unfitted-adapter", VE, _NOT_FITTED, lambda c: tp.GPMovementPrimitive().adapter([0.5], c.t))
bad("unfitted-save", VE, _NOT_FITTED, lambda c: tp.GPMovementPrimitive().save("unused.pt"))
bad("unfitted-n-dims", VE, _NOT_FITTED, lambda c: tp.GPMovementPrimitive().n_dims)
bad("unfitted-time-range", VE, _NOT_FITTED, lambda c: tp.GPMovementPrimitive().time_range)
bad("unfitted-gpytorch-model", VE, _NOT_FITTED, lambda c: tp.GPMovementPrimitive().gpytorch_model())
bad("unfitted-pose-predict", VE, _NOT_FITTED, lambda c: tp.PoseMovementPrimitive().predict(c.pose_t))
bad("unfitted-pose-adapt", VE, _NOT_FITTED,
    lambda c: tp.PoseMovementPrimitive().adapt(tp.PoseViaPoints(t=[0.5], position=[[0.5, 0.0, 0.4]])))
bad("unfitted-pose-save", VE, _NOT_FITTED, lambda c: tp.PoseMovementPrimitive().save("unused.pt"))
bad("unfitted-pose-variance", VE, _NOT_FITTED, lambda c: tp.PoseMovementPrimitive().predict_variance(c.pose_t))

# --- predict -------------------------------------------------------------------------------
bad("predict-nan-t", VE, "t contains NaN", lambda c: c.model.predict(_with(c.grid, 2, NAN)))
bad("predict-inf-t", VE, "t contains NaN or Inf", lambda c: c.model.predict(_with(c.grid, 2, INF)))
bad("predict-2d-t", VE, r"t must be 1-D \(T,\)", lambda c: c.model.predict(c.grid[:36].reshape(6, 6)))
bad("predict-meta-t", VE, "t is on the 'meta' device", lambda c: c.model.predict(c.grid.to("meta")))
bad("predict-string-t", TE, "t must be a real numeric array", lambda c: c.model.predict(["a"]))
bad("predict-complex-t", TE, "t must be real", lambda c: c.model.predict(c.grid.to(torch.complex128)))
bad("predict-derivative-order-3", VE, "order must be 0, 1 or 2", lambda c: c.model.predict_derivative(c.grid, 3))
bad("pose-predict-nan-t", VE, "t contains NaN", lambda c: c.pose_model.predict(_with(c.pose_grid, 0, NAN)))


@good("predict-int-t-equals-float")
def _(c):
    mean, var = c.model.predict(torch.tensor([0, 1]))
    ref_mean, ref_var = c.model.predict(torch.tensor([0.0, 1.0], dtype=F64))
    assert mean.dtype == F64 and torch.equal(mean, ref_mean) and torch.equal(var, ref_var)


@good("predict-float32-t-follows-dtype")
def _(c):
    mean, var = c.model.predict(c.grid.float())
    assert mean.dtype == torch.float32 and var.dtype == torch.float32
    assert float((mean.double() - c.model.predict(c.grid.float().double())[0]).abs().max()) < 1e-6


@good("predict-float16-t-promoted")
def _(c):
    mean, _ = c.model.predict(c.grid.half())
    assert mean.dtype == torch.float32
    assert float((mean.double() - c.model.predict(c.grid.half().double())[0]).abs().max()) < 1e-6


@good("predict-noncontiguous-expanded-t")
def _(c):
    wide = torch.stack([c.grid, c.grid], -1)[:, 0]  # a strided view
    assert not wide.is_contiguous()
    assert torch.equal(c.model.predict(wide)[0], c.model.predict(c.grid)[0])
    one = torch.tensor(0.4, dtype=F64).expand(5)
    assert torch.equal(c.model.predict(one)[0], c.model.predict(torch.full((5,), 0.4, dtype=F64))[0])


@good("predict-empty-t-gives-empty")
def _(c):
    mean, var = c.model.predict(torch.empty(0, dtype=F64))
    assert mean.shape == (0, 2) and var.shape == (0, 2)


@good("predict-unsorted-t-permutes")
def _(c):
    perm = torch.randperm(c.grid.numel(), generator=torch.Generator().manual_seed(0))
    # the learned mean at the same times in another order: each k(t, X) alpha rounded its own way
    assert torch.allclose(c.model.predict(c.grid[perm])[0], c.model.predict(c.grid)[0][perm], rtol=0,
                          atol=learned_mean_tol(c.model, c.grid))


@good("predict-outside-range-finite")
def _(c):
    mean, var = c.model.predict(torch.tensor([-3.0, 4.0], dtype=F64))  # extrapolation: back to the prior
    _finite(mean, var)
    assert bool((var > 0).all())


# --- ViaPoints -------------------------------------------------------------------------------
bad("vias-nothing", VE, "ViaPoints needs at least one", lambda c: tp.ViaPoints(t=[0.5]))
bad("vias-inf-y", VE, "y contains Inf", lambda c: tp.ViaPoints(t=[0.5], y=[[INF, 0.0]]))
bad("vias-nan-t", VE, "t contains NaN", lambda c: tp.ViaPoints(t=[NAN], y=[[0.0, 0.0]]))
bad("vias-inf-t", VE, "t contains NaN or Inf", lambda c: tp.ViaPoints(t=[INF], y=[[0.0, 0.0]]))
bad("vias-t-length", VE, "t has 2 via-point times but", lambda c: tp.ViaPoints(t=[0.2, 0.5], y=[[0.0, 0.0]]))
bad("vias-y-1d", VE, r"y must have shape \(\*B, M, D\)", lambda c: tp.ViaPoints(t=[0.5], y=[0.0, 0.0]))
bad("vias-field-shapes", VE, "direction has shape", lambda c: tp.ViaPoints(t=[0.5], y=[[0.0, 0.0]], direction=[[1.0, 0.0, 0.0]]))
bad("vias-zero-direction", VE, "direction has a zero-length row", lambda c: tp.ViaPoints(t=[0.5], direction=[[0.0, 0.0]]))
bad("vias-partly-nan-direction", VE, "direction rows must be all finite or all NaN",
    lambda c: tp.ViaPoints(t=[0.5], direction=[[NAN, 1.0]]))
bad("vias-direction-and-velocity", VE, "a direction or a velocity, not both",
    lambda c: tp.ViaPoints(t=[0.5], direction=[[1.0, 0.0]], velocity=[[1.0, 0.0]]))
bad("vias-speed-negative", VE, "speed must be positive", lambda c: tp.ViaPoints(t=[0.5], direction=[[1.0, 0.0]], speed=-1.0))
bad("vias-speed-without-direction", VE, "speed is given but no direction", lambda c: tp.ViaPoints(t=[0.5], y=[[0.0, 0.0]], speed=1.0))
bad("vias-noise-negative", VE, "noise must be non-negative", lambda c: tp.ViaPoints(t=[0.5], y=[[0.0, 0.0]], noise=-1.0))
bad("vias-noise-shape", VE, "noise must broadcast", lambda c: tp.ViaPoints(t=[0.5], y=[[0.0, 0.0]], noise=torch.ones(3)))
bad("vias-noise-nan", VE, "noise contains NaN", lambda c: tp.ViaPoints(t=[0.5], y=[[0.0, 0.0]], noise=NAN))
bad("vias-empty", VE, r"M = 0", lambda c: tp.ViaPoints(t=torch.empty(0), y=torch.empty(0, 2)))
bad("vias-no-dims", VE, r"D >= 1", lambda c: tp.ViaPoints(t=[0.5], y=torch.empty(1, 0)))
bad("vias-t-batch-mismatch", VE, "does not broadcast against the via-point batch",
    lambda c: tp.ViaPoints(t=torch.zeros(3, 1), y=torch.zeros(2, 1, 2)))
bad("vias-complex", TE, "y must be real", lambda c: tp.ViaPoints(t=[0.5], y=torch.zeros(1, 2, dtype=torch.complex64)))
bad("vias-string", TE, "y must be a real numeric array", lambda c: tp.ViaPoints(t=[0.5], y="abc"))
bad("vias-meta-y", VE, "y is on the 'meta' device", lambda c: tp.ViaPoints(t=[0.5], y=torch.zeros(1, 2, device="meta")))
bad("vias-meta-t", VE, "t is on the 'meta' device",
    lambda c: tp.ViaPoints(t=torch.zeros(1, device="meta"), y=torch.zeros(1, 2)))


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
    assert torch.equal(a, b)


@good("adapt-noncontiguous-expanded-vias")
def _(c):
    times = torch.tensor([0.3, 0.7], dtype=F64)
    y = _y_at(c, times)
    wide = torch.zeros(2, 4, dtype=F64)
    wide[:, ::2] = y
    ref = c.model.adapt(tp.ViaPoints(t=times, y=y))(c.grid)
    assert torch.equal(c.model.adapt(tp.ViaPoints(t=times, y=wide[:, ::2]))(c.grid), ref)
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
    assert torch.equal(tp.pathwise_update(**as_lists), ref)
    # closed form: h = K_to G^-1 y
    assert torch.allclose(ref, args["cross_covariance"] @ torch.full((2,), 0.5, dtype=F64))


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


# --- state dicts and files -------------------------------------------------------------------
def _gp_state(c, **changes):
    state = dict(c.model.state_dict())
    state["_extra_state"] = dict(state["_extra_state"])
    for k, v in changes.items():
        if v is None:
            del state[k]
        else:
            state[k] = v
    return state


def _extra(c, **changes):
    extra = dict(c.model.state_dict()["_extra_state"])
    extra.update(changes)
    return extra


bad("state-from-linear-into-gp", VE, "state_dict is not from a GPMovementPrimitive",
    lambda c: tp.GPMovementPrimitive().load_state_dict(torch.nn.Linear(2, 2).state_dict()))
bad("state-from-pose-into-gp", VE, "state_dict is not from a GPMovementPrimitive",
    lambda c: tp.GPMovementPrimitive().load_state_dict(c.pose_model.state_dict()))
bad("state-from-gp-into-pose", VE, "state_dict is not from a PoseMovementPrimitive",
    lambda c: tp.PoseMovementPrimitive().load_state_dict(c.model.state_dict()))
bad("state-from-gp-into-shared-pose", VE, "not from a PoseMovementPrimitive", lambda c: c.pose_model.load_state_dict(c.model.state_dict()))
bad("state-from-pose-into-shared-gp", VE, "not from a GPMovementPrimitive", lambda c: c.model.load_state_dict(c.pose_model.state_dict()))
bad("state-not-a-dict", VE, "not from a GPMovementPrimitive", lambda c: tp.GPMovementPrimitive().load_state_dict([1, 2, 3]))
bad("state-pose-not-a-dict", VE, "not from a PoseMovementPrimitive", lambda c: tp.PoseMovementPrimitive().load_state_dict([1, 2]))
bad("state-version", VE, "state_dict has version 99", lambda c: c.model.load_state_dict(_gp_state(c, _extra_state=_extra(c, version=99))))
bad("state-unfitted", VE, "state_dict is from an unfitted model",
    lambda c: c.model.load_state_dict(tp.GPMovementPrimitive().state_dict()))
bad("state-nan-tensor", VE, r"state_dict\['train_y'\] must be finite",
    lambda c: c.model.load_state_dict(_gp_state(c, train_y=c.model.train_y * NAN)))
bad("state-inf-lengthscale", VE, r"state_dict\['kernel_.lengthscale'\] must be finite",
    lambda c: c.model.load_state_dict(_gp_state(c, **{"kernel_.lengthscale": c.model.kernel_.lengthscale * INF})))
bad("state-mixed-dtype", VE, "must be finite with the dtype of train_t",
    lambda c: c.model.load_state_dict(_gp_state(c, train_noise=c.model.train_noise.float())))
bad("state-shape", VE, r"state_dict\['train_noise'\] has shape \(1, 60\)",
    lambda c: c.model.load_state_dict(_gp_state(c, train_noise=c.model.train_noise[:1])))
bad("state-missing-key", VE, r"missing \['train_noise'\]", lambda c: c.model.load_state_dict(_gp_state(c, train_noise=None)))
bad("state-negative-noise", VE, r"train_noise'\] must be positive",
    lambda c: c.model.load_state_dict(_gp_state(c, train_noise=-c.model.train_noise)))
bad("state-newer-version", VE, r"saved by torchpwlfd 9.0.*reads versions 1, 2",
    lambda c: c.model.load_state_dict(_gp_state(c, _extra_state={**_extra(c, version=3), "library_version": "9.0"})))
bad("state-unexpected-key", VE, r"unexpected \['extra_tensor'\]",
    lambda c: c.model.load_state_dict(_gp_state(c, extra_tensor=torch.zeros(1))))
bad("state-negative-lengthscale", VE, "lengthscale must be positive",
    lambda c: c.model.load_state_dict(_gp_state(c, **{"kernel_.lengthscale": -c.model.kernel_.lengthscale})))
bad("state-unknown-kernel-spec", VE, "kernel 'foo' is not supported",
    lambda c: c.model.load_state_dict(_gp_state(c, _extra_state=_extra(c, kernel_spec="foo"))))
bad("state-pose-wrong-D", VE, "state_dict holds a D = 2 GP",
    lambda c: c.pose_model.load_state_dict({**c.pose_model.state_dict(), **{"gp." + k: v for k, v in c.model.state_dict().items()}}))
bad("state-pose-q-ref-shape", VE, r"q_ref",
    lambda c: c.pose_model.load_state_dict({**c.pose_model.state_dict(), "q_ref": torch.zeros(3, dtype=F64)}))


@good("state-from-other-D-replaces-model-exactly")
def _(c):
    other = tp.GPMovementPrimitive(kernel="rbf", optimizer_iterations=2).fit(tp.Demonstration(c.t, c.y[:, :1]))
    model = tp.GPMovementPrimitive(kernel="rbf", optimizer_iterations=2).fit(c.demo)
    model.load_state_dict(other.state_dict())  # the state is loaded whole, D included
    assert model.n_dims == 1 and torch.equal(model.predict(c.grid)[0], other.predict(c.grid)[0])


def _saved(tmp: Path, obj: Any, name: str) -> Path:
    path = tmp / name
    torch.save(obj, path)
    return path


bad("load-gp-file-of-a-list", VE, "not from a GPMovementPrimitive",
    lambda c: tp.GPMovementPrimitive.load(_saved(c._tmp, [1, 2, 3], "list.pt")))
bad("load-pose-file-of-a-list", VE, "does not hold a PoseMovementPrimitive",
    lambda c: tp.PoseMovementPrimitive.load(_saved(c._tmp, [1, 2, 3], "list.pt")))
bad("load-gp-from-pose-file", VE, "not from a GPMovementPrimitive",
    lambda c: tp.GPMovementPrimitive.load(_saved(c._tmp, c.pose_model.state_dict(), "pose.pt")))
bad("load-pose-from-gp-file", VE, "does not hold a PoseMovementPrimitive",
    lambda c: tp.PoseMovementPrimitive.load(_saved(c._tmp, c.model.state_dict(), "gp.pt")))
def _garbage(tmp: Path) -> Path:
    path = tmp / "garbage.pt"
    path.write_bytes(b"not a torch file")
    return path


bad("load-garbage-file", (pickle.UnpicklingError, RuntimeError, EOFError), "", lambda c: tp.GPMovementPrimitive.load(_garbage(c._tmp)))
bad("load-missing-file", FileNotFoundError, "nope.pt", lambda c: tp.GPMovementPrimitive.load(c._tmp / "nope.pt"))


@good("save-load-roundtrip-exact")
def _(c):
    c.model.save(c._tmp / "model.pt")
    c.pose_model.save(c._tmp / "pose.pt")
    model = tp.GPMovementPrimitive.load(c._tmp / "model.pt")
    pose = tp.PoseMovementPrimitive.load(c._tmp / "pose.pt")
    assert torch.equal(model.predict(c.grid)[0], c.model.predict(c.grid)[0])
    for a, b in zip(pose.predict(c.pose_grid), c.pose_model.predict(c.pose_grid)):
        assert torch.equal(a, b)


# --- robot (IK and kinematics) ----------------------------------------------------------------
_P = torch.tensor([[0.5, 0.0, 0.5]], dtype=F64)
_Q = torch.tensor([[1.0, 0.0, 0.0, 0.0]], dtype=F64)
bad("fk-nan", VE, "q contains NaN", lambda c: c.robot.forward_kinematics(torch.full((7,), NAN)))
bad("fk-six-joints", VE, "q must have last dimension 7", lambda c: c.robot.forward_kinematics(torch.zeros(6)))
bad("fk-meta", VE, "q is on the 'meta' device", lambda c: c.robot.forward_kinematics(torch.zeros(7, device="meta")))
bad("jacobian-inf", VE, "q contains NaN or Inf", lambda c: c.robot.jacobian(torch.full((7,), INF)))
bad("ik-nan-position", VE, "position contains NaN", lambda c: c.robot.inverse_kinematics(_P * NAN, _Q))
bad("ik-nonunit-quaternion", VE, "quaternion must hold unit quaternions", lambda c: c.robot.inverse_kinematics(_P, _Q * 2))
bad("ik-zero-quaternion", VE, "quaternion must hold unit quaternions.*norm 0", lambda c: c.robot.inverse_kinematics(_P, _Q * 0))
bad("ik-quaternion-shape", VE, r"quaternion must have shape \(\*B, T, 4\)", lambda c: c.robot.inverse_kinematics(_P, _Q[:, :3]))
bad("ik-position-1d", VE, r"position must have shape \(\*B, T, 3\)", lambda c: c.robot.inverse_kinematics(_P[0], _Q[0]))
bad("ik-tolerance-zero", VE, "position_tolerance", lambda c: c.robot.inverse_kinematics(_P, _Q, position_tolerance=0.0))
bad("ik-q0-nan", VE, "q0 contains NaN", lambda c: c.robot.inverse_kinematics(_P, _Q, q0=torch.full((7,), NAN)))
bad("ik-q0-shape", VE, r"q0 must have shape", lambda c: c.robot.inverse_kinematics(_P, _Q, q0=torch.zeros(6)))
bad("ik-times-unsorted", VE, "times must be strictly increasing",
    lambda c: c.robot.inverse_kinematics(_P.expand(2, 3), _Q.expand(2, 4), times=torch.tensor([1.0, 0.0])))
bad("ik-meta", VE, "position is on the 'meta' device", lambda c: c.robot.inverse_kinematics(_P.to("meta"), _Q))
bad("robot-base-quaternion", VE, "base_quaternion must hold unit quaternions", lambda c: tp.robots.IIWA(base_quaternion=[0, 0, 0, 2.0]))
bad("robot-velocity-limit", VE, "velocity_limit must be positive", lambda c: tp.robots.IIWA(velocity_limit=-torch.ones(7)))
bad("robot-tool-position-shape", VE, r"tool_position must have shape \(3,\)", lambda c: tp.robots.IIWA(tool_position=[0.0, 0.1]))


@good("fk-int-float16-expanded-equal-float64")
def _(c):
    ref = c.robot.forward_kinematics(torch.zeros(1, 7, dtype=F64))
    for q in (torch.zeros(1, 7, dtype=torch.int64), torch.zeros(1, 7, dtype=F64).expand(4, 7)):
        p, quat = c.robot.forward_kinematics(q)
        assert torch.allclose(p, ref[0].expand_as(p)) and torch.allclose(quat, ref[1].expand_as(quat))
    p16, _ = c.robot.forward_kinematics(torch.zeros(7, dtype=torch.float16))
    assert p16.dtype == torch.float32 and torch.allclose(p16.double(), ref[0][0], atol=1e-6)


@good("ik-q0-outside-limits-gives-in-limit-targets")
def _(c):
    result = c.robot.inverse_kinematics(_P, _Q, q0=torch.full((7,), 10.0, dtype=F64))
    assert bool(c.robot.within_limits(result.q).all()) and bool(result.reachable.all())


@good("ik-out-of-reach-flagged-in-limits")
def _(c):
    result = c.robot.inverse_kinematics(_P * 10, _Q)
    assert not bool(result.reachable.any()) and bool(c.robot.within_limits(result.q).all())
    _finite(result.q)


# --- online loop -----------------------------------------------------------------------------
class _Span:
    time_range = (0.0, 2.0)


def _loop(c, **kwargs):
    from torchpwlfd.online import OnlineAdaptationLoop

    primitive = kwargs.pop("primitive", _Span())
    args = dict(via_times=[0.6, 1.4])
    args.update(kwargs)
    return OnlineAdaptationLoop(primitive, c.robot, **args)


@dataclass
class _Obs:
    position: Any
    quaternion: Any


bad("loop-period-zero", VE, "control_period must be a positive number", lambda c: _loop(c, control_period=0))
bad("loop-period-nan", VE, "control_period must be a positive number", lambda c: _loop(c, control_period=NAN))
bad("loop-horizon-zero", VE, "horizon_points must be a positive int", lambda c: _loop(c, horizon_points=0))
bad("loop-ik-iterations-bool", VE, "ik_iterations must be a positive int", lambda c: _loop(c, ik_iterations=True))
bad("loop-confirm-ticks-zero", VE, "confirm_ticks must be a positive int or None", lambda c: _loop(c, confirm_ticks=0))
bad("loop-via-times-nan", VE, "via_times contains NaN", lambda c: _loop(c, via_times=[NAN]))
bad("loop-via-times-outside", VE, "via_times .* must lie in the time range", lambda c: _loop(c, via_times=[0.5, 5.0]))
bad("loop-via-times-duplicate", VE, "via_times must be distinct", lambda c: _loop(c, via_times=[0.5, 0.5]))
bad("loop-time-range-reversed", VE, "time_range must be increasing", lambda c: _loop(c, time_range=(1.0, 0.0)))
bad("loop-damping-negative", VE, "damping must be a finite non-negative", lambda c: _loop(c, damping=-1.0))
bad("loop-lm-damping-nan", VE, "lm_damping must be a finite non-negative", lambda c: _loop(c, lm_damping=NAN))
bad("loop-tolerance-zero", VE, "position_tolerance must be a positive number", lambda c: _loop(c, position_tolerance=0.0))
bad("loop-no-via-times", VE, "via_times must be given when no mapper is", lambda c: _loop(c, via_times=None))
bad("loop-step-t-nan", VE, "t must be a finite time", lambda c: _loop(c, primitive=c.pose_model).step(NAN))
bad("loop-step-wrong-M", VE, r"via_points must hold position \(M, 3\)",
    lambda c: _loop(c, primitive=c.pose_model).step(0.0, _Obs(torch.zeros(1, 3), torch.tensor([[0.0, 0, 0, 1]]))))
bad("loop-step-inf-observation", VE, "via_points.position contains Inf",
    lambda c: _loop(c, primitive=c.pose_model).step(0.0, _Obs(torch.full((2, 3), INF), torch.tensor([[0.0, 0, 0, 1]] * 2))))
bad("loop-step-current-pose-nonunit", VE, r"current_pose\[1\] must be a unit quaternion",
    lambda c: _loop(c, primitive=c.pose_model).step(0.0, current_pose=(torch.zeros(3), torch.ones(4))))
bad("loop-step-current-pose-type", TE, "current_pose must be a",
    lambda c: _loop(c, primitive=c.pose_model).step(0.0, current_pose=torch.zeros(7)))
bad("loop-step-current-joints-shape", VE, "current_joints must have last dimension 7",
    lambda c: _loop(c, primitive=c.pose_model).step(0.0, current_joints=torch.zeros(6)))
bad("loop-step-image-without-detector", VE, "image needs the loop's detector",
    lambda c: _loop(c, primitive=c.pose_model).step(0.0, image=np.zeros((4, 4), np.uint8)))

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

# --- perception and simulation -----------------------------------------------------------------
_K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
bad("markers-float-image", VT, "image", lambda c: tp.perception.detect_markers(np.zeros((48, 64), np.float64) + 0.5, _K, None, 0.05))
bad("markers-image-shape", VE, "image", lambda c: tp.perception.detect_markers(np.zeros((4, 4, 2), np.uint8), _K, None, 0.05))
bad("markers-camera-matrix", VE, "camera_matrix", lambda c: tp.perception.detect_markers(np.zeros((48, 64), np.uint8), _K[:2], None, 0.05))
bad("markers-length-negative", VE, "marker_length", lambda c: tp.perception.detect_markers(np.zeros((48, 64), np.uint8), _K, None, -0.05))
bad("markers-dictionary", VE, "dictionary", lambda c: tp.perception.detect_markers(np.zeros((48, 64), np.uint8), _K, None, 0.05, "DICT_NOPE"))
bad("mapper-negative-id", VE, "marker_ids must be non-negative",
    lambda c: tp.perception.MarkerViaPointMapper([-1], [0.5], (torch.zeros(3), torch.tensor([0.0, 0, 0, 1]))))
bad("mapper-t-length", VE, "t has 2 via times but marker_ids has 1",
    lambda c: tp.perception.MarkerViaPointMapper([1], [0.5, 0.7], (torch.zeros(3), torch.tensor([0.0, 0, 0, 1]))))
bad("mapper-camera-pose-nonrigid", VE, "camera_pose", lambda c: tp.perception.MarkerViaPointMapper([1], [0.5], torch.ones(4, 4)))
bad("sim-q-nan", VE, "q", lambda c: tp.sim.check_in_pybullet(c.robot, torch.full((5, 7), NAN)))
bad("sim-q-shape", VE, "q", lambda c: tp.sim.check_in_pybullet(c.robot, torch.zeros(5, 6)))
bad("sim-single-sample", VE, "q", lambda c: tp.sim.check_in_pybullet(c.robot, torch.zeros(1, 7)))


def _case_params():
    return [pytest.param(case, id=case.id) for case in CASES]


@pytest.fixture(scope="module")
def tmp_dir(ctx, tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("hardening")
    ctx._tmp = path
    return path


@pytest.mark.parametrize("case", _case_params())
def test_bad_input(ctx, tmp_dir, case: Case):
    if case.id.startswith(("markers-", "mapper-")):
        pytest.importorskip("cv2")
    if case.id.startswith("sim-"):
        pytest.importorskip("pybullet")
    if case.raises is None:
        case.fn(ctx)
    else:
        with pytest.raises(case.raises) as info:
            case.fn(ctx)
        assert re.search(case.match, str(info.value)), f"message does not name the argument: {info.value!r}"
    ctx.assert_unchanged()


def test_battery_ids_are_unique():
    ids = [case.id for case in CASES]
    assert len(ids) == len(set(ids)), sorted({i for i in ids if ids.count(i) > 1})


@pytest.mark.parametrize("n_cases", [len(CASES)], ids=[f"{len(CASES)}_cases"])
def test_battery_size(n_cases):
    n_good = sum(case.raises is None for case in CASES)
    warnings.warn(f"hardening battery: {n_cases} bad-input cases ({n_cases - n_good} errors, {n_good} documented results)", UserWarning)
    assert n_cases >= 250 and n_good >= 30


# ------------------------------------------------------------------ malicious files
class _Payload:
    """Unpickling this would run ``Path(path).write_text("pwned")``."""

    def __init__(self, path: str):
        self.path = path

    def __reduce__(self):
        return (Path.write_text, (Path(self.path), "pwned"))


@pytest.mark.parametrize("loader", ["gp", "pose"])
def test_loading_a_malicious_file_raises_and_runs_nothing(ctx, tmp_path, loader):
    marker = tmp_path / "pwned.txt"
    state = dict(ctx.model.state_dict() if loader == "gp" else ctx.pose_model.state_dict())
    state["payload"] = _Payload(str(marker))
    path = tmp_path / "model.pt"
    torch.save(state, path)
    assert not marker.exists()
    cls = tp.GPMovementPrimitive if loader == "gp" else tp.PoseMovementPrimitive
    with pytest.raises(pickle.UnpicklingError, match="Weights only load failed"):
        cls.load(path)
    assert not marker.exists()
    # the payload is real: an unrestricted load would have run it
    torch.load(path, weights_only=False)
    assert marker.read_text() == "pwned"


# ------------------------------------------------------------------ caller tensors are never mutated
MUTATION_CASES: list[tuple[str, Callable]] = []


def mutation(id: str):
    def register(fn):
        MUTATION_CASES.append((id, fn))
        return fn

    return register


@mutation("Demonstration")
def _(c, x):
    tp.Demonstration(x(c.t), x(c.y))


@mutation("PoseDemonstration")
def _(c, x):
    q = c.quaternion.clone()
    q[5:9] *= -1  # sign flips, made continuous on a copy
    tp.PoseDemonstration(x(c.pose_t), x(c.position), x(q))


@mutation("ViaPoints")
def _(c, x):
    tp.ViaPoints(t=x(torch.tensor([0.3, 0.6], dtype=F64)), y=x(torch.ones(2, 2, dtype=F64)),
                 direction=x(torch.tensor([[3.0, 4.0], [NAN, NAN]], dtype=F64)), speed=x(torch.ones(2, dtype=F64)),
                 noise=x(torch.zeros(2, 2, dtype=F64)))


@mutation("PoseViaPoints")
def _(c, x):
    tv, p, q = c.pose_vias()
    tp.PoseViaPoints(t=x(tv), position=x(p), quaternion=x(q * (1 + 1e-4)), direction=x(torch.ones(2, 3, dtype=F64)),
                     speed=x(torch.ones(2, dtype=F64)), position_noise=x(torch.zeros(2, 3, dtype=F64)),
                     orientation_noise=x(torch.zeros(2, dtype=F64)))


@mutation("GPMovementPrimitive.fit")
def _(c, x):
    demo = tp.Demonstration(c.t, c.y)
    t, y = x(demo.t), x(demo.y)
    object.__setattr__(demo, "t", t)
    object.__setattr__(demo, "y", y)
    vias = tp.ViaPoints(t=[0.5], y=[[0.0, NAN]])
    object.__setattr__(vias, "y", x(vias.y))
    tp.GPMovementPrimitive(kernel="rbf", optimizer_iterations=2, noise_floor=x(torch.full((2,), 0.01, dtype=F64))).fit(
        [demo, tp.Demonstration(c.t, c.y + 0.01)], via_points=vias)


@mutation("predict")
def _(c, x):
    c.model.predict(x(c.grid))
    c.model.predict_derivative(x(c.grid), 2)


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


@mutation("data")
def _(c, x):
    tp.data.resample(c.demo, x(torch.linspace(0.1, 0.9, 7, dtype=F64)))
    tp.data.resample_pose(c.pose_demo, x(torch.linspace(0.1, 1.9, 7, dtype=F64)))
    tp.data.align([c.demo, tp.Demonstration(c.t, c.y * 1.1)])
    tp.noise.envelope(x(torch.stack([c.y, c.y + 0.1, c.y - 0.1])))


@mutation("metrics")
def _(c, x):
    path = x(c.y)
    tp.metrics.arc_length(path)
    tp.metrics.resample_by_arc_length(path, 10)
    tp.metrics.start_cos(path, x(torch.tensor([1.0, 0.0], dtype=F64)))
    tp.metrics.end_dist(path, x(c.y[0]), x(c.y[-1]))
    tp.metrics.trajectory_extent(path)


@mutation("orientation")
def _(c, x):
    from torchpwlfd import orientation as o

    q = x(c.quaternion)
    o.make_sign_continuous(x(c.quaternion * torch.tensor([1.0, -1.0] * 20 + [1.0], dtype=F64).unsqueeze(-1)))
    o.quaternion_log(q)
    o.relative_rotation_vector(q, x(c.quaternion.flip(0)))
    o.compose_rotation_vector(q, x(torch.full((41, 3), 0.1, dtype=F64)))
    o.geodesic_distance(q, x(c.quaternion.flip(0)))
    o.quaternion_to_matrix(q)


@mutation("kernels")
def _(c, x):
    kernel = c.model.kernel_
    kernel(x(c.grid), x(c.grid[:5]), x(torch.tensor([0, 1, 2] * 12 + [0])), 1)


@mutation("robot")
def _(c, x):
    q = x(torch.full((3, 7), 0.3, dtype=F64))
    c.robot.forward_kinematics(q)
    c.robot.jacobian(q)
    c.robot.clamp(x(torch.full((3, 7), 9.0, dtype=F64)))
    c.robot.within_limits(q)
    position, quaternion = c.robot.forward_kinematics(torch.full((4, 7), 0.3, dtype=F64))
    c.robot.inverse_kinematics(x(position), x(quaternion), q0=x(torch.full((7,), 0.25, dtype=F64)),
                               times=x(torch.linspace(0, 1, 4, dtype=F64)))


@mutation("online")
def _(c, x):
    from torchpwlfd.online import interpolate_joints

    loop = _loop(c, primitive=c.pose_model, via_times=x(torch.tensor([0.6, 1.4], dtype=F64)))
    tv, p, q = c.pose_vias()
    p, q = x(p), x(q)
    first = loop.step(0.0, _Obs(p, q))
    pose = tuple(x(v) for v in c.robot.forward_kinematics(first.q_next))
    loop.step(1 / 30, _Obs(p, q), current_pose=pose, current_joints=x(first.q_next.clone()))
    interpolate_joints(x(first.horizon_t.clone()), x(first.horizon_q.clone()), x(torch.tensor([0.01, 0.02], dtype=F64)))


@mutation("perception")
def _(c, x):
    pytest.importorskip("cv2")
    from torchpwlfd.perception.synthetic import camera_matrix_from_fov, render_markers

    k = camera_matrix_from_fov((320, 240), math.radians(60))
    pose = (torch.tensor([[0.0, 0.0, 0.5]], dtype=F64), torch.tensor([[1.0, 0.0, 0.0, 0.0]], dtype=F64))
    image = render_markers(pose, k, (320, 240), 0.08, [3])
    image = torch.as_tensor(np.ascontiguousarray(image))
    observations = tp.perception.detect_markers(x(image), x(k), None, 0.08)
    assert [o.id for o in observations] == [3]
    mapper = tp.perception.MarkerViaPointMapper([3], x(torch.tensor([0.5], dtype=F64)),
                                               (x(torch.zeros(3, dtype=F64)), x(torch.tensor([0.0, 0, 0, 1], dtype=F64))))
    mapper([(3, x(observations[0].position.clone()), x(observations[0].quaternion.clone()))])


@mutation("simulation")
def _(c, x):
    pytest.importorskip("pybullet")
    q = torch.linspace(0, 0.2, 5, dtype=F64).unsqueeze(-1).expand(5, 7).clone()
    position, quaternion = c.robot.forward_kinematics(q)
    tp.sim.check_in_pybullet(c.robot, x(q), x(position), x(quaternion), times=x(torch.linspace(0, 0.2, 5, dtype=F64)))


@pytest.mark.parametrize("name,call", MUTATION_CASES, ids=[name for name, _ in MUTATION_CASES])
def test_caller_tensors_are_never_mutated(ctx, name, call):
    given: list[tuple[torch.Tensor, torch.Tensor, int]] = []

    def x(tensor: torch.Tensor) -> torch.Tensor:
        """Hand ``tensor`` to the library, remembering its values and its version counter."""
        given.append((tensor, tensor.detach().clone(), tensor._version))
        return tensor

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        call(ctx, x)
    assert given, "the case passed no tensor"
    for i, (tensor, before, version) in enumerate(given):
        assert tensor._version == version, f"argument {i} was written in place"
        assert torch.equal(tensor, before) or (torch.isnan(before).any() and torch.equal(tensor.nan_to_num(7.0), before.nan_to_num(7.0)))
    ctx.assert_unchanged()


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
