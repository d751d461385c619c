"""Bad input, everywhere: every public entry point either raises a clear error naming the argument
or returns a documented, correct result. Never a silent wrong answer, a NaN output, or a corrupted
model (after every case the shared fitted models are compared with their snapshots).

Also: caller tensors are never mutated (values and version counters), and loading a saved model
never executes code from the file.

The battery's size is in a test id (``test_battery_size[<n>_cases]``) and in a warning of the
warnings summary, so it shows in any pytest output.

The shared machinery of the bad-input battery (tests/hardening/): the fitted models every case
runs against (:class:`Context`, built once per session by the ``ctx`` fixture of
tests/hardening/conftest.py), the case registry (:func:`bad`, :func:`good`, :func:`mutation`), and
the checks each test file runs on its own cases (:func:`run_case`, :func:`check_not_mutated`).
test_battery.py imports every test file of the folder and counts all the cases.
"""

from __future__ import annotations

import math
import re
import warnings
from dataclasses import dataclass, field
from typing import Any, Callable

import pytest
import torch

import torchpwlfd as tp
from torchpwlfd.orientation import quaternion_exp, quaternion_multiply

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
            if not (isinstance(y, torch.Tensor) and x.dtype == y.dtype and x.shape == y.shape and torch.equal(x, y)):  # identity: a snapshot against the live tensor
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
        assert torch.equal(self.model.predict(self.grid)[0], self.snapshots["predict"])  # same model state, same grid: same ops, same data
        for a, b in zip(self.pose_model.predict(self.pose_grid), self.snapshots["pose_predict"]):
            assert torch.equal(a, b)  # same model state, same grid: same ops, same data


def make_context() -> Context:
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


def _with(x: torch.Tensor, index, value) -> torch.Tensor:
    x = x.clone()
    x[index] = value
    return x


def case_params(module: str) -> list:
    """The cases registered by test file ``module`` (its ``__name__``), as pytest params."""
    return [pytest.param(case, id=case.id) for case in CASES if case.fn.__module__ == module]


def run_case(ctx: Context, case: Case) -> None:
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


# ------------------------------------------------------------------ caller tensors are never mutated
MUTATION_CASES: list[tuple[str, Callable]] = []


def mutation(id: str):
    def register(fn):
        MUTATION_CASES.append((id, fn))
        return fn

    return register


def mutation_params(module: str) -> list:
    """The mutation cases registered by test file ``module``, as pytest params."""
    return [pytest.param(name, call, id=name) for name, call in MUTATION_CASES if call.__module__ == module]


def check_not_mutated(ctx: Context, call: Callable) -> None:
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
        assert torch.equal(tensor, before) or (torch.isnan(before).any() and torch.equal(tensor.nan_to_num(7.0), before.nan_to_num(7.0)))  # identity: the argument is not written
    ctx.assert_unchanged()



# ------------------------------------------------------------------ the tests of each file
def bad_input_test(module: str) -> Callable:
    """``test_bad_input`` of test file ``module`` (its ``__name__``), over the cases it registered
    with :func:`bad` and :func:`good`. Bind it at the end of the file, after the registrations:
    ``test_bad_input = bad_input_test(__name__)``."""

    @pytest.mark.parametrize("case", case_params(module))
    def test_bad_input(ctx, tmp_dir, case: Case):
        run_case(ctx, case)

    return test_bad_input


def mutation_test(module: str) -> Callable:
    """``test_caller_tensors_are_never_mutated`` of test file ``module``, over the calls it
    registered with :func:`mutation`; bound like :func:`bad_input_test`."""

    @pytest.mark.parametrize("name,call", mutation_params(module))
    def test_caller_tensors_are_never_mutated(ctx, name, call):
        check_not_mutated(ctx, call)

    return test_caller_tensors_are_never_mutated

_NOT_FITTED = "not fitted yet"
