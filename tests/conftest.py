"""Shared test fixtures: the real demonstration data beside the repository, seeds, devices."""

from __future__ import annotations

import os
from pathlib import Path

import matplotlib
import pytest
import torch

matplotlib.use("Agg")

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """`../shared/data` from the repository root; the test is skipped where it is absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real demonstration data not found at {SHARED_DATA}")
    return SHARED_DATA


@pytest.fixture(autouse=True)
def _deterministic():
    torch.manual_seed(0)
    yield


@pytest.fixture(scope="module")
def one_torch_thread():
    """Small batched linear algebra on a shared 2-core machine: extra threads only contend.
    Use with ``pytestmark = pytest.mark.usefixtures("one_torch_thread")``."""
    from torchpwlfd._validation import torch_threads

    with torch_threads(1):
        yield


def cuda_or_skip() -> torch.device:
    if not torch.cuda.is_available():
        pytest.skip("CUDA is not available")
    return torch.device("cuda")


IN_CI = "CI" in os.environ
