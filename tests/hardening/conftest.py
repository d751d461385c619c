"""The fitted models of the hardening battery, shared by every file of tests/hardening/: fitted once
per session, snapshotted, and compared with their snapshots after every case."""

from __future__ import annotations

from pathlib import Path

import pytest

from .battery import Context, make_context


@pytest.fixture(scope="session")
def ctx() -> Context:
    return make_context()


@pytest.fixture(scope="module")
def tmp_dir(ctx, tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("hardening")
    ctx._tmp = path
    return path
