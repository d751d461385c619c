"""Bad input to GPMovementPrimitive: construction, fit, use before fit, predict, state dicts
and model files (a malicious file runs nothing)."""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

import pytest
import torch

import torchpwlfd as tp

from conftest import learned_mean_tol

from .battery import bad, bad_input_test, F64, _finite, good, INF, mutation, mutation_test, NAN, _NOT_FITTED, TE, VE, _with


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

bad("unfitted-predict", VE, _NOT_FITTED, lambda c: tp.GPMovementPrimitive().predict(c.t))
bad("unfitted-predict-derivative", VE, _NOT_FITTED, lambda c: tp.GPMovementPrimitive().predict_derivative(c.t))
bad("unfitted-adapt", VE, _NOT_FITTED, lambda c: tp.GPMovementPrimitive().adapt(c.vias()))
bad("unfitted-adapter", VE, _NOT_FITTED, lambda c: tp.GPMovementPrimitive().adapter([0.5], c.t))
bad("unfitted-save", VE, _NOT_FITTED, lambda c: tp.GPMovementPrimitive().save("unused.pt"))
bad("unfitted-n-dims", VE, _NOT_FITTED, lambda c: tp.GPMovementPrimitive().n_dims)
bad("unfitted-time-range", VE, _NOT_FITTED, lambda c: tp.GPMovementPrimitive().time_range)
bad("unfitted-gpytorch-model", VE, _NOT_FITTED, lambda c: tp.GPMovementPrimitive().gpytorch_model())

# --- predict -------------------------------------------------------------------------------
bad("predict-nan-t", VE, "t contains NaN", lambda c: c.model.predict(_with(c.grid, 2, NAN)))
bad("predict-inf-t", VE, "t contains NaN or Inf", lambda c: c.model.predict(_with(c.grid, 2, INF)))
bad("predict-2d-t", VE, r"t must be 1-D \(T,\)", lambda c: c.model.predict(c.grid[:36].reshape(6, 6)))
bad("predict-meta-t", VE, "t is on the 'meta' device", lambda c: c.model.predict(c.grid.to("meta")))
bad("predict-string-t", TE, "t must be a real numeric array", lambda c: c.model.predict(["a"]))
bad("predict-complex-t", TE, "t must be real", lambda c: c.model.predict(c.grid.to(torch.complex128)))
bad("predict-derivative-order-3", VE, "order must be 0, 1 or 2", lambda c: c.model.predict_derivative(c.grid, 3))

@good("predict-int-t-equals-float")
def _(c):
    mean, var = c.model.predict(torch.tensor([0, 1]))
    ref_mean, ref_var = c.model.predict(torch.tensor([0.0, 1.0], dtype=F64))
    assert mean.dtype == F64 and torch.equal(mean, ref_mean) and torch.equal(var, ref_var)  # ints convert exactly: same ops on the same values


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
    assert torch.equal(c.model.predict(wide)[0], c.model.predict(c.grid)[0])  # same values; t broadcasts along X (the inner loop) in both: same ops
    one = torch.tensor(0.4, dtype=F64).expand(5)
    assert torch.equal(c.model.predict(one)[0], c.model.predict(torch.full((5,), 0.4, dtype=F64))[0])  # as above: same ops, same values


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
    assert model.n_dims == 1 and torch.equal(model.predict(c.grid)[0], other.predict(c.grid)[0])  # the whole state loaded: same ops, same data


def _saved(tmp: Path, obj: Any, name: str) -> Path:
    path = tmp / name
    torch.save(obj, path)
    return path


bad("load-gp-file-of-a-list", VE, "not from a GPMovementPrimitive",
    lambda c: tp.GPMovementPrimitive.load(_saved(c._tmp, [1, 2, 3], "list.pt")))
bad("load-pose-file-of-a-list", VE, "not from a PoseMovementPrimitive: it holds no torchpwlfd model",
    lambda c: tp.PoseMovementPrimitive.load(_saved(c._tmp, [1, 2, 3], "list.pt")))
bad("load-gp-from-pose-file", VE, "not from a GPMovementPrimitive",
    lambda c: tp.GPMovementPrimitive.load(_saved(c._tmp, c.pose_model.state_dict(), "pose.pt")))
bad("load-pose-from-gp-file", VE, "not from a PoseMovementPrimitive: it holds a GPMovementPrimitive",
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
    assert torch.equal(model.predict(c.grid)[0], c.model.predict(c.grid)[0])  # restored bit for bit; the mean is k(t, X) alpha: same ops, same data
    for a, b in zip(pose.predict(c.pose_grid), c.pose_model.predict(c.pose_grid)):
        assert torch.equal(a, b)  # as above: same ops, same data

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


test_bad_input = bad_input_test(__name__)
test_caller_tensors_are_never_mutated = mutation_test(__name__)
