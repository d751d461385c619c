"""The second arithmetic of .ci/run really is another arithmetic: a fixed computation typical of
ours (a Gram matrix on a linspace grid and its Cholesky solve, a random-feature sum as a batched
product) run in subprocesses under the default settings and under .ci/run's ``SECOND_ARITHMETIC``
differs in some bits, and agrees to the bounds the numerical tests derive (float64 and float32)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from conftest import rounding_tol, solve_tol

CI_RUN = Path(__file__).resolve().parents[1] / ".ci" / "run"
# every variable either arithmetic may set: cleared for the default run
KNOBS = ("ATEN_CPU_CAPABILITY", "MKL_CBWR", "MKL_ENABLE_INSTRUCTIONS")

COMPUTATION = r"""
import math, sys, torch
torch.set_num_threads(1)
out = {}
for dtype in (torch.float64, torch.float32):
    t = torch.linspace(0, 3, 150, dtype=dtype)
    gram = torch.exp(-0.5 * (t[:, None] - t[None, :]) ** 2 / 0.3 ** 2) + 1e-3 * torch.eye(150, dtype=dtype)
    y = torch.sin(3 * t)[:, None]
    solution = torch.cholesky_solve(y, torch.linalg.cholesky(gram))
    g = torch.Generator().manual_seed(0)
    omega = torch.randn(8, 1024, 1, generator=g, dtype=torch.float64).to(dtype) / 0.3
    phase = (2 * math.pi * torch.rand(8, 1024, 1, generator=g, dtype=torch.float64)).to(dtype)
    weight = torch.randn(8, 1, 1024, generator=g, dtype=torch.float64).to(dtype)
    grid = torch.linspace(0, 3, 301, dtype=dtype)
    trig = torch.baddbmm(phase, omega, grid.reshape(1, 1, -1).expand(8, 1, -1)).cos_()
    out[str(dtype)] = dict(gram=gram, solution=solution, omega=omega, phase=phase, grid=grid, weight=weight,
                          features=torch.bmm(weight, trig))
out["capability"] = torch.backends.cpu.get_cpu_capability()
torch.save(out, sys.argv[1])
"""


def second_arithmetic() -> dict[str, str]:
    """``SECOND_ARITHMETIC`` as .ci/run sets it (one place only): ``{"NAME": "value"}``."""
    if not CI_RUN.is_file():
        pytest.skip(f"{CI_RUN} not found (not a checkout)")
    found = re.search(r'^SECOND_ARITHMETIC="([^"]*)"', CI_RUN.read_text(), re.M)
    assert found, ".ci/run sets no SECOND_ARITHMETIC"
    return dict(item.split("=", 1) for item in found.group(1).split())


def run_under(settings: dict[str, str], path: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in KNOBS}
    env.update(settings)
    subprocess.run([sys.executable, "-c", COMPUTATION, str(path)], env=env, check=True, timeout=300)
    return torch.load(path)


@pytest.fixture(scope="module")
def both(tmp_path_factory):
    folder = tmp_path_factory.mktemp("arithmetic")
    default = run_under({}, folder / "default.pt")
    if default["capability"] == "DEFAULT":
        pytest.skip("this CPU has no AVX2: ATen's default kernels and MKL's compatible path are what it runs "
                    "anyway, so no second arithmetic can be compared here")
    return default, run_under(second_arithmetic(), folder / "second.pt")


def test_the_second_arithmetic_is_set_in_ci():
    settings = second_arithmetic()
    assert settings.get("ATEN_CPU_CAPABILITY") == "default" and "MKL_CBWR" in settings


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_the_gram_solve_differs_in_bits_and_agrees_to_its_bound(both, dtype):
    default, second = (run[str(dtype)] for run in both)
    a, b = default["solution"], second["solution"]
    assert not torch.equal(a, b)  # the point of the test: other operations ran, so the bits differ
    # two backward-stable solves of the same Gram (built in float64 from the default run's grid:
    # the grids differ by ulps too): c n eps cond |x|, both paths; float32: the same formula at
    # float32's eps (this test is where the formula is validated in float32)
    cond = torch.linalg.cond(default["gram"].double())
    tol = solve_tol(cond, a, dtype, n=a.shape[0], paths=2)
    assert float((a - b).abs().max()) <= tol


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_the_feature_sum_differs_in_bits_and_agrees_to_its_bound(both, dtype):
    default, second = (run[str(dtype)] for run in both)
    a, b = default["features"], second["features"]
    if torch.backends.mkl.is_available():
        assert not torch.equal(a, b)  # MKL's compatible GEMM sums in another order
    # an L-term sum each way, each term |w_l| (1 + |omega_l t| + |b_l|) with the rounding of its
    # angle (another grid, another fused product): probabilistic c sqrt(L) eps sum |terms|, the
    # formula of tests/pathwise/common.py's sample_paths_tol; float32 validates it at float32's eps
    angle = default["omega"].abs() * default["grid"].abs() + default["phase"].abs()  # (8, L, T)
    terms = (default["weight"].abs() @ (1 + angle)).double()
    tol = rounding_tol(terms, dtype, n=default["weight"].shape[-1], paths=2, probabilistic=True)
    assert float((a - b).abs().max()) <= tol


def test_every_numerical_path_exists():
    """A test file that moves must not drop out of the second arithmetic's run unnoticed."""
    from conftest import NUMERICAL

    tests = Path(__file__).resolve().parent
    missing = [p for p in NUMERICAL if not (tests / p).exists()]
    assert not missing, f"tests/conftest.py NUMERICAL names paths that do not exist: {missing}"
