"""Resampling and dynamic-time-warping (DTW) alignment of demonstrations onto one clock.

Several demonstrations of one movement are executed at different speeds; per-time statistics
(:mod:`torchpwlfd.noise`) are meaningful only once they share a clock. :func:`align` warps every
demonstration onto a reference one by DTW, then resamples all of them onto one uniform grid.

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
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
import torch

from torchpwlfd._validation import as_float_tensor, check_times
from torchpwlfd.data.demonstration import Demonstration, PoseDemonstration

__all__ = ["resample", "resample_pose", "align", "dtw_path", "dtw_distances", "DTWAlignment"]

_BACKENDS = ("numpy", "tslearn")
# Bytes of traceback flags a batch of DTW paths may hold at once (2 bytes per cell and pair).
_PATH_MEMORY_BYTES = 256 * 2**20


# --------------------------------------------------------------------------------------------
# Resampling
# --------------------------------------------------------------------------------------------


def _check_new_times(t_new: Any, t: torch.Tensor, name: str = "t_new") -> torch.Tensor:
    t_new = as_float_tensor(t_new, name, dtype=t.dtype, device=t.device)
    check_times(t_new, name)
    if bool(t_new[0] < t[0]) or bool(t_new[-1] > t[-1]):
        raise ValueError(
            f"{name} must lie within the demonstration's time range [{float(t[0])}, {float(t[-1])}] s, "
            f"got [{float(t_new[0])}, {float(t_new[-1])}] s (no extrapolation)"
        )
    return t_new


def _intervals(t: torch.Tensor, t_new: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Left neighbour index `(T,)` and weight `(T,)` in [0, 1] of each new time in ``t``."""
    if t.shape[0] == 1:
        return torch.zeros_like(t_new, dtype=torch.long), torch.zeros_like(t_new)
    index = (torch.searchsorted(t, t_new, right=True) - 1).clamp(0, t.shape[0] - 2)
    weight = (t_new - t[index]) / (t[index + 1] - t[index])
    return index, weight.clamp(0, 1)


def _interpolate(y: torch.Tensor, index: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    if y.shape[0] == 1:
        return y[index]
    w = weight.unsqueeze(-1)
    # (1 - w) a + w b returns a and b exactly at w = 0 and w = 1 (a + w (b - a) would not).
    return (1 - w) * y[index] + w * y[index + 1]


def resample(demo: Demonstration, t_new: Any) -> Demonstration:
    """Resample a demonstration at new times by linear interpolation.

    ``y(t) = (1 - w) y_j + w y_{j+1}``, ``w = (t - t_j) / (t_{j+1} - t_j)`` for ``t_j <= t <= t_{j+1}``;
    at an original sample time the original sample is returned exactly.

    Args:
        demo: the demonstration, ``t (N,)`` s, ``y (N, D)``.
        t_new: `(T,)` new times in seconds, strictly increasing, within ``[t_0, t_{N-1}]``.

    Returns:
        A new :class:`Demonstration` with ``t (T,)`` and ``y (T, D)`` in ``demo``'s dtype and device.

    Raises:
        TypeError: ``demo`` is not a :class:`Demonstration`, ``t_new`` is not numeric.
        ValueError: ``t_new`` is not 1-D, not strictly increasing, not finite, or leaves the
            demonstration's time range.
    """
    if not isinstance(demo, Demonstration):
        raise TypeError(f"demo must be a Demonstration, got {type(demo).__name__}")
    t_new = _check_new_times(t_new, demo.t)
    index, weight = _intervals(demo.t, t_new)
    return Demonstration(t_new, _interpolate(demo.y, index, weight), names=demo.names)


def resample_pose(demo: PoseDemonstration, t_new: Any) -> PoseDemonstration:
    """Resample a pose demonstration: positions linearly, orientations by slerp.

    Between neighbours ``q_j, q_{j+1}`` (sign-continuous, so the short arc is taken)
    ``q(t) = q_j exp(w log(q_j^-1 q_{j+1}))`` with the same ``w`` as :func:`resample`; the result
    is renormalised to unit length.

    Args:
        demo: the pose demonstration.
        t_new: `(T,)` new times in seconds, strictly increasing, within the demonstration's range.

    Returns:
        A new :class:`PoseDemonstration`: ``t (T,)``, ``position (T, 3)`` m, ``quaternion (T, 4)``
        unit xyzw.

    Raises:
        TypeError: ``demo`` is not a :class:`PoseDemonstration`.
        ValueError: bad ``t_new`` (as in :func:`resample`).
    """
    from torchpwlfd.orientation import compose_rotation_vector, relative_rotation_vector

    if not isinstance(demo, PoseDemonstration):
        raise TypeError(f"demo must be a PoseDemonstration, got {type(demo).__name__}")
    t_new = _check_new_times(t_new, demo.t)
    index, weight = _intervals(demo.t, t_new)
    position = _interpolate(demo.position, index, weight)
    q = demo.quaternion
    if q.shape[0] == 1:
        quaternion = q[index]
    else:
        step = relative_rotation_vector(q[index], q[index + 1])
        quaternion = compose_rotation_vector(q[index], weight.unsqueeze(-1) * step)
        quaternion = quaternion / quaternion.norm(dim=-1, keepdim=True)
    return PoseDemonstration(t_new, position, quaternion)


# --------------------------------------------------------------------------------------------
# Exact DTW along anti-diagonals
# --------------------------------------------------------------------------------------------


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


# --------------------------------------------------------------------------------------------
# Alignment
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class DTWAlignment:
    """How :func:`align` matched the demonstrations.

    Attributes:
        reference: index of the reference demonstration.
        paths: one `(L_k, 2)` int64 tensor per demonstration: pairs ``(i, j)`` matching reference
            sample ``i`` with sample ``j`` of demonstration ``k``; the reference's own path is the
            diagonal ``(i, i)``.
        distances: `(K,)` float64 DTW distance of each demonstration to the reference (0 for it).
        pairwise: `(K, K)` float64 DTW distances of all pairs when the reference was chosen as the
            medoid, else ``None``.
    """

    reference: int
    paths: tuple[torch.Tensor, ...]
    distances: torch.Tensor
    pairwise: torch.Tensor | None


def _check_demos(demos: Any) -> list[Demonstration]:
    if isinstance(demos, (Demonstration, PoseDemonstration)) or not isinstance(demos, Sequence):
        raise TypeError(f"demos must be a list of Demonstration, got {type(demos).__name__}")
    if len(demos) == 0:
        raise ValueError("demos must hold at least one demonstration")
    for k, demo in enumerate(demos):
        if isinstance(demo, PoseDemonstration):
            raise TypeError(
                f"demos[{k}] is a PoseDemonstration; align its positions (demo.positions()) "
                "or pass Demonstration objects"
            )
        if not isinstance(demo, Demonstration):
            raise TypeError(f"demos[{k}] must be a Demonstration, got {type(demo).__name__}")
        if demo.n_samples < 2:
            raise ValueError(f"demos[{k}] has {demo.n_samples} sample; alignment needs at least 2 per demonstration")
        if demo.dim != demos[0].dim:
            raise ValueError(f"demos[{k}] has dimension D={demo.dim} but demos[0] has D={demos[0].dim}")
        if demo.y.device != demos[0].y.device:
            raise ValueError(f"demos[{k}] is on {demo.y.device} but demos[0] is on {demos[0].y.device}")
    return list(demos)


def align(
    demos: Sequence[Demonstration],
    reference: int | str = "medoid",
    n_samples: int | None = None,
    window: float | None = None,
    *,
    backend: str = "numpy",
    return_alignment: bool = False,
) -> list[Demonstration] | tuple[list[Demonstration], DTWAlignment]:
    """Bring demonstrations onto one common clock by DTW against a reference.

    1. Reference: ``demos[reference]``, or the medoid (least sum of DTW distances to the others;
       the lowest index on ties).
    2. Each demonstration ``k`` is matched to the reference by exact DTW (:func:`dtw_path`) on its
       raw samples ``y`` (so every dimension counts in its own units), and mapped onto the
       reference's clock: ``y_k'(t_ref_i) = mean{y_kj : (i, j) on the path}``.
    3. All are resampled linearly onto one uniform grid
       ``linspace(t_ref[0], t_ref[-1], n_samples)`` (the reference's time span).

    A single demonstration is not warped: it is returned resampled onto the uniform grid over its
    own time span (with its own length by default), so the output is always uniform in time.

    Args:
        demos: `K` demonstrations, same dimension ``D``, same device, at least 2 samples each.
        reference: index of the reference demonstration, or ``"medoid"``.
        n_samples: number of grid points (>= 2); default: the reference's number of samples.
        window: Sakoe-Chiba band, a fraction in (0, 1] of the longer series' length (see
            :func:`dtw_path`); ``None``: unconstrained DTW.
        backend: ``"numpy"`` (exact, no compile time) or ``"tslearn"`` (same result).
        return_alignment: also return the :class:`DTWAlignment` (reference, paths, distances).

    Returns:
        `K` new demonstrations, in input order, with ``t (n_samples,)`` equal values for all and
        ``y (n_samples, D)``; the dtype is the promoted dtype of the inputs, the device theirs.
        With ``return_alignment``: ``(demos, alignment)``.

    Raises:
        TypeError: ``demos`` is not a list of :class:`Demonstration`; bad argument types.
        ValueError: no demonstrations, different ``D`` or devices, a demonstration with one
            sample, ``reference`` out of range or unknown, ``n_samples < 2``, ``window`` outside
            (0, 1], unknown ``backend``.
    """
    demos, window, backend = _check_align_args(demos, reference, n_samples, window, backend)
    dtype = _promoted_dtype(demos)
    arrays = [demo.y.detach().to(device="cpu", dtype=torch.float64).numpy() for demo in demos]
    ref, pairwise = _choose_reference(arrays, reference, window, backend)
    distances, paths = _match_to_reference(arrays, ref, demos[ref].n_samples, window, backend)
    aligned = _warp_onto_grid(demos, paths, ref, n_samples, dtype)
    if not return_alignment:
        return aligned
    return aligned, _alignment_record(ref, paths, distances, pairwise)


def _check_align_args(
    demos: Any, reference: Any, n_samples: Any, window: Any, backend: Any
) -> tuple[list[Demonstration], float | None, str]:
    demos = _check_demos(demos)
    window = _check_window(window)
    backend = _check_backend(backend)
    count = len(demos)
    if isinstance(reference, str):
        if reference != "medoid":
            raise ValueError(f"reference must be an index in 0..{count - 1} or 'medoid', got {reference!r}")
    elif isinstance(reference, bool) or not isinstance(reference, (int, np.integer)):
        raise TypeError(f"reference must be an int or 'medoid', got {type(reference).__name__}")
    elif not 0 <= int(reference) < count:
        raise ValueError(f"reference must be an index in 0..{count - 1} or 'medoid', got {reference}")
    if n_samples is not None:
        if isinstance(n_samples, bool) or not isinstance(n_samples, (int, np.integer)):
            raise TypeError(f"n_samples must be an int or None, got {type(n_samples).__name__}")
        if n_samples < 2:
            raise ValueError(f"n_samples must be at least 2, got {n_samples}")
    return demos, window, backend


def _promoted_dtype(demos: list[Demonstration]) -> torch.dtype:
    dtype = demos[0].y.dtype
    for demo in demos[1:]:
        dtype = torch.promote_types(dtype, demo.y.dtype)
    return dtype


def _choose_reference(
    arrays: list[np.ndarray], reference: int | str, window: float | None, backend: str
) -> tuple[int, np.ndarray | None]:
    """The reference index and, when it was chosen as the medoid of more than two, the pairwise distances."""
    if reference != "medoid":
        return int(reference), None
    if len(arrays) > 2:
        pairwise = _pairwise(arrays, window, backend)
        return int(np.argmin(pairwise.sum(axis=1))), pairwise
    # With one or two demonstrations every one is a medoid: take the first.
    return 0, None


def _match_to_reference(
    arrays: list[np.ndarray], ref: int, n_ref: int, window: float | None, backend: str
) -> tuple[np.ndarray, list[np.ndarray]]:
    """DTW distance and path of every series to the reference (the reference's own: 0, diagonal)."""
    count = len(arrays)
    others = [k for k in range(count) if k != ref]
    distances = np.zeros(count)
    paths: list[np.ndarray] = [None] * count  # type: ignore[list-item]
    paths[ref] = np.stack([np.arange(n_ref), np.arange(n_ref)], axis=1)
    if others:
        d, p = _dtw_pairs([arrays[ref]] * len(others), [arrays[k] for k in others], window, True, backend)
        for k, dk, pk in zip(others, d, p):
            distances[k], paths[k] = dk, pk
    return distances, paths


def _warp_onto_grid(
    demos: list[Demonstration], paths: list[np.ndarray], ref: int, n_samples: int | None, dtype: torch.dtype
) -> list[Demonstration]:
    """Map every demonstration onto the reference's clock along its path, then onto the uniform grid."""
    device = demos[0].y.device
    n_ref = demos[ref].n_samples
    t_ref = demos[ref].t.to(dtype)
    grid = torch.linspace(float(t_ref[0]), float(t_ref[-1]), n_samples or n_ref, dtype=dtype, device=device)
    grid[0], grid[-1] = t_ref[0], t_ref[-1]
    index, weight = _intervals(t_ref, grid)
    aligned = []
    for k, demo in enumerate(demos):
        y = demo.y.to(dtype)
        if k == ref:
            warped = y
        else:
            path = torch.from_numpy(paths[k]).to(device)
            total = torch.zeros(n_ref, demo.dim, dtype=dtype, device=device)
            total.index_add_(0, path[:, 0], y[path[:, 1]])
            matches = torch.bincount(path[:, 0], minlength=n_ref).to(dtype)
            warped = total / matches.unsqueeze(-1)
        aligned.append(Demonstration(grid, _interpolate(warped, index, weight), names=demo.names))
    return aligned


def _alignment_record(
    ref: int, paths: list[np.ndarray], distances: np.ndarray, pairwise: np.ndarray | None
) -> DTWAlignment:
    return DTWAlignment(
        reference=ref,
        paths=tuple(torch.from_numpy(p) for p in paths),
        distances=torch.from_numpy(distances),
        pairwise=None if pairwise is None else torch.from_numpy(pairwise),
    )
