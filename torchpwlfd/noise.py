"""Envelope, local statistics and the heteroscedastic noise model of aligned demonstrations.

After alignment (:func:`torchpwlfd.data.align`) the `K` demonstrations share one time grid, and at
each time index ``n`` and output dimension ``d`` they form `K` samples ``y_kn,d``:

1. :func:`envelope`: a robust band ``[lower, upper]`` per ``(n, d)`` rejects outlier samples,
   ``centre +/- k * scale`` with ``centre = median``, ``scale = 1.4826 * MAD`` ("mad", the default;
   1.4826 makes the MAD a consistent estimate of a Gaussian standard deviation) or
   ``centre = mean``, ``scale = std`` ("std", *not* robust: see :func:`envelope`).
2. :func:`local_statistics`: the inlier mean ``mu_in(n, d)``, unbiased inlier standard deviation
   ``sigma_in(n, d)`` and inlier count ``n_in(n, d)``.
3. :func:`heteroscedastic_noise`: the per-sample noise variance ``R(n, d) = sigma_in^2 + floor^2``.
   A GP trained on the per-time inlier mean uses ``R / n_in`` as its noise (sufficient statistics
   of ``n_in`` independent samples with variance ``R``): it trusts the data where demonstrations
   agree and relaxes where they vary. With one demonstration the floor is all there is.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import torch

from torchpwlfd._validation import as_float_tensor

__all__ = [
    "MAD_TO_STD",
    "RELATIVE_NOISE_FLOOR",
    "ABSOLUTE_NOISE_FLOOR",
    "default_noise_floor",
    "envelope",
    "LocalStatistics",
    "local_statistics",
    "heteroscedastic_noise",
]

#: ``1 / Phi^-1(3/4)``: ``MAD_TO_STD * MAD`` estimates a Gaussian's standard deviation.
MAD_TO_STD = 1.4826
#: The default noise floor as a fraction of the data's range (per dimension).
RELATIVE_NOISE_FLOOR = 1e-3
#: The floor (in the data's units) when the data has no scale at all (all values zero).
ABSOLUTE_NOISE_FLOOR = 1e-6
_METHODS = ("mad", "std")


def default_noise_floor(y: Any) -> torch.Tensor:
    """A noise standard deviation floor per dimension, relative to the data's scale.

    ``floor_d = 1e-3 * (max_d - min_d)`` over all samples of dimension ``d`` (0.05 mm for a LASA
    shape spanning 50 mm, 0.3 mm for a 0.3 m robot motion): far below any demonstrator's
    repeatability, yet it keeps ``K(t, t) + R`` well conditioned. A dimension that never moves has
    no range of its own; it gets ``1e-3`` times the largest range of the other dimensions, else
    ``1e-3 * max |y|``, else ``1e-6``, so the floor is always positive.

    Args:
        y: `(..., D)` samples (e.g. `(N, D)` one demonstration, `(K, N, D)` several).

    Returns:
        `(D,)` positive floor (standard deviations, units of ``y``), ``y``'s dtype and device.

    Raises:
        ValueError: NaN/Inf or no samples.
        TypeError: non-numeric ``y``.
    """
    y = as_float_tensor(y, "y")
    if y.dim() == 0 or y.numel() == 0:
        raise ValueError(f"y must have shape (..., D) with at least one sample, got {tuple(y.shape)}")
    flat = y.reshape(-1, y.shape[-1])
    span = flat.max(dim=0).values - flat.min(dim=0).values
    fallback = span.max()
    if not fallback > 0:
        fallback = flat.abs().max()
    if not fallback > 0:
        return torch.full_like(span, ABSOLUTE_NOISE_FLOOR)
    return RELATIVE_NOISE_FLOOR * torch.where(span > 0, span, fallback)


def _median(x: torch.Tensor) -> torch.Tensor:
    """Median along dim 0, the mean of the two middle values for an even count (torch.median
    returns the lower one)."""
    ordered = x.sort(dim=0).values
    count = x.shape[0]
    if count % 2:
        return ordered[count // 2]
    return 0.5 * (ordered[count // 2 - 1] + ordered[count // 2])


def _moving_average(x: torch.Tensor, window: int) -> torch.Tensor:
    """Centred moving average of `(N, D)` along N over ``window`` samples, shrinking at the ends."""
    if window <= 1 or x.shape[0] <= 1:
        return x
    half = window // 2
    count = x.shape[0]
    csum = torch.cat([torch.zeros_like(x[:1]), torch.cumsum(x, dim=0)], dim=0)
    index = torch.arange(count, device=x.device)
    lo = (index - half).clamp(min=0)
    hi = (index + half + 1).clamp(max=count)
    return (csum[hi] - csum[lo]) / (hi - lo).to(x.dtype).unsqueeze(-1)


def _check_k(k: Any) -> float:
    if isinstance(k, bool) or not isinstance(k, (int, float)):
        raise TypeError(f"k must be a positive number, got {type(k).__name__}")
    if not (0 < float(k) < float("inf")):
        raise ValueError(f"k must be positive and finite, got {k}")
    return float(k)


def _check_method(method: Any) -> str:
    if method not in _METHODS:
        raise ValueError(f"method must be one of {', '.join(repr(m) for m in _METHODS)}, got {method!r}")
    return method


def _check_floor(floor: Any, like: torch.Tensor, shape: tuple[int, int], name: str = "floor") -> torch.Tensor:
    """A non-negative floor broadcastable to `(N, D)`, in ``like``'s dtype and device."""
    floor = as_float_tensor(floor, name, dtype=like.dtype, device=like.device)
    try:
        broadcast = torch.broadcast_shapes(floor.shape, shape)
    except RuntimeError:
        broadcast = None
    if broadcast != torch.Size(shape):
        raise ValueError(
            f"{name} must be a float or broadcast to (N, D) = {shape} (e.g. (D,)), got shape {tuple(floor.shape)}"
        )
    if (floor < 0).any():
        raise ValueError(f"{name} must be non-negative, got minimum {float(floor.min())}")
    return floor


def envelope(
    y: Any,
    k: float = 3.0,
    method: str = "mad",
    *,
    floor: Any = None,
    window: int | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Robust band per time index and dimension around aligned demonstrations, and the inliers.

    ``lower, upper = centre -/+ k * scale`` per ``(n, d)``:

    - ``"mad"``: ``centre = median_k y``, ``scale = 1.4826 * median_k |y - centre|``. Robust: up to
      half of the demonstrations may be outliers at one time index without moving the band much.
    - ``"std"``: ``centre = mean``, ``scale = std`` (unbiased). Not robust, and with few
      demonstrations it can hardly reject anything: no sample of `K` lies further than
      ``(K - 1) / sqrt(K)`` sample standard deviations from the mean (2.27 for `K = 7`), so
      ``k = 3`` rejects nothing for `K <= 10` with ``window=1`` (with smoothing, only where the
      local std is below its moving average).

    Degenerate cases, handled so the band stays usable:

    - A scale estimated from 7 samples is noisy both ways: too small, it rejects good samples;
      too large, it keeps an outlier. The scale used is its centred moving average over
      ``window`` time indices (the spread of demonstrations changes smoothly in time), and at
      least ``floor``. Measured on 7 demonstrations with independent Gaussian noise and an
      8-sigma offset over 100 of 600 samples in one of them (20 seeds, the test's set-up): the
      whole offset segment is rejected in every seed and 1.3 % of the normal samples are
      rejected; without smoothing (``window=1``) 98.3 % of the segment and 4.5 % of the normal
      samples are. (0.27 % is the Gaussian tail beyond 3 sigma; the rest comes from estimating
      the median and the scale from 7 samples.)
    - ``MAD = 0`` (identical demonstrations, or more than half agreeing exactly): the floor sets
      the band's half-width, ``k * floor``.
    - `K <= 2`: a median absolute deviation of one or two samples says nothing about outliers;
      every sample is an inlier and the band is widened to contain all of them.
    - At least one sample per ``(n, d)`` is always an inlier (the one nearest the centre), so
      inlier statistics are defined everywhere even for tiny ``k``.

    Args:
        y: `(K, N, D)` aligned demonstrations (`K` demonstrations, `N` common time indices).
        k: half-width of the band in units of ``scale`` (> 0); 3 by default.
        method: ``"mad"`` (default) or ``"std"``.
        floor: least ``scale`` (units of ``y``), a float or a tensor broadcasting to `(N, D)`;
            default :func:`default_noise_floor` of ``y``.
        window: moving-average length in time indices for the scale; default
            ``2 * (N // 100) + 1`` (about 2 % of the grid, 21 for `N = 1000`); 1 disables it; an
            even length ``w`` averages over ``w + 1``.

    Returns:
        ``lower (N, D)``, ``upper (N, D)`` (``y``'s dtype and device) and ``inliers (K, N, D)`` bool,
        True where ``lower <= y <= upper`` (or forced, see above).

    Raises:
        ValueError: ``y`` not `(K, N, D)` with `K, N, D >= 1`, NaN/Inf, ``k <= 0``, unknown
            ``method``, negative or mis-shaped ``floor``, ``window < 1``.
        TypeError: non-numeric arguments.
    """
    y = as_float_tensor(y, "y")
    if y.dim() != 3:
        raise ValueError(f"y must have shape (K, N, D), got {tuple(y.shape)}")
    if y.shape[0] == 0:
        raise ValueError("y must hold at least one demonstration (K >= 1), got K = 0")
    if y.shape[1] == 0 or y.shape[2] == 0:
        raise ValueError(f"y must have N >= 1 time indices and D >= 1 dimensions, got shape {tuple(y.shape)}")
    k = _check_k(k)
    method = _check_method(method)
    count, length, dim = y.shape
    if window is None:
        window = 2 * (length // 100) + 1
    elif isinstance(window, bool) or not isinstance(window, int):
        raise TypeError(f"window must be an int or None, got {type(window).__name__}")
    elif window < 1:
        raise ValueError(f"window must be at least 1 time index, got {window}")
    floor = default_noise_floor(y) if floor is None else _check_floor(floor, y, (length, dim))

    if method == "mad":
        centre = _median(y)
        scale = MAD_TO_STD * _median((y - centre).abs())
    else:
        centre = y.mean(dim=0)
        scale = y.std(dim=0, correction=1) if count > 1 else torch.zeros_like(centre)
    scale = _moving_average(scale, window)
    scale = torch.maximum(scale, floor.expand(length, dim))
    lower, upper = centre - k * scale, centre + k * scale
    if count <= 2:
        lower = torch.minimum(lower, y.min(dim=0).values)
        upper = torch.maximum(upper, y.max(dim=0).values)
        return lower, upper, torch.ones_like(y, dtype=torch.bool)
    inliers = (y >= lower) & (y <= upper)
    distance = (y - centre).abs()
    inliers |= distance == distance.min(dim=0, keepdim=True).values
    return lower, upper, inliers


@dataclass(frozen=True, eq=False)
class LocalStatistics:
    """Per-time inlier statistics of aligned demonstrations.

    Attributes:
        t: `(N,)` the common time grid (s).
        mean: `(N, D)` inlier mean ``mu_in``.
        std: `(N, D)` unbiased inlier standard deviation ``sigma_in`` where ``n_inliers >= 2``,
            0 where a single sample is an inlier.
        n_inliers: `(N, D)` int64 number of inlier demonstrations (>= 1).
        inliers: `(K, N, D)` bool inlier mask.
        lower: `(N, D)` lower edge of the envelope.
        upper: `(N, D)` upper edge of the envelope.
    """

    t: torch.Tensor
    mean: torch.Tensor
    std: torch.Tensor
    n_inliers: torch.Tensor
    inliers: torch.Tensor
    lower: torch.Tensor
    upper: torch.Tensor

    @property
    def n_demos(self) -> int:
        return int(self.inliers.shape[0])


def local_statistics(
    demos: Sequence[Any],
    k: float = 3.0,
    method: str = "mad",
    *,
    floor: Any = None,
    window: int | None = None,
) -> LocalStatistics:
    """Envelope and inlier statistics of demonstrations that share one time grid.

    ``mu_in = sum_k m_k y_k / n_in``,
    ``sigma_in^2 = sum_k m_k (y_k - mu_in)^2 / (n_in - 1)`` (0 where ``n_in = 1``), with the
    inlier mask ``m`` of :func:`envelope` and ``n_in = sum_k m_k``.

    Args:
        demos: `K >= 1` :class:`~torchpwlfd.Demonstration` objects with the same ``t`` (as
            :func:`torchpwlfd.data.align` returns them) and dimension ``D``.
        k, method, floor, window: as in :func:`envelope`.

    Returns:
        :class:`LocalStatistics`, in the promoted dtype of the demonstrations.

    Raises:
        TypeError: ``demos`` is not a list of demonstrations.
        ValueError: no demonstrations, different ``t`` (call ``tp.data.align`` first) or ``D``,
            different devices, or bad envelope arguments.
    """
    from torchpwlfd.data.demonstration import Demonstration

    if isinstance(demos, Demonstration) or not isinstance(demos, Sequence):
        raise TypeError(f"demos must be a list of Demonstration, got {type(demos).__name__}")
    if len(demos) == 0:
        raise ValueError("demos must hold at least one demonstration (K >= 1), got K = 0")
    for index, demo in enumerate(demos):
        if not isinstance(demo, Demonstration):
            raise TypeError(f"demos[{index}] must be a Demonstration, got {type(demo).__name__}")
    first = demos[0]
    dtype = first.y.dtype
    for index, demo in enumerate(demos[1:], start=1):
        if demo.y.device != first.y.device:
            raise ValueError(f"demos[{index}] is on {demo.y.device} but demos[0] is on {first.y.device}")
        if demo.dim != first.dim:
            raise ValueError(f"demos[{index}] has dimension D={demo.dim} but demos[0] has D={first.dim}")
        tolerance = 1e-9 * max(1.0, float(first.t.abs().max()))
        if demo.t.shape != first.t.shape or float((demo.t.to(first.t.dtype) - first.t).abs().max()) > tolerance:
            raise ValueError(
                f"demos must share the same time grid t, but demos[{index}] (N={demo.n_samples}, "
                f"t=[{float(demo.t[0]):.4g}, {float(demo.t[-1]):.4g}] s) differs from demos[0] "
                f"(N={first.n_samples}, t=[{float(first.t[0]):.4g}, {float(first.t[-1]):.4g}] s); "
                "call tp.data.align(demos) first"
            )
        dtype = torch.promote_types(dtype, demo.y.dtype)
    y = torch.stack([demo.y.to(dtype) for demo in demos])
    lower, upper, inliers = envelope(y, k, method, floor=floor, window=window)
    weight = inliers.to(dtype)
    n_inliers = inliers.sum(dim=0)
    count = n_inliers.to(dtype)
    mean = (weight * y).sum(dim=0) / count
    squares = (weight * (y - mean) ** 2).sum(dim=0)
    std = torch.where(n_inliers >= 2, (squares / (count - 1).clamp(min=1)).sqrt(), torch.zeros_like(mean))
    return LocalStatistics(
        t=first.t.to(dtype).clone(),
        mean=mean,
        std=std,
        n_inliers=n_inliers.to(torch.int64),
        inliers=inliers,
        lower=lower,
        upper=upper,
    )


def heteroscedastic_noise(stats: LocalStatistics, floor: Any = None) -> torch.Tensor:
    """The per-sample noise variance ``R(t) = sigma_in(t)^2 + floor^2`` of one demonstration sample.

    The GP on the inlier mean ``mu_in`` uses ``R / n_inliers`` (the variance of a mean of
    ``n_inliers`` samples).

    Args:
        stats: :func:`local_statistics` of the aligned demonstrations.
        floor: noise standard deviation floor (units of ``y``), a float or a tensor broadcasting
            to `(N, D)` (e.g. `(D,)`), >= 0; default :func:`default_noise_floor` of ``stats.mean``.

    Returns:
        `(N, D)` variances (units of ``y`` squared), ``stats``' dtype and device.

    Raises:
        TypeError: ``stats`` is not :class:`LocalStatistics`.
        ValueError: negative, mis-shaped or non-finite ``floor``, or a non-finite result.
    """
    if not isinstance(stats, LocalStatistics):
        raise TypeError(f"stats must be LocalStatistics (from local_statistics), got {type(stats).__name__}")
    shape = tuple(stats.mean.shape)
    floor = default_noise_floor(stats.mean) if floor is None else _check_floor(floor, stats.mean, shape)
    variance = stats.std**2 + floor**2
    variance = variance.expand(shape).clone()
    if not torch.isfinite(variance).all():
        raise ValueError("heteroscedastic_noise: R(t) is not finite (check stats.std and floor)")
    return variance
