"""Shared test fixtures: the real demonstration data beside the repository, seeds, devices."""

from __future__ import annotations

import math
import os
from pathlib import Path

import matplotlib
import pytest
import torch

matplotlib.use("Agg")

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
# the benchmarks find the recordings and ADAM's model through these variables only (the package
# never looks beside the repository); the tests point them at the project's copies where present
if SHARED_DATA.is_dir():
    os.environ.setdefault("TORCHPWLFD_DATA", str(SHARED_DATA))
if (SHARED_DATA.parent / "robots" / "adam" / "robotDummy.urdf").is_file():
    os.environ.setdefault("TORCHPWLFD_ADAM_URDF", str(SHARED_DATA.parent / "robots" / "adam" / "robotDummy.urdf"))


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


# The numerical tests: .ci/run runs them a second time under another arithmetic (its
# SECOND_ARITHMETIC; tests/test_arithmetic.py shows that it changes the bits), so that every derived
# bound is checked where rounding really differs. Paths relative to tests/; a folder takes all of it.
# Not test_align.py: its DTW is elementwise IEEE operations (the same bits under any arithmetic).
NUMERICAL = (
    "pathwise/", "kernels/", "robots/", "test_arithmetic.py", "primitives/test_mll.py",
    "primitives/test_primitive.py", "primitives/test_pose.py", "test_orientation.py", "test_properties.py",
    "test_noise.py", "test_viapoints.py", "test_metrics.py", "obstacles/test_qp.py",
    "obstacles/test_arm_closed_forms.py", "apps/test_online_faults.py",
)


def pytest_collection_modifyitems(config, items):
    tests = Path(__file__).resolve().parent
    for item in items:
        try:
            rel = Path(str(item.path)).resolve().relative_to(tests).as_posix()
        except ValueError:
            continue
        if any(rel.startswith(p) if p.endswith("/") else rel == p for p in NUMERICAL):
            item.add_marker(pytest.mark.numerical)


# Tolerances ----------------------------------------------------------------------------------
# Every numerical tolerance of the suite comes from these two bounds (Higham, "Accuracy and
# Stability of Numerical Algorithms", 2nd ed.): an n-term sum or dot product in floating point is
# off by at most n * eps * sum(|terms|) (Sec. 3.1), and a backward-stable solve (Cholesky, LU with
# pivoting) has a forward error of at most c * n * eps * cond * |x| (Thm. 7.2 with Thm. 10.3/10.4).
# Comparing two computed results (fast vs general, batch vs loop, ours vs a reference) relies on
# the sum of both error bounds: ``paths=2``. ``factor`` is the small constant c; the default 4
# covers the few extra roundings (kernel evaluation, scaling to data units) around the core step.
# Tolerances built from these still catch real bugs: in test_fast_path a relative jitter of only
# 1e-12 on the via-point Gram moves the adapted trajectory by ~60x the tolerance (measured, both
# kernels, three via-point sets); a missing term or a wrong kernel moves it by orders more.
# Where each bound is validated in float32 (the same comparison, the same formula at float32's eps,
# so that a bound that holds in float64 only by luck fails): ``solve_tol`` in test_arithmetic.py
# (two arithmetics' Gram solves) and pathwise/test_prepare.py (exact via-points); ``rounding_tol``
# (probabilistic) in test_arithmetic.py (feature sums) and baselines/test_baselines.py (EM); the sample
# paths' rounding (pathwise/common.py) and ``_solved`` in pathwise/test_update.py (batch vs loop);
# ``learned_mean_tol`` in pathwise/test_adapted.py (float32 against float64). A test using one
# of them names it; a bound of its own says where it is validated.


def eps(dtype: torch.dtype = torch.float64) -> float:
    """Machine epsilon of ``dtype`` (2.2e-16 in float64, 1.2e-7 in float32)."""
    return float(torch.finfo(dtype).eps)


def _as_float(value) -> float:
    """The largest absolute element of a tensor or array (or a plain number), as a float."""
    return float(torch.as_tensor(value).abs().max())


def solve_tol(cond, scale=1.0, dtype: torch.dtype = torch.float64, n: int = 1, paths: int = 1,
              factor: float = 4.0) -> float:
    """Forward-error bound of a backward-stable solve: ``paths * factor * n * eps(dtype) * cond * scale``.

    Args:
        cond: 2-norm condition number of the matrix solved (a tensor: its largest element), e.g.
            ``AdaptedPrimitive.condition_number()`` or ``torch.linalg.cond(gram)``.
        scale: magnitude of the result compared (a tensor: its largest absolute element), in the
            units the comparison is made in.
        dtype: the dtype the computation ran in.
        n: size of the system (the number of terms rounding accumulates over).
        paths: how many computed results the comparison involves (2: two code paths).
        factor: the small constant of the bound.
    """
    return paths * factor * max(n, 1) * eps(dtype) * max(_as_float(cond), 1.0) * _as_float(scale)


def rounding_tol(scale=1.0, dtype: torch.dtype = torch.float64, n: int = 1, paths: int = 1,
                 factor: float = 4.0, probabilistic: bool = False) -> float:
    """Rounding bound of a well-conditioned computation of ``n`` terms (no solve, cond = 1):
    ``paths * factor * n * eps(dtype) * scale`` with ``scale`` the sum (or largest) of the terms'
    magnitudes. ``probabilistic``: ``sqrt(n)`` instead of ``n``, the bound that holds with
    probability ~1 for independent roundings (Higham & Mary, SIAM J. Sci. Comput. 41(5), 2019);
    used for long sums whose worst case would hide every real bug."""
    return solve_tol(1.0, scale, dtype, math.ceil(math.sqrt(n)) if probabilistic else n, paths, factor)


def learned_mean_tol(model, t: torch.Tensor, order: int = 0, lebesgue=1.0, paths: int = 2) -> float:
    """Rounding of the learned mean ``k(t, X) alpha`` (order ``order`` in t) where two computations
    evaluate it differently (a joint kernel call vs a cached grid, a fast vs a general path): the N
    terms ``|k(t, x_i)| |alpha_i|`` (up to ~1e5 here: alpha of a Gram with cond ~1e10) cancel to
    O(1), so each evaluation is off by ``c sqrt(N) eps sum_i |k(t, x_i)| |alpha_i|`` (probabilistic
    bound), in data units. Where that error sits in a via-point residual it reaches a grid through
    the correction's interpolation weights: pass their ``lebesgue`` constant (:func:`lebesgue_constant`).

    The only place the tests read the model's posterior weights (``alpha``), for the refactor to
    re-point."""
    kernel, train_t, alpha = model.kernel_, model.train_t, model.alpha
    terms = (kernel(t, train_t, order, 0).abs() @ alpha.abs().unsqueeze(-1)).squeeze(-1)  # (D, T)
    magnitude = (terms * model.y_scale[:, None]).max()
    return rounding_tol(magnitude * _as_float(lebesgue), t.dtype, n=train_t.shape[0], paths=paths, probabilistic=True)


def lebesgue_constant(model, t_via: torch.Tensor, grid: torch.Tensor) -> float:
    """``max_t sum_j |(k(t_v, t_v)^-1 k(t_v, t))_j|`` of the learned kernel: how much an error in
    the via-point residuals can grow in the (value-only) correction on ``grid``."""
    kernel = model.kernel_
    weights = torch.linalg.solve(kernel(t_via, t_via), kernel(grid, t_via).mT)  # (D, M, T)
    return float(weights.abs().sum(-2).max())


def unit_quaternion_tol(dtype: torch.dtype = torch.float64) -> float:
    """``| |q| - 1 |`` of the pose route's quaternions ``q_ref exp(v)``: the exp map's cos and sin
    (4), the unit ``q_ref``'s own normalisation (4), the product's 4-term sums (4) and the norm that
    measures it (4): ``c n eps``, n = 16 (:func:`rounding_tol`); a renormalised ``q / |q|`` is
    within it too. Validated in float32 by test_pose.py::test_unit_quaternion_bound_in_float32."""
    return rounding_tol(1.0, dtype, n=16)
