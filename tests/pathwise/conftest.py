"""The fitted models of the tests split from test_pathwise.py, fitted once per session and shared by
their files (test_adapted.py and test_prepare.py define their own ``model``)."""

from __future__ import annotations

import pytest
import torch

import torchpwlfd as tp

from .common import curve


@pytest.fixture(scope="session", params=["rbf", "matern52"])
def model(request):
    t = torch.linspace(0, 3, 150, dtype=torch.float64)
    demo = tp.Demonstration(t, curve(t))
    return tp.GPMovementPrimitive(kernel=request.param, noise_floor=1e-3).fit([demo])


@pytest.fixture(scope="session")
def rbf_model():
    t = torch.linspace(0, 3, 150, dtype=torch.float64)
    return tp.GPMovementPrimitive(kernel="rbf", noise_floor=1e-3).fit([tp.Demonstration(t, curve(t))])

