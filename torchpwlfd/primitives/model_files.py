"""Model files: what ``save`` writes and ``load`` reads, for every primitive.

A model file is a ``torch.save`` of a flat dictionary of tensors and plain data (no code:
``load`` always reads it with ``weights_only=True``), with an ``"_extra_state"`` entry naming the
class that wrote it and a format version:

- :class:`~torchpwlfd.GPMovementPrimitive` (format 2): what defines the model (training inputs,
  standardised targets and noise, standardisation, per-sample noise, time range, mean speed,
  the kernel's hyperparameters and spec, the fitting options, the selection summary and, since
  the kernel-selection record was added, the ABC selection's numbers) and the `(D, N)` posterior
  weights. The `N x N` Cholesky factor is recomputed on load; format 1 also stored it (86 MB for
  a 1338-sample pose model) and still loads. The weights are kept so the loaded mean is the
  saved one to the last digit: a factor recomputed on other memory (or another CPU) differs by
  ~eps x cond, and the mean by 1e-12 of its size.
- :class:`~torchpwlfd.PoseMovementPrimitive`: its GP's entries under ``gp.``, the reference
  orientation ``q_ref``, the position speed and the orientation variant.
- :class:`~torchpwlfd.JointMovementPrimitive` (format 1): its GP's entries under ``gp.`` and the
  arm it was learned on (joint names and limits); loading takes the arm and refuses one whose
  joints differ.

Every check runs before the model is changed, so a refused file leaves the target as it was.
A file of another class is refused with the class it holds and the call that loads it.
"""

from __future__ import annotations

import math
from typing import Any

import torch

from torchpwlfd._version import __version__
from torchpwlfd.kernels import KernelSelection, TimeKernel
from torchpwlfd.pathwise.solve import cholesky

__all__ = ["GPModelFile", "factorize", "read", "write", "gp_extra_state", "load_gp_state", "load_pose_state", "joint_state",
           "load_joint"]

GP_VERSION = 2
GP_READABLE_VERSIONS = (1, 2)
JOINT_VERSION = 1
# the GP's buffers a file holds, and the one recomputed on load (format 1 also held it)
GP_PERSISTENT = ("train_t", "train_y", "train_noise", "alpha", "y_offset", "y_scale", "noise_", "demo_t",
                 "mean_speed_", "t_range_")
GP_DERIVED = ("chol",)
_KERNEL_KEYS = ("kernel_.outputscale", "kernel_.lengthscale", "kernel_.linear_variance", "kernel_.center")
_CONFIG_KEYS = ("kernel", "candidates", "via_noise", "envelope_k", "envelope", "align", "max_hyperparameter_points",
                "optimizer_iterations", "seed")
_LOAD_CALLS = {"GPMovementPrimitive": "tp.GPMovementPrimitive.load(path)",
               "PoseMovementPrimitive": "tp.PoseMovementPrimitive.load(path)",
               "JointMovementPrimitive": "tp.JointMovementPrimitive.load(path, arm)"}


def factorize(kernel: TimeKernel, t: torch.Tensor, y: torch.Tensor, noise: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The exact posterior's factor ``chol(K_XX + R)`` `(D, N, N)` and weights ``(K_XX + R)^-1 y``
    `(D, N)`: one computation for ``fit`` and for loading (which keeps the saved weights)."""
    chol = cholesky(kernel(t, t) + torch.diag_embed(noise))
    return chol, torch.cholesky_solve(y.unsqueeze(-1), chol).squeeze(-1)


# --- files -------------------------------------------------------------------------------------


def write(state: dict[str, Any], path: Any) -> None:
    """``torch.save`` of a model's file dictionary to a path or a writable binary buffer."""
    torch.save(state, path)


def _check_map_location(map_location: Any) -> None:
    if isinstance(map_location, str):
        try:
            torch.device(map_location)
        except RuntimeError:
            raise ValueError(f"map_location {map_location!r} is not a device such as 'cpu' or 'cuda:0'") from None


def read(path: Any, map_location: Any, expected: str) -> dict[str, Any]:
    """The file dictionary at ``path`` (``weights_only=True``: no code is unpickled), checked to
    hold an ``expected`` model (a class name).

    Raises:
        ValueError: ``map_location`` is not a device; the file holds another class (named, with
            the call that loads it) or no torchpwlfd model.
    """
    _check_map_location(map_location)
    state = torch.load(path, map_location=map_location, weights_only=True)
    extra = state.get("_extra_state") if isinstance(state, dict) else None
    held = extra.get("class") if isinstance(extra, dict) else None
    if held != expected:
        if held in _LOAD_CALLS:
            raise ValueError(f"the file is not from a {expected}: it holds a {held}; load it with {_LOAD_CALLS[held]}")
        raise ValueError(f"the file is not from a {expected}: it holds no torchpwlfd model (no '_extra_state' "
                         "naming a class); files are written by a primitive's save(path)")
    return state


# --- GPMovementPrimitive ---------------------------------------------------------------------


class GPModelFile:
    """The file side of :class:`~torchpwlfd.GPMovementPrimitive` (a base before ``nn.Module``):
    ``save``, ``load`` and the ``state_dict`` hooks, each one call of this module."""

    def save(self, path: Any) -> None:
        """Save the fitted model to ``path`` (a file name or a binary buffer) with ``torch.save``:
        tensors and plain data only (see :mod:`torchpwlfd.primitives.model_files`)."""
        self._check_fitted()
        write(self.state_dict(), path)

    @classmethod
    def load(cls, path: Any, map_location: Any = None) -> Any:
        """Load a model saved by :meth:`save`; never unpickles code (``weights_only=True``).
        ``selection_`` is the saved one (None for files written before it was kept).

        Raises:
            ValueError: a file of another primitive (named, with the call that loads it), a
                newer format (the version that saved it is named), a damaged state.
        """
        return load_gp(cls, path, map_location)

    def get_extra_state(self) -> dict[str, Any]:
        return gp_extra_state(self)

    def set_extra_state(self, state: Any) -> None:
        pass  # applied in load_state_dict, which must see it before the buffers

    def load_state_dict(self, state_dict: dict[str, Any], strict: bool = True, assign: bool = False):
        """Load a state saved from a fitted :class:`GPMovementPrimitive` (checked before any change)."""
        load_gp_state(self, state_dict, strict)
        return torch.nn.modules.module._IncompatibleKeys([], [])


def _selection_record(selection: KernelSelection | None) -> dict[str, Any] | None:
    """The numbers :meth:`KernelSelection.summary` prints, and the chosen start, as plain data."""
    if selection is None:
        return None
    return {"chosen": selection.chosen, "probabilities": dict(selection.probabilities),
            "best_distance": dict(selection.best_distance), "accepted": dict(selection.accepted),
            "discarded": list(selection.discarded), "tolerance": float(selection.tolerance),
            "best_hyperparameters": {k: v.detach().clone() for k, v in selection.best_hyperparameters.items()}}


def _selection_from_record(record: Any) -> KernelSelection | None:
    """The :class:`KernelSelection` of a saved record (None: none was saved), checked."""
    if record is None:
        return None
    fields = ("chosen", "probabilities", "best_distance", "accepted", "discarded", "tolerance", "best_hyperparameters")
    if not isinstance(record, dict) or set(record) != set(fields):
        raise ValueError(f"state_dict's selection record must hold {list(fields)}, got "
                         f"{sorted(record) if isinstance(record, dict) else type(record).__name__}")
    names = set(record["probabilities"])
    tables = {"best_distance": (float, int), "accepted": (int,), "probabilities": (float, int)}
    for name, types in tables.items():
        table = record[name]
        if not isinstance(table, dict) or set(table) != names or not all(isinstance(v, types) for v in table.values()):
            raise ValueError(f"state_dict's selection record: {name} must map every candidate {sorted(names)} to a number")
    if record["chosen"] not in names or not set(record["discarded"]) <= names:
        raise ValueError(f"state_dict's selection record: chosen {record['chosen']!r} and discarded "
                         f"{record['discarded']!r} must be among the candidates {sorted(names)}")
    hyper = record["best_hyperparameters"]
    if not isinstance(hyper, dict) or not all(isinstance(v, torch.Tensor) for v in hyper.values()):
        raise ValueError("state_dict's selection record: best_hyperparameters must map names to tensors")
    return KernelSelection(record["chosen"], dict(record["probabilities"]), dict(record["best_distance"]),
                           dict(record["accepted"]), list(record["discarded"]), float(record["tolerance"]),
                           {k: v.clone() for k, v in hyper.items()})


def gp_extra_state(model: Any) -> dict[str, Any]:
    """The plain-data part of a :class:`~torchpwlfd.GPMovementPrimitive`'s file."""
    return {
        "version": GP_VERSION,
        "library_version": __version__,
        "class": "GPMovementPrimitive",
        "fitted": model.is_fitted,
        "kernel_spec": model.kernel_.spec if model.kernel_ is not None else None,
        "selection": model.selection_summary_,
        "selection_record": _selection_record(model.selection_),
        "config": {
            "kernel": model.kernel_spec,
            "candidates": list(model.candidates),
            "via_noise": model.via_noise,
            "envelope_k": model.envelope_k,
            "envelope": model.envelope,
            "align": model.align,
            "max_hyperparameter_points": model.max_hyperparameter_points,
            "optimizer_iterations": model.optimizer_iterations,
            "seed": model.seed,
        },
    }


def _check_gp_header(state_dict: Any) -> dict[str, Any]:
    """The ``_extra_state`` of a GP state: from a fitted GPMovementPrimitive, in a readable format."""
    extra = state_dict.get("_extra_state") if isinstance(state_dict, dict) else None
    if not isinstance(extra, dict) or extra.get("class") != "GPMovementPrimitive":
        held = extra.get("class") if isinstance(extra, dict) else None
        hint = f": it holds a {held}; load it with {_LOAD_CALLS[held]}" if held in _LOAD_CALLS else ""
        raise ValueError(f"state_dict is not from a GPMovementPrimitive (missing or foreign '_extra_state'){hint}")
    if extra.get("version") not in GP_READABLE_VERSIONS:
        raise ValueError(
            f"state_dict has version {extra.get('version')} (saved by torchpwlfd {extra.get('library_version', 'unknown')}); "
            f"this torchpwlfd {__version__} reads versions {', '.join(map(str, GP_READABLE_VERSIONS))}: "
            "load it with the version that saved it, or re-fit")
    if not extra.get("fitted"):
        raise ValueError("state_dict is from an unfitted model")
    config = extra.get("config")
    if not isinstance(config, dict) or not set(_CONFIG_KEYS) <= set(config):
        raise ValueError(f"state_dict's '_extra_state' lacks the fitting options {list(_CONFIG_KEYS)}")
    return extra


def _check_gp_tensors(state_dict: dict[str, Any], version: int, strict: bool) -> None:
    """Every tensor a GP state needs: present, of matching shapes, finite, of one dtype; noise positive."""
    expected = {*GP_PERSISTENT, *_KERNEL_KEYS, "_extra_state"}
    missing = expected - set(state_dict)
    unexpected = set(state_dict) - expected - (set(GP_DERIVED) if version == 1 else set())
    if missing or (strict and unexpected):
        raise ValueError(f"state_dict does not match GPMovementPrimitive: missing {sorted(missing)}, unexpected {sorted(unexpected)}")
    n = state_dict["train_t"].shape[0]
    d = state_dict["train_y"].shape[0]
    shapes = {"train_y": (d, n), "train_noise": (d, n), "alpha": (d, n), "y_offset": (d,), "y_scale": (d,),
              "kernel_.outputscale": (d,), "kernel_.lengthscale": (d,)}
    for key, shape in shapes.items():
        if tuple(state_dict[key].shape) != shape:
            raise ValueError(f"state_dict[{key!r}] has shape {tuple(state_dict[key].shape)}, expected {shape}")
    for key in sorted(expected - {"_extra_state"}):  # a corrupted file must not give NaN predictions
        value = state_dict[key]
        if value.dtype != state_dict["train_t"].dtype or not bool(torch.isfinite(value).all()):
            raise ValueError(f"state_dict[{key!r}] must be finite with the dtype of train_t, got {value.dtype}")
    if not bool((state_dict["train_noise"] > 0).all()):
        raise ValueError("state_dict['train_noise'] must be positive (noise variances)")


def load_gp_state(model: Any, state_dict: dict[str, Any], strict: bool = True) -> None:
    """Load a GP state into ``model`` (a :class:`~torchpwlfd.GPMovementPrimitive`), every check
    first: the factor is recomputed from the saved hyperparameters, the selection rebuilt."""
    extra = _check_gp_header(state_dict)
    _check_gp_tensors(state_dict, extra["version"], strict)
    selection = _selection_from_record(extra.get("selection_record"))  # absent in files written before it
    kernel = TimeKernel(extra["kernel_spec"], *(state_dict[key] for key in _KERNEL_KEYS))
    chol, _ = factorize(kernel, state_dict["train_t"], state_dict["train_y"], state_dict["train_noise"])
    # commit: nothing above touched the model
    config = extra["config"]
    model.kernel_spec = config["kernel"]
    model.candidates = tuple(config["candidates"])
    for name in _CONFIG_KEYS[2:]:
        setattr(model, name, config[name])
    model.selection_summary_ = extra["selection"]
    model.selection_ = selection
    model.dtype = state_dict["train_t"].dtype
    model.kernel_ = kernel
    for name in GP_PERSISTENT:
        setattr(model, name, state_dict[name].clone())
    model.chol = chol
    model._reset_state()


def load_gp(cls: type, path: Any, map_location: Any = None) -> Any:
    """A new ``cls`` loaded from a GPMovementPrimitive file."""
    state = read(path, map_location, "GPMovementPrimitive")
    model = cls()
    model.load_state_dict(state)
    return model


# --- PoseMovementPrimitive -------------------------------------------------------------------


def load_pose_state(model: Any, state_dict: dict[str, Any]) -> None:
    """Load a pose state into ``model`` (a :class:`~torchpwlfd.PoseMovementPrimitive`), every check first."""
    extra = state_dict.get("_extra_state") if isinstance(state_dict, dict) else None
    if not isinstance(extra, dict) or extra.get("class") != "PoseMovementPrimitive":
        raise ValueError("state_dict is not from a PoseMovementPrimitive (missing or foreign '_extra_state')")
    if extra.get("orientation") not in ("tangent", "quaternion"):
        raise ValueError(f"state_dict's orientation must be 'tangent' or 'quaternion', got {extra.get('orientation')!r}")
    for key in ("q_ref", "position_speed_"):
        if key not in state_dict:
            raise ValueError(f"state_dict lacks {key!r}")
    if tuple(state_dict["q_ref"].shape) != (4,):
        raise ValueError(f"state_dict['q_ref'] must have shape (4,), got {tuple(state_dict['q_ref'].shape)}")
    gp = type(model.gp)()
    gp.load_state_dict({k[len("gp."):]: v for k, v in state_dict.items() if k.startswith("gp.")})
    expected_d = 6 if extra["orientation"] == "tangent" else 7
    if gp.n_dims != expected_d:
        raise ValueError(f"state_dict holds a D = {gp.n_dims} GP; a {extra['orientation']!r} pose model needs {expected_d}")
    model.gp = gp
    model.orientation = extra["orientation"]
    model.q_ref = state_dict["q_ref"].clone()
    model.position_speed_ = state_dict["position_speed_"].clone()


def load_pose(cls: type, path: Any, map_location: Any = None) -> Any:
    """A new ``cls`` loaded from a PoseMovementPrimitive file."""
    state = read(path, map_location, "PoseMovementPrimitive")
    model = cls(orientation=state["_extra_state"].get("orientation", "tangent"))
    model.load_state_dict(state)
    return model


# --- JointMovementPrimitive ------------------------------------------------------------------


def _arm_record(arm: Any) -> dict[str, Any]:
    names = getattr(arm, "joint_names", None)
    return {"n_joints": int(arm.n_joints), "joint_names": None if names is None else [str(n) for n in names],
            "joint_lower": arm.joint_lower.detach().double().cpu().tolist(),
            "joint_upper": arm.joint_upper.detach().double().cpu().tolist()}


def joint_state(model: Any) -> dict[str, Any]:
    """The file dictionary of a fitted :class:`~torchpwlfd.JointMovementPrimitive`: its GP's
    entries under ``gp.`` and the arm's joint names and limits (rad, float64)."""
    state = {f"gp.{k}": v for k, v in model.gp.state_dict().items()}
    state["_extra_state"] = {"class": "JointMovementPrimitive", "version": JOINT_VERSION,
                             "library_version": __version__, "arm": _arm_record(model.arm)}
    return state


def _describe(record: dict[str, Any]) -> str:
    limits = ", ".join(f"[{lo:.6g}, {hi:.6g}]" for lo, hi in zip(record["joint_lower"], record["joint_upper"]))
    return f"J = {record['n_joints']} joints {record['joint_names']} with limits {limits} rad"


def _check_arm_matches(saved: Any, arm: Any) -> None:
    """The arm given to ``load`` is the one the file was learned on: the same joints (names, when
    both have them) and limits, to the arm's rounding."""
    if not isinstance(saved, dict) or not {"n_joints", "joint_names", "joint_lower", "joint_upper"} <= set(saved):
        raise ValueError("the file's '_extra_state' lacks the arm record (n_joints, joint_names, joint_lower, joint_upper)")
    given = _arm_record(arm)
    same = saved["n_joints"] == given["n_joints"] and len(saved["joint_lower"]) == len(given["joint_lower"])
    if same and saved["joint_names"] is not None and given["joint_names"] is not None:
        same = list(saved["joint_names"]) == given["joint_names"]
    if same:
        # the arm may hold its limits in float32 (arm.float()): equal to that dtype's rounding
        rel = 4 * torch.finfo(arm.joint_lower.dtype).eps
        pairs = zip(saved["joint_lower"] + saved["joint_upper"], given["joint_lower"] + given["joint_upper"])
        same = all(math.isclose(a, b, rel_tol=rel, abs_tol=rel) for a, b in pairs)
    if not same:
        raise ValueError(f"arm does not match the file: the model was learned on an arm with {_describe(saved)}; "
                         f"the arm given has {_describe(given)}. Pass the arm the model was learned on")


def load_joint(cls: type, path: Any, arm: Any, map_location: Any = None) -> Any:
    """A new ``cls(arm)`` loaded from a JointMovementPrimitive file, once ``arm`` is checked
    against the file's arm record."""
    state = read(path, map_location, "JointMovementPrimitive")
    extra = state["_extra_state"]
    if extra.get("version") != JOINT_VERSION:
        raise ValueError(f"the file has JointMovementPrimitive format {extra.get('version')} (saved by torchpwlfd "
                         f"{extra.get('library_version', 'unknown')}); this torchpwlfd {__version__} reads format "
                         f"{JOINT_VERSION}: load it with the version that saved it, or re-fit")
    model = cls(arm)  # checks that arm is an arm
    _check_arm_matches(extra.get("arm"), arm)
    gp = type(model.gp)()
    gp.load_state_dict({k[len("gp."):]: v for k, v in state.items() if k.startswith("gp.")})
    if gp.n_dims != model.n_joints:
        raise ValueError(f"the file's GP has D = {gp.n_dims} outputs but the arm has J = {model.n_joints} joints")
    model.gp = gp
    return model
