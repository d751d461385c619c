"""Model files: compact (what defines the model, the factor recomputed on load), equal after
loading, safe (no code unpickled), and old formats either load or name their version."""

from __future__ import annotations

import io
import warnings

import pytest
import torch

import torchpwlfd as tp
from conftest import learned_mean_tol

F64 = torch.float64


def _saved(model) -> bytes:
    buffer = io.BytesIO()
    model.save(buffer)
    return buffer.getvalue()


@pytest.fixture(scope="module")
def pose_model(shared_data):
    pose = tp.data.load_pose_csv(shared_data / "iiwa" / "obstacle_1.csv")  # 1338 samples, the largest file
    return tp.PoseMovementPrimitive().fit(pose)


def test_the_pose_model_file_is_small_and_loads_equal(pose_model):
    raw = _saved(pose_model)
    assert len(raw) <= 1_000_000, f"{len(raw) / 1e6:.2f} MB"  # format 1 stored the 6 x N x N factor: 86 MB
    loaded = tp.PoseMovementPrimitive.load(io.BytesIO(raw))
    lo, hi = pose_model.time_range
    t = torch.linspace(lo, hi, 700, dtype=F64)
    pos, quat = pose_model.predict(t)
    pos2, quat2 = loaded.predict(t)
    # the mean is k(t, X) alpha with X, alpha and the hyperparameters restored bit for bit (the
    # recomputed factor does not enter it): the same operations on the same data, in one process
    assert torch.equal(pos2, pos) and torch.equal(quat2, quat)  # same ops, same data (above)


def test_lasa_model_loads_equal_and_adapts_equal():
    demos = tp.data.load_lasa("Sshape", n_demos=7)
    model = tp.GPMovementPrimitive().fit(demos)
    raw = _saved(model)
    assert len(raw) <= 1_000_000
    loaded = tp.GPMovementPrimitive.load(io.BytesIO(raw))
    lo, hi = model.time_range
    t = torch.linspace(lo, hi, 500, dtype=F64)
    # the saved weights, a recomputed factor: the mean is the same product k(t, X) alpha of the same
    # restored tensors, and the adaptation (learned correction kernel) solves the same via Gram
    # against residuals from that mean: the same operations on the same data, in one process
    assert torch.equal(loaded.predict(t)[0], model.predict(t)[0])  # same ops, same data (above)
    vias = tp.ViaPoints(t=torch.tensor([lo, hi], dtype=F64), y=torch.tensor([[0.0, 0.0], [5.0, -5.0]], dtype=F64))
    assert torch.equal(loaded.adapt(vias)(t), model.adapt(vias)(t))  # same ops, same data (above)


def test_format_1_files_still_load():
    t = torch.linspace(0, 2, 80, dtype=F64)
    model = tp.GPMovementPrimitive(kernel="rbf").fit(tp.Demonstration(t, torch.sin(3 * t)[:, None]))
    state = dict(model.state_dict())
    state["chol"], state["alpha"] = model.chol.clone(), model.alpha.clone()  # what format 1 also stored
    state["_extra_state"] = {**state["_extra_state"], "version": 1}
    state["_extra_state"].pop("library_version")
    old = tp.GPMovementPrimitive()
    old.load_state_dict(state)
    torch.testing.assert_close(old.predict(t)[0], model.predict(t)[0], rtol=0, atol=learned_mean_tol(model, t))


def test_a_newer_format_names_the_version_that_saved_it():
    t = torch.linspace(0, 2, 40, dtype=F64)
    model = tp.GPMovementPrimitive(kernel="rbf").fit(tp.Demonstration(t, torch.sin(3 * t)[:, None]))
    state = dict(model.state_dict())
    state["_extra_state"] = {**state["_extra_state"], "version": 7, "library_version": "4.2.0"}
    fresh = tp.GPMovementPrimitive()
    with pytest.raises(ValueError, match=r"version 7 \(saved by torchpwlfd 4\.2\.0\).*reads versions 1, 2"):
        fresh.load_state_dict(state)
    assert not fresh.is_fitted  # nothing changed


def test_implausible_via_poses_warn_with_the_likely_mistake():
    from torchpwlfd import sim

    model = tp.PoseMovementPrimitive().fit(tp.data.load_pose_csv(sim.DEFAULT_DEMONSTRATION_CSV))
    lo, hi = model.time_range
    t_via = torch.tensor([lo + 0.5, hi - 0.5], dtype=F64)
    pos, quat = model.predict(t_via)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        model.adapt(tp.PoseViaPoints(t=t_via, position=pos + 0.05, quaternion=quat))  # plausible: silent
    with pytest.warns(UserWarning, match="metres, not millimetres"):
        model.adapt(tp.PoseViaPoints(t=t_via, position=pos * 1000, quaternion=quat))
    with pytest.warns(UserWarning, match="xyzw order"):
        model.adapt(tp.PoseViaPoints(t=t_via, position=pos, quaternion=quat[:, [3, 0, 1, 2]]))
