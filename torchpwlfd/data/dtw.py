"""Exact dynamic time warping (DTW) of series, batched over pairs, by numpy (or tslearn).

DTW here is exact and follows ``tslearn.metrics.dtw_path`` to the bit: squared Euclidean local
cost, steps (1, 0), (0, 1), (1, 1), distance ``sqrt`` of the accumulated cost,
``DTW(x, y) = sqrt(min_path sum_{(i, j) in path} |x_i - y_j|^2)``, the same tie-break when tracing
the path back, and the same Sakoe-Chiba band. It is computed by numpy along anti-diagonals (every
cell of one anti-diagonal depends only on the two before), batched over pairs of demonstrations,
instead of by tslearn, because tslearn's numba functions are compiled on every fresh process
(``@njit`` without ``cache=True``) and ``import tslearn`` alone loads numba and scikit-learn.
``backend="tslearn"`` calls tslearn instead (``pip install tslearn``), e.g. to cross-check.

Measured on the 2-core development machine while other jobs ran (load average 3-4), 7 LASA
``heee`` demonstrations x 1000 samples x 2 dimensions, medoid reference (21 DTW distances, then
6 DTW paths), with::

    python -c "import time, torchpwlfd as tp; d = tp.data.load_lasa('heee'); \\
    w0, c0 = time.perf_counter(), time.process_time(); tp.data.align(d); \\
    w1, c1 = time.perf_counter(), time.process_time(); tp.data.align(d); \\
    w2, c2 = time.perf_counter(), time.process_time(); print(w1 - w0, c1 - c0, w2 - w1, c2 - c1)"

- numpy backend (default): first call in a fresh process (this module's import included)
  0.27-0.63 s wall, 0.27-0.43 s CPU; warm call the same, 0.30-0.69 s wall, 0.27-0.44 s CPU:
  there is nothing to compile.
- tslearn 0.10 (numba 0.68), same machine: ``from tslearn.metrics import dtw_path`` 2.7-3.0 s,
  the first ``dtw_path`` call on two `(1000, 2)` series 6.2-6.7 s (JIT compilation), then 8 ms per
  pair. ``align(d, backend="tslearn")`` (the command above with that argument): first call
  8.2 s, warm 0.22 s. Seconds of compilation per process, against a 2 s budget for a whole fit.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np
import torch

from torchpwlfd._validation import as_float_tensor
from torchpwlfd.data.demonstration import Demonstration

__all__ = ["dtw_path", "dtw_distances"]

_BACKENDS = ("numpy", "tslearn")
# Bytes of traceback flags a batch of DTW paths may hold at once (2 bytes per cell and pair).
_PATH_MEMORY_BYTES = 256 * 2**20


def _band_radius(window: float | None, n: int, m: int) -> int | None:
    """Sakoe-Chiba radius in samples: ``ceil(window * max(n, m))``, at least 1; None: no band."""
    if window is None:
        return None
    # round() first: 3 / 7 * 7 is 3.0000000000000004, whose ceil would widen the band by one.
    return max(1, math.ceil(round(window * max(n, m), 9)))


def _dtw_batch(
    xs: Sequence[np.ndarray],
    ys: Sequence[np.ndarray],
    radii: Sequence[int | None],
    with_paths: bool,
) -> tuple[np.ndarray, list[np.ndarray] | None]:
    """Exact DTW of the pairs ``(xs[b], ys[b])``, all at once.

    The accumulated cost ``A[i, j] = |x_i - y_j|^2 + min(A[i-1, j], A[i, j-1], A[i-1, j-1])`` is
    swept along anti-diagonals ``k = i + j``, each stored by its row index ``i`` (offset by one,
    so column 0 stands for ``i = -1``): ``A[i-1, j]`` and ``A[i, j-1]`` lie on diagonal ``k - 1``
    at ``i`` and ``i + 1``, ``A[i-1, j-1]`` on ``k - 2`` at ``i``. ``y`` is stored reversed, so the
    ``y_{k-i}`` of one diagonal form one contiguous slice. Padding: ``x`` with +inf and ``y`` with
    -inf, so every cell outside a pair's own lengths costs +inf (never NaN).

    Returns:
        ``distances (B,)`` and, with ``with_paths``, the paths as `(L_b, 2)` int64 arrays of
        ``(i, j)`` from ``(0, 0)`` to ``(n_b - 1, m_b - 1)``.
    """
    nx, ny, x_pad, y_pad = _pad_pairs(xs, ys)
    band = _band_limits(radii, nx, ny)
    squared, not_diagonal, left_better = _sweep_diagonals(x_pad, y_pad, nx, ny, band, with_paths)
    distances = np.sqrt(squared)
    if not with_paths:
        return distances, None
    paths = [
        _traceback(not_diagonal[:, b, :], left_better[:, b, :], int(nx[b]) - 1, int(ny[b]) - 1)
        for b in range(len(xs))
    ]
    return distances, paths


def _pad_pairs(
    xs: Sequence[np.ndarray], ys: Sequence[np.ndarray]
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Lengths ``nx, ny (B,)`` and the padded ``x (D, B, n)`` and reversed ``y (D, B, 2n + m)``."""
    batch = len(xs)
    nx = np.array([x.shape[0] for x in xs])
    ny = np.array([y.shape[0] for y in ys])
    n, m, dim = int(nx.max()), int(ny.max()), xs[0].shape[1]
    x_pad = np.full((dim, batch, n), np.inf)
    y_pad = np.full((dim, batch, 2 * n + m), -np.inf)  # y_pad[:, b, n + r] = y_b[m - 1 - r]
    for b in range(batch):
        x_pad[:, b, : nx[b]] = xs[b].T
        y_pad[:, b, n + m - ny[b] : n + m] = ys[b][::-1].T
    return nx, ny, x_pad, y_pad


def _band_limits(
    radii: Sequence[int | None], nx: np.ndarray, ny: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """``(a, c, columns)`` of the Sakoe-Chiba band, or None when no pair has one."""
    if not any(r is not None for r in radii):
        return None
    n, m = int(nx.max()), int(ny.max())
    # tslearn's Sakoe-Chiba mask, per diagonal k: ceil((k - a) / 2) <= i <= floor((k + c) / 2).
    r = np.array([max(n, m) if rb is None else rb for rb in radii])
    width = np.abs(nx - ny) + r
    a = np.where(nx <= ny, width, r)
    c = np.where(nx <= ny, r, width)
    return a, c, np.arange(n)


def _sweep_diagonals(
    x_pad: np.ndarray,
    y_pad: np.ndarray,
    nx: np.ndarray,
    ny: np.ndarray,
    band: tuple[np.ndarray, np.ndarray, np.ndarray] | None,
    with_paths: bool,
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Squared distances ``(B,)`` and, with ``with_paths``, the traceback flags per diagonal."""
    dim, batch, n = x_pad.shape
    m = int(ny.max())
    banded = band is not None
    if banded:
        a, c, columns = band
    n_diagonals = n + m - 1
    previous2, previous1, current, cost, scratch, best = _sweep_buffers(batch, n)
    not_diagonal = left_better = None
    if with_paths:
        not_diagonal = np.zeros((n_diagonals, batch, n), dtype=bool)
        left_better = np.zeros((n_diagonals, batch, n), dtype=bool)
    finishing = _finishing_diagonals(nx, ny)
    distances = np.empty(batch)

    for k in range(n_diagonals):
        lo, hi = max(0, k - m + 1), min(n, k + 1)
        start = n + m - 1 - k
        c_slice, s_slice, b_slice = cost[:, lo:hi], scratch[:, lo:hi], best[:, lo:hi]
        np.subtract(x_pad[0, :, lo:hi], y_pad[0, :, start + lo : start + hi], out=c_slice)
        np.multiply(c_slice, c_slice, out=c_slice)
        for d in range(1, dim):
            np.subtract(x_pad[d, :, lo:hi], y_pad[d, :, start + lo : start + hi], out=s_slice)
            np.multiply(s_slice, s_slice, out=s_slice)
            np.add(c_slice, s_slice, out=c_slice)
        if banded:
            i = columns[lo:hi]
            outside = (i < -((a - k)[:, None] // 2)) | (i > ((k + c)[:, None] // 2))
            c_slice[outside] = np.inf
        up, left, diagonal = previous1[:, lo:hi], previous1[:, lo + 1 : hi + 1], previous2[:, lo:hi]
        np.minimum(up, left, out=b_slice)
        if with_paths:
            # tslearn's traceback: argmin of (diagonal, up, left), first one on ties.
            np.greater(diagonal, b_slice, out=not_diagonal[k, :, lo:hi])
            np.less(left, up, out=left_better[k, :, lo:hi])
        np.minimum(b_slice, diagonal, out=b_slice)
        # The next two diagonals read this one at columns lo..hi+1 only; the buffer is recycled,
        # so the two cells just outside the written range must be reset.
        current[:, lo] = np.inf
        if hi < n:
            current[:, hi + 1] = np.inf
        np.add(c_slice, b_slice, out=current[:, lo + 1 : hi + 1])
        if k in finishing:
            done = np.array(finishing[k])
            distances[done] = current[done, nx[done]]
        previous2, previous1, current = previous1, current, previous2
    return distances, not_diagonal, left_better


def _sweep_buffers(batch: int, n: int) -> tuple[np.ndarray, ...]:
    """Diagonals ``k - 2``, ``k - 1``, ``k`` (``(B, n + 1)``, recycled in turn) and three ``(B, n)`` scratch rows."""
    previous2 = np.full((batch, n + 1), np.inf)
    previous2[:, 0] = 0.0  # the virtual cell (-1, -1)
    previous1 = np.full((batch, n + 1), np.inf)
    current = np.full((batch, n + 1), np.inf)
    return previous2, previous1, current, np.empty((batch, n)), np.empty((batch, n)), np.empty((batch, n))


def _finishing_diagonals(nx: np.ndarray, ny: np.ndarray) -> dict[int, list[int]]:
    """Diagonal -> the pairs whose last cell lies on it."""
    finishing: dict[int, list[int]] = {}
    for b in range(len(nx)):
        finishing.setdefault(int(nx[b] + ny[b] - 2), []).append(b)
    return finishing


def _traceback(flags_d: np.ndarray, flags_l: np.ndarray, i: int, j: int) -> np.ndarray:
    """The warping path of one pair, walked back from its last cell ``(i, j)`` to ``(0, 0)``."""
    steps = [(i, j)]
    while i > 0 or j > 0:
        if i == 0:
            j -= 1
        elif j == 0:
            i -= 1
        elif not flags_d[i + j, i]:
            i -= 1
            j -= 1
        elif flags_l[i + j, i]:
            j -= 1
        else:
            i -= 1
        steps.append((i, j))
    return np.array(steps[::-1], dtype=np.int64)


def _dtw_pairs(
    xs: Sequence[np.ndarray],
    ys: Sequence[np.ndarray],
    window: float | None,
    with_paths: bool,
    backend: str,
) -> tuple[np.ndarray, list[np.ndarray] | None]:
    """DTW of pairs, in batches small enough to keep the traceback flags within memory."""
    radii = [_band_radius(window, x.shape[0], y.shape[0]) for x, y in zip(xs, ys)]
    if backend == "tslearn":
        from tslearn.metrics import dtw_path as tslearn_dtw_path

        distances, paths = [], []
        for x, y, r in zip(xs, ys, radii):
            # An int radius of max(n, m) is no band at all; one signature means one JIT compile.
            radius = max(x.shape[0], y.shape[0]) if r is None else r
            path, distance = tslearn_dtw_path(x, y, global_constraint="sakoe_chiba", sakoe_chiba_radius=radius)
            distances.append(float(distance))
            paths.append(np.asarray(path, dtype=np.int64).reshape(-1, 2))
        return np.array(distances), (paths if with_paths else None)
    if not with_paths:
        return _dtw_batch(xs, ys, radii, False)
    n = max(x.shape[0] for x in xs)
    m = max(y.shape[0] for y in ys)
    per_pair = 2 * (n + m - 1) * n
    chunk = max(1, _PATH_MEMORY_BYTES // per_pair)
    distances, paths = [], []
    for s in range(0, len(xs), chunk):
        d, p = _dtw_batch(xs[s : s + chunk], ys[s : s + chunk], radii[s : s + chunk], True)
        distances.append(d)
        paths.extend(p)
    return np.concatenate(distances), paths


def _check_window(window: Any) -> float | None:
    if window is None:
        return None
    if isinstance(window, bool) or not isinstance(window, (int, float, np.floating, np.integer)):
        raise TypeError(f"window must be a float in (0, 1] or None, got {type(window).__name__}")
    if not (0 < float(window) <= 1):
        raise ValueError(f"window must be a fraction in (0, 1] of the longer series' length, got {window}")
    return float(window)


def _check_backend(backend: Any) -> str:
    if backend not in _BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(_BACKENDS)}, got {backend!r}")
    return backend


def _as_series(value: Any, name: str) -> np.ndarray:
    if isinstance(value, Demonstration):
        value = value.y
    tensor = as_float_tensor(value, name)
    if tensor.dim() == 1:
        tensor = tensor.unsqueeze(-1)
    if tensor.dim() != 2 or tensor.shape[0] == 0 or tensor.shape[1] == 0:
        raise ValueError(f"{name} must have shape (N, D) with N, D >= 1, got {tuple(tensor.shape)}")
    return tensor.detach().to(device="cpu", dtype=torch.float64).numpy()


def dtw_path(x: Any, y: Any, window: float | None = None, backend: str = "numpy") -> tuple[torch.Tensor, float]:
    """Exact DTW between two series: the optimal warping path and the DTW distance.

    Same definition and output as ``tslearn.metrics.dtw_path(x, y)`` (with
    ``global_constraint="sakoe_chiba"`` when ``window`` is given), without its compile time.

    Args:
        x: `(N, D)` (or `(N,)`) series, or a :class:`Demonstration` (its ``y``).
        y: `(M, D)` (or `(M,)`) series of the same ``D``.
        window: Sakoe-Chiba band as a fraction of the longer series: radius
            ``ceil(window * max(N, M))`` samples (at least 1) beyond the length difference.
            ``None``: no band.
        backend: ``"numpy"`` (default) or ``"tslearn"`` (needs tslearn).

    Returns:
        ``path (L, 2)`` int64 pairs ``(i, j)`` matching ``x_i`` with ``y_j``, from ``(0, 0)`` to
        ``(N - 1, M - 1)``, and the distance ``sqrt(sum over the path of |x_i - y_j|^2)`` (units of
        ``y``).

    Raises:
        ValueError: NaN/Inf, empty series, different ``D``, ``window`` outside (0, 1], unknown
            ``backend``.
    """
    xs, ys = _as_series(x, "x"), _as_series(y, "y")
    if xs.shape[1] != ys.shape[1]:
        raise ValueError(f"x and y must have the same dimension D, got {xs.shape[1]} and {ys.shape[1]}")
    distances, paths = _dtw_pairs([xs], [ys], _check_window(window), True, _check_backend(backend))
    return torch.from_numpy(paths[0]), float(distances[0])


def dtw_distances(series: Sequence[Any], window: float | None = None, backend: str = "numpy") -> torch.Tensor:
    """Pairwise DTW distances of `K` series (all `K (K - 1) / 2` pairs in one batch).

    Args:
        series: `K` series `(N_k, D)` or :class:`Demonstration` objects, same ``D``.
        window: Sakoe-Chiba band fraction, as in :func:`dtw_path`.
        backend: ``"numpy"`` or ``"tslearn"``.

    Returns:
        `(K, K)` float64 symmetric matrix, zero diagonal.

    Raises:
        ValueError: no series, different ``D``, bad ``window`` or ``backend``.
    """
    arrays = _as_series_list(series, "series")
    return torch.from_numpy(_pairwise(arrays, _check_window(window), _check_backend(backend)))


def _as_series_list(series: Any, name: str) -> list[np.ndarray]:
    if isinstance(series, (torch.Tensor, np.ndarray, Demonstration)) or not isinstance(series, Sequence):
        raise TypeError(f"{name} must be a list of series or demonstrations, got {type(series).__name__}")
    if len(series) == 0:
        raise ValueError(f"{name} must hold at least one series")
    arrays = [_as_series(s, f"{name}[{k}]") for k, s in enumerate(series)]
    for k, a in enumerate(arrays):
        if a.shape[1] != arrays[0].shape[1]:
            raise ValueError(
                f"{name}[{k}] has dimension D={a.shape[1]} but {name}[0] has D={arrays[0].shape[1]}"
            )
    return arrays


def _pairwise(arrays: list[np.ndarray], window: float | None, backend: str) -> np.ndarray:
    count = len(arrays)
    matrix = np.zeros((count, count))
    pairs = [(a, b) for a in range(count) for b in range(a + 1, count)]
    if pairs:
        distances, _ = _dtw_pairs(
            [arrays[a] for a, _ in pairs], [arrays[b] for _, b in pairs], window, False, backend
        )
        for (a, b), d in zip(pairs, distances):
            matrix[a, b] = matrix[b, a] = d
    return matrix
