"""tests for notebooks/*.ipynb: committed without outputs, each runs without error in SMOKE mode,
the README's command runs one, and ``pip install -e ".[notebooks]"`` brings what they need."""

from __future__ import annotations

import ast
import os
import re
import shlex
import shutil
import subprocess
import sys
import time
from importlib.metadata import packages_distributions
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")
pytest.importorskip("matplotlib")

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOK_DIR = ROOT / "notebooks"
NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("*.ipynb"))
EXPECTED = ("01_learning.ipynb", "02_pathwise.ipynb", "03_pose_iiwa.ipynb", "04_comparison.ipynb", "05_obstacles.ipynb")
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


# What executing a notebook takes besides what the notebooks import: a kernel and an executor
# (nbclient here, ``jupyter nbconvert --execute`` in the README).
RUNNERS = {"ipykernel", "nbclient", "nbformat", "nbconvert"}
# Optional packages the notebooks use through torchpwlfd's lazy imports (invisible to an import scan).
LAZY_USES = {"tp.sim.check_in_pybullet": "pybullet", "tp.viz.rerun": "rerun-sdk", "from torchpwlfd.viz import plots": "matplotlib"}


def _requirement_name(requirement: str) -> str:
    return re.split(r"[<>=!~\[; ]", requirement, maxsplit=1)[0].lower().replace("_", "-")


def _notebook_needs() -> set[str]:
    """Distributions the notebooks import (top-level modules of their code cells) or use lazily."""
    distributions = packages_distributions()
    needs: set[str] = set()
    for path in NOTEBOOKS:
        nb = nbformat.read(path, as_version=4)
        for cell in nb.cells:
            if cell.cell_type != "code":
                continue
            source = "\n".join(line for line in cell.source.splitlines() if not line.lstrip().startswith("%"))
            for node in ast.walk(ast.parse(source)):
                if isinstance(node, ast.Import):
                    modules = [alias.name for alias in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0:
                    modules = [node.module]
                else:
                    continue
                for module in modules:
                    top = module.split(".")[0]
                    if top in sys.stdlib_module_names or top == "torchpwlfd":
                        continue
                    needs.update(name.lower() for name in distributions.get(top, [top]))
            needs.update(dist for use, dist in LAZY_USES.items() if use in cell.source)
    return needs


def test_the_notebooks_extra_brings_what_runs_them():
    tomllib = pytest.importorskip("tomllib")  # Python >= 3.11
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    extras = project["optional-dependencies"]
    core = {_requirement_name(r) for r in project["dependencies"]}
    notebooks = {_requirement_name(r) for r in extras["notebooks"]}
    needs = _notebook_needs() | RUNNERS
    assert {"torch", "matplotlib", "pybullet", "rerun-sdk"} <= needs  # the scan sees what the notebooks use
    assert needs - core - notebooks == set()
    assert set(extras["notebooks"]) <= set(extras["all"])  # `all` brings them too, same versions


def _readme_command() -> list[str]:
    match = re.search(r"`(jupyter nbconvert [^`]+)`", (ROOT / "README.md").read_text())
    assert match, "README.md shows no `jupyter nbconvert ...` command"
    return shlex.split(match.group(1))


@pytest.mark.slow
def test_the_readme_command_executes_a_notebook(tmp_path):
    """``jupyter nbconvert --to notebook --execute ...`` as the README writes it (SMOKE sizes)."""
    command = _readme_command()
    jupyter = shutil.which("jupyter", path=str(Path(sys.executable).parent)) or shutil.which("jupyter")
    if jupyter is None:
        pytest.skip("no jupyter command on PATH")
    out_dir = command.index("--output-dir") + 1
    command[0], command[out_dir] = jupyter, str(tmp_path)
    result = subprocess.run(command, cwd=ROOT, env={**os.environ, "CI": "1"}, capture_output=True, text=True,
                            timeout=CELL_TIMEOUT_S * 4)
    assert result.returncode == 0, result.stderr[-3000:]
    source = next(part for part in command if part.endswith(".ipynb"))
    executed = nbformat.read(tmp_path / Path(source).name, as_version=4)
    code = [cell for cell in executed.cells if cell.cell_type == "code"]
    assert all(cell.execution_count is not None for cell in code)
    assert not [out for cell in code for out in cell.outputs if out.output_type == "error"]
    assert sum("image/png" in out.get("data", {}) for cell in code for out in cell.outputs) >= 2
