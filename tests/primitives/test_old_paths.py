"""The primitives' old import paths (``torchpwlfd.primitive``, ``.pose``, ``.joint``,
``.model_files``) keep working: thin re-exports of the very objects in ``torchpwlfd.primitives``."""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

import torchpwlfd as tp

PACKAGE = Path(__file__).resolve().parents[2] / "torchpwlfd"
OLD_TO_NEW = {"primitive": "position", "pose": "pose", "joint": "joint", "model_files": "model_files"}


@pytest.mark.parametrize("old", sorted(OLD_TO_NEW))
def test_an_old_path_re_exports_the_new_objects(old):
    before = importlib.import_module(f"torchpwlfd.{old}")
    after = importlib.import_module(f"torchpwlfd.primitives.{OLD_TO_NEW[old]}")
    assert before.__all__, old
    for name in before.__all__:
        assert getattr(before, name) is getattr(after, name), f"torchpwlfd.{old}.{name}"


@pytest.mark.parametrize("old", sorted(OLD_TO_NEW))
def test_an_old_module_only_imports_and_lists_its_names(old):
    tree = ast.parse((PACKAGE / f"{old}.py").read_text())
    for node in tree.body:
        docstring = isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant)
        all_list = isinstance(node, ast.Assign) and [getattr(t, "id", None) for t in node.targets] == ["__all__"]
        assert docstring or all_list or isinstance(node, ast.ImportFrom), f"{old}.py line {node.lineno}"


def test_the_private_names_tests_import_stay_reachable():
    from torchpwlfd.primitive import _make_gpytorch_model, _mean_speed
    from torchpwlfd.primitives.fitting import make_gpytorch_model
    from torchpwlfd.primitives.position import _mean_speed as mean_speed

    assert _make_gpytorch_model is make_gpytorch_model and _mean_speed is mean_speed


def test_the_package_names_resolve_to_the_primitives_package():
    assert tp.GPMovementPrimitive is tp.primitives.GPMovementPrimitive
    assert tp.PoseMovementPrimitive is tp.primitives.PoseMovementPrimitive
    assert tp.PoseViaPoints is tp.primitives.PoseViaPoints
    assert tp.JointMovementPrimitive is tp.primitives.JointMovementPrimitive
    assert tp.AdaptedJointPrimitive is tp.primitives.AdaptedJointPrimitive
    assert tp.AdaptedPosePrimitive is tp.primitives.AdaptedPosePrimitive
