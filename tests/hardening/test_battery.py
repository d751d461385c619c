"""The hardening battery as a whole: its case ids are unique and its size shows in any pytest output.
Imports every test file of tests/hardening/, so the count covers all of them whichever files run."""

from __future__ import annotations

import importlib
import warnings
from pathlib import Path

import pytest

from .battery import CASES

for _path in sorted(Path(__file__).parent.glob("test_*.py")):
    if _path.stem != "test_battery":
        importlib.import_module(f"{__package__}.{_path.stem}")


def test_battery_ids_are_unique():
    ids = [case.id for case in CASES]
    assert len(ids) == len(set(ids)), sorted({i for i in ids if ids.count(i) > 1})


@pytest.mark.parametrize("n_cases", [len(CASES)], ids=[f"{len(CASES)}_cases"])
def test_battery_size(n_cases):
    n_good = sum(case.raises is None for case in CASES)
    warnings.warn(f"hardening battery: {n_cases} bad-input cases ({n_cases - n_good} errors, {n_good} documented results)", UserWarning)
    assert n_cases >= 250 and n_good >= 30
