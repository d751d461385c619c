"""Resampling, exact DTW (against tslearn and a plain dynamic programme) and alignment."""

from __future__ import annotations

import importlib
import math

import numpy as np
import pytest
import torch

import torchpwlfd as tp

# Through the package first: tp.data's lazy attribute must resolve to the function, not the module.
align = tp.data.align
resample = tp.data.resample
resample_pose = tp.data.resample_pose
from torchpwlfd.data.align import DTWAlignment, dtw_distances, dtw_path  # noqa: E402
from torchpwlfd.orientation import geodesic_distance, quaternion_exp  # noqa: E402

from conftest import rounding_tol  # noqa: E402
from conftest import cuda_or_skip  # noqa: E402


def _reference_dtw(x: np.ndarray, y: np.ndarray, radius: int | None = None) -> float:
    """Textbook O(N M) dynamic programme (independent of the library's anti-diagonal sweep)."""
    n, m = len(x), len(y)
    acc = np.full((n + 1, m + 1), np.inf)
    acc[0, 0] = 0.0
    for i in range(n):
        for j in range(m):
            if radius is not None:
                w = abs(n - m) + radius
                inside = (i - radius <= j <= i + w) if n <= m else (j - radius <= i <= j + w)
                if not inside:
                    continue
            acc[i + 1, j + 1] = np.sum((x[i] - y[j]) ** 2) + min(acc[i, j], acc[i, j + 1], acc[i + 1, j])
    return math.sqrt(acc[n, m])


def _path_cost(x: np.ndarray, y: np.ndarray, path: np.ndarray) -> float:
    return math.sqrt(sum(float(np.sum((x[i] - y[j]) ** 2)) for i, j in path))


# --- resampling ------------------------------------------------------------------------------


def test_resample_is_exact_on_linear_data():
    g = torch.Generator().manual_seed(1)
    t = torch.cumsum(0.01 + torch.rand(50, generator=g, dtype=torch.float64) * 0.05, 0)
    a = torch.tensor([1.0, -2.0, 0.5], dtype=torch.float64)
    b = torch.tensor([3.0, 0.25, -1.0], dtype=torch.float64)
    demo = tp.Demonstration(t, a + b * t[:, None])
    t_new = torch.sort(t[0] + (t[-1] - t[0]) * torch.rand(200, generator=g, dtype=torch.float64)).values
    out = resample(demo, t_new)
    # linear interpolation: a few roundings of the values' size
    torch.testing.assert_close(out.y, a + b * t_new[:, None], rtol=0, atol=rounding_tol(out.y, n=8))
    assert torch.equal(out.t, t_new)  # the new clock, copied
    # at the original times the original samples come back bit for bit (both ends included)
    assert torch.equal(resample(demo, t).y, demo.y)  # exact: w is 0 or 1 there and (1 - w) a + w b returns a or b


def test_resample_errors_and_no_mutation():
    t = torch.linspace(0, 1, 11, dtype=torch.float64)
    y = torch.randn(11, 2, dtype=torch.float64)
    demo = tp.Demonstration(t, y)
    t_new = torch.tensor([0.0, 0.5, 1.0], dtype=torch.float64)
    before = t_new.clone()
    resample(demo, t_new)
    assert torch.equal(t_new, before)  # identity: the input is not written
    with pytest.raises(ValueError, match=r"t_new must lie within"):
        resample(demo, [0.0, 1.01])
    with pytest.raises(ValueError, match=r"t_new must lie within"):
        resample(demo, [-0.01, 0.5])
    with pytest.raises(ValueError, match="t_new"):
        resample(demo, [0.5, 0.2])
    with pytest.raises(ValueError, match="t_new"):
        resample(demo, [[0.5, 0.6]])
    with pytest.raises(ValueError, match="t_new"):
        resample(demo, [0.5, float("nan")])
    with pytest.raises(TypeError, match="demo"):
        resample(y, t_new)
    assert resample(demo.to(torch.float32), t_new).y.dtype == torch.float32


def test_resample_pose_slerp():
    axis = torch.tensor([1.0, 2.0, -0.5], dtype=torch.float64)
    axis = axis / axis.norm()
    angles = torch.tensor([0.0, 0.4, 1.4, 1.5], dtype=torch.float64)
    q = quaternion_exp(angles[:, None] * axis)
    t = torch.tensor([0.0, 1.0, 2.0, 4.0], dtype=torch.float64)
    position = torch.stack([t, 2 * t, -t], -1)
    demo = tp.PoseDemonstration(t, position, q)
    t_new = torch.linspace(0, 4, 33, dtype=torch.float64)
    out = resample_pose(demo, t_new)
    # slerp of unit quaternions and linear interpolation of positions: a few roundings of each one's size
    torch.testing.assert_close(out.quaternion.norm(dim=-1), torch.ones(33, dtype=torch.float64), rtol=0, atol=rounding_tol(1.0, n=8))
    torch.testing.assert_close(out.position, torch.stack([t_new, 2 * t_new, -t_new], -1), rtol=0, atol=rounding_tol(out.position, n=8))
    # one fixed axis: slerp is linear in the angle between neighbours (piecewise-linear angle)
    expected_angle = torch.from_numpy(np.interp(t_new.numpy(), t.numpy(), angles.numpy()))
    expected = quaternion_exp(expected_angle[:, None] * axis)
    assert float(geodesic_distance(out.quaternion, expected).max()) < rounding_tol(angles.max(), n=8)  # a few roundings of the angle
    # end points: the originals
    at_samples = resample_pose(demo, t).quaternion
    assert float((at_samples - demo.quaternion).abs().max()) < rounding_tol(1.0, n=2)  # the samples themselves, renormalised


def test_resample_pose_real_data(shared_data):
    demo = tp.data.load_pose_csv(shared_data / "adam" / "Libro1.csv")
    t_new = torch.linspace(0, float(demo.t[-1]), 400, dtype=torch.float64)
    out = resample_pose(demo, t_new)
    torch.testing.assert_close(out.quaternion.norm(dim=-1), torch.ones(400, dtype=torch.float64), rtol=0, atol=rounding_tol(1.0, n=8))  # unit
    dots = (out.quaternion[1:] * out.quaternion[:-1]).sum(-1)
    assert float(dots.min()) > 0.99
    with pytest.raises(TypeError, match="demo"):
        resample_pose(demo.positions(), t_new)


# --- exact DTW -------------------------------------------------------------------------------


def test_dtw_small_closed_forms():
    path, distance = dtw_path([1.0, 2.0, 3.0], [1.0, 2.0, 2.0, 3.0])
    assert path.tolist() == [[0, 0], [1, 1], [1, 2], [2, 3]] and distance == 0.0
    path, distance = dtw_path([1.0, 2.0, 3.0], [1.0, 2.0, 2.0, 3.0, 4.0])
    assert distance == 1.0
    assert path.dtype == torch.int64
    path, distance = dtw_path([[0.0, 0.0]], [[3.0, 4.0], [0.0, 0.0]])
    assert path.tolist() == [[0, 0], [0, 1]] and distance == 5.0


def test_dtw_matches_a_plain_dynamic_programme():
    rng = np.random.default_rng(3)
    for trial in range(12):
        n, m, dim = int(rng.integers(1, 25)), int(rng.integers(1, 25)), int(rng.integers(1, 4))
        x, y = rng.standard_normal((n, dim)), rng.standard_normal((m, dim))
        radius = None if trial % 2 == 0 else int(rng.integers(1, max(n, m) + 1))
        window = None if radius is None else radius / max(n, m)
        path, distance = dtw_path(x, y, window=window)
        # the same n + m squared-distance terms (of unit-variance data) summed in another order
        sums = rounding_tol(n=n + m, paths=2)
        assert distance == pytest.approx(_reference_dtw(x, y, radius), rel=sums, abs=sums)
        p = path.numpy()
        assert p[0].tolist() == [0, 0] and p[-1].tolist() == [n - 1, m - 1]
        steps = np.diff(p, axis=0)
        assert np.all((steps >= 0) & (steps <= 1)) and np.all(steps.sum(1) >= 1)
        assert _path_cost(x, y, p) == pytest.approx(distance, rel=sums, abs=sums)  # as above


def test_dtw_matches_tslearn():
    metrics = pytest.importorskip("tslearn.metrics")
    rng = np.random.default_rng(0)
    cases = []
    for trial in range(30):
        n, m, dim = int(rng.integers(1, 40)), int(rng.integers(1, 40)), int(rng.integers(1, 4))
        x, y = rng.standard_normal((n, dim)), rng.standard_normal((m, dim))
        if trial % 3 == 0:  # integer data: many ties in the traceback
            x, y = np.round(x), np.round(y)
        radius = None if trial % 2 == 0 else int(rng.integers(1, max(n, m) + 1))
        cases.append((x, y, radius))
    x = np.cumsum(rng.standard_normal((300, 2)), 0)
    cases.append((x, x[::2] + 0.1 * rng.standard_normal((150, 2)), None))
    cases.append((x, x[::2], 30))
    for x, y, radius in cases:
        window = None if radius is None else radius / max(len(x), len(y))
        path, distance = dtw_path(x, y, window=window)
        # tslearn with an int radius of max(N, M) is unconstrained: one JIT signature for all cases
        expected_path, expected = metrics.dtw_path(
            x, y, global_constraint="sakoe_chiba", sakoe_chiba_radius=radius or max(len(x), len(y))
        )
        assert path.tolist() == [list(p) for p in expected_path]
        assert distance == expected
        path_t, distance_t = dtw_path(x, y, window=window, backend="tslearn")
        assert torch.equal(path_t, path) and distance_t == distance  # per cell the same IEEE ops in tslearn's order, no reductions: bit for bit


def test_dtw_band_limits_the_path():
    rng = np.random.default_rng(5)
    x, y = rng.standard_normal((60, 2)), rng.standard_normal((60, 2))
    path, banded = dtw_path(x, y, window=0.05)  # radius ceil(0.05 * 60) = 3
    assert int((path[:, 0] - path[:, 1]).abs().max()) <= 3
    _, free = dtw_path(x, y)
    assert banded >= free
    with pytest.raises(ValueError, match="window"):
        dtw_path(x, y, window=0.0)
    with pytest.raises(ValueError, match="window"):
        dtw_path(x, y, window=1.5)
    with pytest.raises(TypeError, match="window"):
        dtw_path(x, y, window="wide")
    with pytest.raises(ValueError, match="backend"):
        dtw_path(x, y, backend="cuda")
    with pytest.raises(ValueError, match="same dimension"):
        dtw_path(x, y[:, :1])
    with pytest.raises(ValueError, match="x"):
        dtw_path(np.full((3, 2), np.nan), y)


def test_dtw_distances_matrix():
    rng = np.random.default_rng(7)
    series = [rng.standard_normal((int(n), 2)) for n in (20, 31, 17, 25)]
    matrix = dtw_distances(series)
    assert matrix.shape == (4, 4) and matrix.dtype == torch.float64
    assert torch.equal(matrix, matrix.T) and bool((matrix.diagonal() == 0).all())  # dtw(a, b) and dtw(b, a) add the same costs in the same order (mins are exact)
    for a in range(4):
        for b in range(a + 1, 4):
            sums = rounding_tol(n=len(series[a]) + len(series[b]), paths=2)  # the same terms in another order
            assert float(matrix[a, b]) == pytest.approx(_reference_dtw(series[a], series[b]), rel=sums)
    with pytest.raises(ValueError, match=r"series\[1\]"):
        dtw_distances([series[0], series[1][:, :1]])
    with pytest.raises(ValueError, match="series"):
        dtw_distances([])


# --- alignment --------------------------------------------------------------------------------


def _shape(s: torch.Tensor) -> torch.Tensor:
    """A smooth 2-D curve of the phase s in [0, 1]."""
    return torch.stack([torch.sin(2 * math.pi * s) + s, torch.cos(3 * math.pi * s) * (1 - 0.5 * s)], -1)


def test_align_undoes_a_known_time_warp():
    n = 400
    t_a = torch.linspace(0, 2.0, n, dtype=torch.float64)
    a = tp.Demonstration(t_a, _shape(t_a / 2.0))
    # the same movement executed slower (3 s) and with a non-linear, monotone warp of the phase
    t_b = torch.linspace(0, 3.0, 500, dtype=torch.float64)
    u = t_b / 3.0
    phase = u + 0.1 * torch.sin(2 * math.pi * u)  # d phase / du = 1 + 0.63 cos(2 pi u) > 0
    assert bool((torch.diff(phase) > 0).all())
    b = tp.Demonstration(t_b, _shape(phase))
    before = b.y.clone()
    aligned, info = align([a, b], reference=0, return_alignment=True)
    assert torch.equal(b.y, before)  # identity: the input is not written
    assert isinstance(info, DTWAlignment) and info.reference == 0
    assert torch.equal(aligned[0].t, aligned[1].t)  # one grid for all: copies
    # the reference resampled onto its own times: interpolation roundings of the times' and values' size
    torch.testing.assert_close(aligned[0].t, t_a, rtol=0, atol=rounding_tol(t_a, n=4))
    torch.testing.assert_close(aligned[0].y, a.y, rtol=0, atol=rounding_tol(a.y, n=8))
    error = float((aligned[1].y - a.y).norm(dim=-1).max())
    naive = float((resample(b, t_a * 1.5).y - a.y).norm(dim=-1).max())
    step = float((a.y[1:] - a.y[:-1]).norm(dim=-1).max())
    assert error < step  # within one sample spacing of the curve
    assert naive > 10 * error
    # the paths in the alignment map the reference's samples onto b's
    assert info.paths[0].tolist() == [[i, i] for i in range(n)]
    assert info.paths[1][0].tolist() == [0, 0] and info.paths[1][-1].tolist() == [n - 1, 499]
    assert float(info.distances[0]) == 0.0 and float(info.distances[1]) > 0


def test_align_medoid_and_common_grid(monkeypatch):
    scales = [1.3, 1.0, 1.15, 1.05]
    demos = []
    for k, s in enumerate(scales):
        t = torch.linspace(0, 1, 170 + 20 * k, dtype=torch.float64)
        demos.append(tp.Demonstration(t * (1 + 0.1 * k), s * _shape(t)))
    aligned, info = align(demos, n_samples=150, return_alignment=True)
    # batched paths of different lengths agree with one-pair DTW, also when split into chunks
    # (the budget lives in torchpwlfd.data.dtw, where the batched paths are computed)
    monkeypatch.setattr(importlib.import_module("torchpwlfd.data.dtw"), "_PATH_MEMORY_BYTES", 1)
    _, chunked = align(demos, n_samples=150, return_alignment=True)
    ref = demos[info.reference]
    for k, demo in enumerate(demos):
        if k != info.reference:
            path, distance = dtw_path(ref.y, demo.y)
            assert torch.equal(info.paths[k], path) and torch.equal(chunked.paths[k], path)  # integer paths of the same ops on the same data
            assert float(info.distances[k]) == distance
    pairwise = info.pairwise.numpy()
    assert info.reference == int(np.argmin(pairwise.sum(1)))
    assert info.reference in (2, 3)  # one of the middle amplitudes
    np.testing.assert_array_equal(info.distances.numpy(), pairwise[info.reference])
    grid = aligned[0].t
    for demo in aligned:
        assert torch.equal(demo.t, grid) and demo.y.shape == (150, 2)  # one grid for all: copies
    steps = torch.diff(grid)
    # a linspace's steps: differences of times of size |t|, each rounded
    torch.testing.assert_close(steps, torch.full_like(steps, float(steps.mean())), rtol=0, atol=rounding_tol(grid, n=4, paths=2))
    assert float(grid[0]) == float(ref.t[0]) and float(grid[-1]) == float(ref.t[-1])
    explicit = align(demos, reference=1)
    assert float(explicit[0].t[-1]) == float(demos[1].t[-1]) and explicit[0].n_samples == 190


def test_align_tslearn_backend_is_identical():
    pytest.importorskip("tslearn")
    demos = tp.data.load_lasa("Sine", n_demos=3)
    fast, info = align(demos, window=0.2, return_alignment=True)
    slow, info_t = align(demos, window=0.2, backend="tslearn", return_alignment=True)
    assert info.reference == info_t.reference
    for a, b in zip(fast, slow):
        assert torch.equal(a.y, b.y) and torch.equal(a.t, b.t)  # same paths (bit for bit, above), then the same resampling ops
    for p, q in zip(info.paths, info_t.paths):
        assert torch.equal(p, q)  # DTW per cell: the same IEEE ops in tslearn's order, no reductions


def test_align_lasa_reduces_spread():
    # (its speed is a benchmark's business, not an assertion: timings on a shared machine are noise)
    demos = tp.data.load_lasa("heee")
    before = [d.y.clone() for d in demos]
    aligned, info = align(demos, return_alignment=True)
    for d, y in zip(demos, before):
        assert torch.equal(d.y, y)  # identity: the inputs are not written
    assert len(aligned) == 7 and all(torch.equal(d.t, aligned[0].t) for d in aligned)  # one grid for all: copies
    assert aligned[0].n_samples == 1000
    assert info.pairwise.shape == (7, 7)
    # phase-normalised resampling (same fraction of each duration) vs DTW
    phase = torch.linspace(0, 1, 1000, dtype=torch.float64)
    naive = torch.stack([resample(d, d.t[0] + phase * d.duration).y for d in demos])
    warped = torch.stack([d.y for d in aligned])
    assert float(warped.std(0).mean()) < 0.7 * float(naive.std(0).mean())


def test_align_single_and_two_demos():
    t = torch.tensor([0.0, 0.1, 0.3, 0.6, 1.0], dtype=torch.float64)
    y = torch.stack([t, t**2], -1)
    (one,) = align([tp.Demonstration(t, y)])
    torch.testing.assert_close(one.t, torch.linspace(0, 1, 5, dtype=torch.float64), rtol=0, atol=rounding_tol(1.0, n=2))  # two linspaces
    torch.testing.assert_close(one.y, resample(tp.Demonstration(t, y), one.t).y, rtol=0, atol=0)
    two, info = align([tp.Demonstration(t, y), tp.Demonstration(t * 2, y)], return_alignment=True)
    assert info.reference == 0 and info.pairwise is None
    torch.testing.assert_close(two[1].y, two[0].y, rtol=0, atol=rounding_tol(two[0].y, n=4))  # time-scaled copy, interpolated


def test_align_dtype_and_errors():
    t = torch.linspace(0, 1, 30)
    d32 = tp.Demonstration(t, _shape(t))
    out = align([d32, d32])
    assert out[0].y.dtype == torch.float32 and out[0].t.dtype == torch.float32
    mixed = align([d32, d32.to(torch.float64)])
    assert mixed[0].y.dtype == torch.float64
    d3 = tp.Demonstration(t, torch.zeros(30, 3))
    with pytest.raises(ValueError, match=r"demos\[1\] has dimension D=3"):
        align([d32, d3])
    with pytest.raises(ValueError, match="demos"):
        align([])
    with pytest.raises(TypeError, match="demos"):
        align(d32)
    with pytest.raises(TypeError, match=r"demos\[0\]"):
        align([_shape(t)])
    pose = tp.PoseDemonstration(t, torch.zeros(30, 3), torch.tensor([0.0, 0.0, 0.0, 1.0]).repeat(30, 1))
    with pytest.raises(TypeError, match="positions"):
        align([pose])
    with pytest.raises(ValueError, match="reference"):
        align([d32, d32], reference=2)
    with pytest.raises(ValueError, match="reference"):
        align([d32, d32], reference="mean")
    with pytest.raises(TypeError, match="reference"):
        align([d32, d32], reference=1.0)
    with pytest.raises(ValueError, match="n_samples"):
        align([d32, d32], n_samples=1)
    with pytest.raises(TypeError, match="n_samples"):
        align([d32, d32], n_samples=10.0)
    with pytest.raises(ValueError, match="window"):
        align([d32, d32], window=-0.1)
    with pytest.raises(ValueError, match="backend"):
        align([d32, d32], backend="torch")
    with pytest.raises(ValueError, match=r"demos\[0\] has 1 sample"):
        align([tp.Demonstration([0.0], [[1.0, 2.0]])])


def test_align_on_cuda_follows_the_device():
    device = cuda_or_skip()
    demos = [d.to(device) for d in tp.data.load_lasa("heee", n_demos=3)]
    aligned = align(demos)
    cpu = align([d.to("cpu") for d in demos])
    for a, b in zip(aligned, cpu):
        assert a.y.device.type == "cuda" and a.t.device.type == "cuda"
        # another device's rounding of the interpolation (a few eps of |y| ~ 1e2): both devices' bounds
        torch.testing.assert_close(a.y.cpu(), b.y, rtol=0, atol=rounding_tol(b.y, n=8, paths=2))
    out = resample_pose(
        tp.PoseDemonstration(demos[0].t, torch.zeros(1000, 3, device=device, dtype=torch.float64),
                             torch.tensor([0.0, 0.0, 0.0, 1.0], device=device, dtype=torch.float64).repeat(1000, 1)),
        demos[0].t[:10],
    )
    assert out.quaternion.device.type == "cuda"
