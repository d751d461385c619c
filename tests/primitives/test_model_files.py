"""Model files: compact (what defines the model, the factor recomputed on load), equal after
loading, safe (no code unpickled), and old formats either load or name their version."""

from __future__ import annotations

import io
import warnings

import pytest
import torch

import torchpwlfd as tp
from conftest import learned_mean_tol, solve_tol

F64 = torch.float64
pytestmark = pytest.mark.usefixtures("one_torch_thread")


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


# --- every primitive saves and loads ---------------------------------------------------------------


@pytest.fixture(scope="module")
def iiwa():
    return tp.robots.IIWA()


@pytest.fixture(scope="module")
def models(iiwa):
    """One fitted model of every primitive type, each with ``kernel="auto"`` so it has a selection."""
    t = torch.linspace(0, 2, 120, dtype=F64)
    gp = tp.GPMovementPrimitive().fit(tp.Demonstration(t, torch.stack([torch.sin(3 * t), t * t], -1)))
    pose = tp.data.load_pose_csv(tp.sim.DEFAULT_DEMONSTRATION_CSV)
    tangent = tp.PoseMovementPrimitive().fit(pose)
    quaternion = tp.PoseMovementPrimitive(orientation="quaternion").fit(pose)
    joint = tp.JointMovementPrimitive(iiwa).fit(tp.data.load_joint_csv(tp.sim.DEFAULT_JOINT_DEMONSTRATION_CSV))
    return {"gp": gp, "pose": tangent, "pose-quaternion": quaternion, "joint": joint}


def _load(kind, raw, arm):
    if kind == "gp":
        return tp.GPMovementPrimitive.load(io.BytesIO(raw))
    if kind.startswith("pose"):
        return tp.PoseMovementPrimitive.load(io.BytesIO(raw))
    return tp.JointMovementPrimitive.load(io.BytesIO(raw), arm)


def _variance_bound(gp, t):
    """The variance comes from the factor, recomputed on load: the same matrix factored again
    agrees to a backward-stable solve's bound, ``2 x 4 n eps cond(K + R)`` of the prior variance
    (conftest.solve_tol)."""
    gram = gp.kernel_(gp.train_t, gp.train_t) + torch.diag_embed(gp.train_noise)
    eigenvalues = torch.linalg.eigvalsh(gram)  # symmetric positive definite: cond_2 = max / min eigenvalue
    cond = eigenvalues[..., -1] / eigenvalues[..., 0]
    scale = (gp.kernel_.diag(t) * gp.y_scale[:, None] ** 2).max()
    return solve_tol(cond, scale, n=gp.train_t.shape[0], paths=2)


@pytest.mark.parametrize("kind", ["gp", "pose", "pose-quaternion", "joint"])
def test_every_primitive_round_trips_with_equal_predictions(models, iiwa, kind):
    model = models[kind]
    raw = _saved(model)
    loaded = _load(kind, raw, iiwa)
    assert type(loaded) is type(model)
    lo, hi = model.time_range
    t = torch.linspace(lo, hi, 333, dtype=F64)  # not the training grid: no cached mean on either side
    gp, gp2 = (model, loaded) if kind == "gp" else (model.gp, loaded.gp)
    (mean, var), (mean2, var2) = gp.predict(t), gp2.predict(t)
    assert torch.equal(mean2, mean)  # the saved weights and hyperparameters: the same operations on the same data
    assert float((var2 - var).abs().max()) <= _variance_bound(gp, t)
    if kind.startswith("pose"):
        assert loaded.orientation == model.orientation
        for a, b in zip(loaded.predict(t), model.predict(t)):
            assert torch.equal(a, b)  # decoded from the equal means above: the same operations
        assert torch.equal(loaded.q_ref, model.q_ref) and torch.equal(loaded.position_speed_, model.position_speed_)  # stored tensors read back: no arithmetic
    if kind == "joint":
        assert loaded.arm is iiwa
        t_v = t[[100, 250]]
        vias = tp.ViaPoints(t=t_v, y=model.predict(t_v)[0] + 0.05)
        assert torch.equal(loaded.adapt(vias)(t), model.adapt(vias)(t))  # equal mean and kernel: the same operations
    # the loaded model saves the same file content again
    again = torch.load(io.BytesIO(_saved(loaded)), weights_only=True)
    first = torch.load(io.BytesIO(raw), weights_only=True)
    assert set(again) == set(first)
    for key, value in first.items():
        if isinstance(value, torch.Tensor):
            assert torch.equal(again[key], value), key  # cloned on load: the same numbers


@pytest.mark.parametrize("kind", ["gp", "pose", "joint"])
def test_the_kernel_selection_survives_save_and_load(models, iiwa, kind):
    model = models[kind]
    loaded = _load(kind, _saved(model), iiwa)
    gp, gp2 = (model, loaded) if kind == "gp" else (model.gp, loaded.gp)
    assert gp.selection_ is not None
    assert gp2.selection_.summary() == gp.selection_.summary()
    assert gp2.selection_.chosen == gp.selection_.chosen == gp2.kernel_.spec
    assert gp2.selection_summary_ == gp.selection_summary_
    for name, value in gp.selection_.best_hyperparameters.items():
        assert torch.equal(gp2.selection_.best_hyperparameters[name], value)  # stored, not recomputed


def test_a_file_without_the_selection_record_loads_without_a_selection(models):
    model = models["gp"]
    state = dict(model.state_dict())
    state["_extra_state"] = {k: v for k, v in state["_extra_state"].items() if k != "selection_record"}
    buffer = io.BytesIO()
    torch.save(state, buffer)  # a format-2 file as written before the record was kept
    loaded = tp.GPMovementPrimitive.load(io.BytesIO(buffer.getvalue()))
    assert loaded.selection_ is None and loaded.selection_summary_ == model.selection_summary_
    assert torch.equal(loaded.predict(model.train_t[:50])[0], model.predict(model.train_t[:50])[0])  # same weights


def test_a_damaged_selection_record_is_refused_before_any_change(models):
    model = models["gp"]
    state = dict(model.state_dict())
    record = dict(state["_extra_state"]["selection_record"], chosen="cubic")
    state["_extra_state"] = dict(state["_extra_state"], selection_record=record)
    fresh = tp.GPMovementPrimitive()
    with pytest.raises(ValueError, match="selection record: chosen 'cubic'"):
        fresh.load_state_dict(state)
    assert not fresh.is_fitted


_LOADERS = {"gp": "tp.GPMovementPrimitive.load(path)", "pose": "tp.PoseMovementPrimitive.load(path)",
            "joint": "tp.JointMovementPrimitive.load(path, arm)"}
_CLASSES = {"gp": "GPMovementPrimitive", "pose": "PoseMovementPrimitive", "joint": "JointMovementPrimitive"}


@pytest.mark.parametrize("held, asked", [(h, a) for h in _CLASSES for a in _CLASSES if h != a])
def test_a_file_of_another_class_names_the_class_and_the_call(models, iiwa, held, asked):
    raw = _saved(models[held])
    message = f"not from a {_CLASSES[asked]}: it holds a {_CLASSES[held]}; load it with {_LOADERS[held]}"
    with pytest.raises(ValueError, match="^the file is " + message.replace("(", r"\(").replace(")", r"\)").replace(".", r"\.")):
        _load(asked, raw, iiwa)


def test_a_file_without_a_model_is_refused(iiwa):
    buffer = io.BytesIO()
    torch.save({"weights": torch.zeros(3)}, buffer)
    for kind in _CLASSES:
        with pytest.raises(ValueError, match="holds no torchpwlfd model"):
            _load(kind, buffer.getvalue(), iiwa)


def test_a_joint_file_refuses_another_arm_naming_both(models):
    raw = _saved(models["joint"])
    with pytest.raises(ValueError, match=r"lbr_iiwa_joint_1.*panda_joint1"):
        tp.JointMovementPrimitive.load(io.BytesIO(raw), tp.robots.panda())
    narrower = tp.robots.IIWA()
    narrower.joint_upper = narrower.joint_upper.clone()
    narrower.joint_upper[3] -= 0.1  # the same joint names, another limit
    upper = float(models["joint"].arm.joint_upper[3])
    with pytest.raises(ValueError, match=rf"arm does not match the file: .*{upper:.6g}\].*{upper - 0.1:.6g}\]"):
        tp.JointMovementPrimitive.load(io.BytesIO(raw), narrower)
    with pytest.raises(TypeError, match="arm must be a robot arm"):
        tp.JointMovementPrimitive.load(io.BytesIO(raw), "iiwa")
    # the same arm model built again (not the same object) loads
    assert tp.JointMovementPrimitive.load(io.BytesIO(raw), tp.robots.IIWA()).is_fitted


def test_a_joint_file_of_a_newer_format_names_its_version(models, iiwa):
    state = torch.load(io.BytesIO(_saved(models["joint"])), weights_only=True)
    state["_extra_state"] = dict(state["_extra_state"], version=5, library_version="9.0.0")
    buffer = io.BytesIO()
    torch.save(state, buffer)
    with pytest.raises(ValueError, match=r"format 5 \(saved by torchpwlfd 9\.0\.0\).*reads format 1"):
        tp.JointMovementPrimitive.load(io.BytesIO(buffer.getvalue()), iiwa)


def test_unfitted_models_do_not_save(iiwa):
    for model in (tp.GPMovementPrimitive(), tp.PoseMovementPrimitive(), tp.JointMovementPrimitive(iiwa)):
        with pytest.raises(ValueError, match="not fitted yet"):
            model.save(io.BytesIO())


def test_the_shipped_joint_demonstration_is_the_shipped_pose_recording(iiwa):
    """The joint asset's forward kinematics (tested against the URDF's text elsewhere) is every
    second pose of the tool-pose asset, to the tolerances it was solved to (1e-6 m, 1e-5 rad)."""
    joint = tp.data.load_joint_csv(tp.sim.DEFAULT_JOINT_DEMONSTRATION_CSV)
    pose = tp.data.load_pose_csv(tp.sim.DEFAULT_DEMONSTRATION_CSV)
    assert joint.names == tuple(iiwa.joint_names) and joint.y.shape == (253, 7)
    assert torch.equal(joint.t, pose.t[::2])  # written with repr: read back exactly
    position, quaternion = iiwa.forward_kinematics(joint.y)
    assert float((position - pose.position[::2]).norm(dim=-1).max()) <= 1e-6
    assert float(tp.orientation.geodesic_distance(quaternion, pose.quaternion[::2]).max()) <= 1e-5
    assert bool(((joint.y >= iiwa.joint_lower) & (joint.y <= iiwa.joint_upper)).all())
