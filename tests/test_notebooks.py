"""tests for notebooks/*.ipynb: committed without outputs, and each runs without error in SMOKE mode."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")
pytest.importorskip("matplotlib")

NOTEBOOK_DIR = Path(__file__).resolve().parents[1] / "notebooks"
NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("*.ipynb"))
EXPECTED = ("01_learning.ipynb", "02_pathwise.ipynb", "03_pose_iiwa.ipynb", "04_comparison.ipynb")
SMOKE_CELL = 'import os; SMOKE = "CI" in os.environ'
# per cell; a whole notebook takes 10-40 s in SMOKE mode on two shared cores
CELL_TIMEOUT_S = 180
NOTEBOOK_BUDGET_S = 150


def test_the_notebooks_are_there():
    assert tuple(p.name for p in NOTEBOOKS) == EXPECTED


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_committed_clean(path):
    """Outputs stripped, the SMOKE switch first, python3 kernel."""
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    code = [cell for cell in nb.cells if cell.cell_type == "code"]
    assert code and code[0].source == SMOKE_CELL
    for cell in code:
        assert cell.outputs == [] and cell.execution_count is None, cell.source[:60]
    assert nb.metadata["kernelspec"]["name"] == "python3"


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_runs_in_smoke_mode(path, monkeypatch):
    monkeypatch.setenv("CI", "1")  # SMOKE = True in the kernel, which inherits the environment
    nb = nbformat.read(path, as_version=4)
    nb.cells.append(nbformat.v4.new_code_cell("print('SMOKE is', SMOKE)"))
    client = nbclient.NotebookClient(
        nb, timeout=CELL_TIMEOUT_S, kernel_name="python3", resources={"metadata": {"path": str(NOTEBOOK_DIR)}}
    )
    start = time.perf_counter()
    client.execute()  # raises CellExecutionError on the first failing cell
    elapsed = time.perf_counter() - start
    outputs = [out for cell in nb.cells if cell.cell_type == "code" for out in cell.outputs]
    assert not [out for out in outputs if out.output_type == "error"]
    assert not [out for out in outputs if out.get("name") == "stderr" and "Traceback" in out.get("text", "")]
    assert nb.cells[-1].outputs[0]["text"].strip() == "SMOKE is True"
    figures = [out for out in outputs if "image/png" in out.get("data", {})]
    assert len(figures) >= 2, f"{path.name} displayed {len(figures)} figures"
    assert elapsed < NOTEBOOK_BUDGET_S, f"{path.name} took {elapsed:.0f} s in SMOKE mode"
