"""Resampling and dynamic-time-warping (DTW) alignment of demonstrations onto one clock.

Several demonstrations of one movement are executed at different speeds; per-time statistics
(:mod:`torchpwlfd.noise`) are meaningful only once they share a clock. :func:`align` warps every
demonstration onto a reference one by DTW, then resamples all of them onto one uniform grid.

The DTW itself (exact, numpy, batched over pairs; tslearn as an option) is in
:mod:`torchpwlfd.data.dtw`, the resampling in :mod:`torchpwlfd.data.resampling`; this module
re-exports both.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
import torch

from torchpwlfd.data.demonstration import Demonstration, PoseDemonstration
from torchpwlfd.data.dtw import _check_backend, _check_window, _dtw_pairs, _pairwise, dtw_distances, dtw_path
from torchpwlfd.data.resampling import _interpolate, _intervals, resample, resample_pose

__all__ = ["resample", "resample_pose", "align", "dtw_path", "dtw_distances", "DTWAlignment"]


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
