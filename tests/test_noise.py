"""Envelope, local statistics and heteroscedastic noise: numpy oracles, outlier rejection, errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import torchpwlfd as tp
from conftest import cuda_or_skip, rounding_tol
from torchpwlfd.noise import (
    ABSOLUTE_NOISE_FLOOR,
    MAD_TO_STD,
    LocalStatistics,
    default_noise_floor,
    envelope,
    heteroscedastic_noise,
    local_statistics,
)

K, N = 7, 600


def _demos_with_spread(seed: int, *, outlier: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """`(K, N, 2)` demonstrations: a smooth curve plus independent noise of a known spread(t)."""
    g = torch.Generator().manual_seed(seed)
    t = torch.linspace(0, 1, N, dtype=torch.float64)
    spread = 0.05 + 0.5 * torch.sin(math.pi * t) ** 2
    base = torch.stack([torch.sin(2 * math.pi * t), t**2], -1)
    y = base + spread[:, None] * torch.randn(K, N, 2, generator=g, dtype=torch.float64)
    if outlier:
        y[3, 200:300, 0] += 8 * spread[200:300]
    return y, spread


def _moving_average(x: np.ndarray, window: int) -> np.ndarray:
    half = window // 2
    out = np.empty_like(x)
    for n in range(x.shape[0]):
        out[n] = x[max(0, n - half) : n + half + 1].mean(0)
    return out


# --- default floor -------------------------------------------------------------------------------


def test_default_noise_floor():
    y = torch.tensor([[0.0, 5.0, 2.0], [4.0, 5.0, 2.0], [1.0, 5.0, 2.5]], dtype=torch.float64)
    y[:, 2] = 7.0  # constant: falls back to 1e-3 x the largest range
    floor = default_noise_floor(y)
    torch.testing.assert_close(floor, torch.tensor([4e-3, 4e-3, 4e-3], dtype=torch.float64))
    varying = torch.stack([torch.linspace(0, 2, 5), torch.linspace(-1, 9, 5)], -1).double()
    torch.testing.assert_close(default_noise_floor(varying), torch.tensor([2e-3, 1e-2], dtype=torch.float64))
    # (K, N, D) input: over all samples
    stacked = torch.stack([varying, varying + 1.0])
    torch.testing.assert_close(default_noise_floor(stacked), torch.tensor([3e-3, 1.1e-2], dtype=torch.float64))
    # all constant: 1e-3 x |y|, else an absolute value
    torch.testing.assert_close(default_noise_floor(torch.full((4, 2), -3.0, dtype=torch.float64)),
                               torch.full((2,), 3e-3, dtype=torch.float64))
    zeros = default_noise_floor(torch.zeros(4, 2, dtype=torch.float32))
    assert zeros.dtype == torch.float32 and bool((zeros == ABSOLUTE_NOISE_FLOOR).all())
    with pytest.raises(ValueError, match="y"):
        default_noise_floor(torch.tensor([[1.0, float("nan")]]))
    with pytest.raises(ValueError, match="y"):
        default_noise_floor(torch.zeros(0, 2))


# --- envelope ------------------------------------------------------------------------------------


@pytest.mark.parametrize("count", [3, 4, 7])
def test_envelope_mad_matches_numpy(count):
    y, _ = _demos_with_spread(0)
    y = y[:count]
    before = y.clone()
    lower, upper, inliers = envelope(y, k=2.5, floor=0.0, window=1)
    assert torch.equal(y, before)  # bit for bit: the input itself, which envelope must not touch
    a = y.numpy()
    median = np.median(a, axis=0)
    scale = MAD_TO_STD * np.median(np.abs(a - median), axis=0)
    tol = rounding_tol(float(np.abs(a).max()) * 4, n=4, paths=2)  # medians are exact: median +/- k x scale, rounded
    np.testing.assert_allclose(lower.numpy(), median - 2.5 * scale, rtol=0, atol=tol)
    np.testing.assert_allclose(upper.numpy(), median + 2.5 * scale, rtol=0, atol=tol)
    inside = (a >= median - 2.5 * scale) & (a <= median + 2.5 * scale)
    nearest = np.abs(a - median) == np.abs(a - median).min(0)
    np.testing.assert_array_equal(inliers.numpy(), inside | nearest)


def test_envelope_smoothed_scale_and_floor_match_numpy():
    y, _ = _demos_with_spread(1)
    floor = torch.tensor([0.2, 0.01], dtype=torch.float64)
    lower, upper, _ = envelope(y, k=3.0, floor=floor, window=31)
    a = y.numpy()
    median = np.median(a, axis=0)
    local = MAD_TO_STD * np.median(np.abs(a - median), axis=0)
    scale = np.maximum(_moving_average(local, 31), floor.numpy())
    tol = rounding_tol(float(np.abs(a).max()) * 4, n=31, paths=2)  # a 31-sample moving average of the scale, summed two ways
    np.testing.assert_allclose(lower.numpy(), median - 3 * scale, rtol=0, atol=tol)
    np.testing.assert_allclose(upper.numpy(), median + 3 * scale, rtol=0, atol=tol)
    # the default window is 2 (N // 100) + 1 = 13 here, the default floor 1e-3 x range
    default = envelope(y)
    scale = np.maximum(_moving_average(local, 13), default_noise_floor(y).numpy())
    np.testing.assert_allclose(default[1].numpy(), median + 3 * scale, rtol=0, atol=tol)  # as above (13 samples)


def test_envelope_std_matches_numpy_and_is_not_robust():
    y, _ = _demos_with_spread(2, outlier=True)
    lower, upper, inliers = envelope(y, k=1.5, method="std", floor=0.0, window=1)
    a = y.numpy()
    mean, std = a.mean(0), a.std(0, ddof=1)
    tol = rounding_tol(float(np.abs(a).max()) * 4, n=2 * len(a), paths=2)  # K-sample mean and std, summed two ways
    np.testing.assert_allclose(lower.numpy(), mean - 1.5 * std, rtol=0, atol=tol)
    np.testing.assert_allclose(upper.numpy(), mean + 1.5 * std, rtol=0, atol=tol)
    # with k = 3 and K = 7 no sample can leave mean +/- 3 local std: (K - 1) / sqrt(K) = 2.27
    _, _, kept = envelope(y, k=3.0, method="std", window=1)
    assert bool(kept.all())
    _, _, robust = envelope(y, k=3.0, method="mad")
    assert not bool(robust[3, 200:300, 0].any())


def test_envelope_rejects_an_outlier_segment():
    y, _ = _demos_with_spread(4, outlier=True)
    _, _, inliers = envelope(y)
    assert float((~inliers[3, 200:300, 0]).double().mean()) == 1.0  # the whole segment is rejected
    normal = torch.cat([inliers[:3], inliers[4:]])
    assert float(normal.double().mean()) > 0.98
    assert float(inliers[3, :200].double().mean()) > 0.97 and float(inliers[3, 300:].double().mean()) > 0.97
    # unsmoothed scales from 7 samples are noisy and reject more good samples
    _, _, raw = envelope(y, window=1)
    assert float(torch.cat([raw[:3], raw[4:]]).double().mean()) < float(normal.double().mean())


def test_envelope_degenerate_cases():
    t = torch.linspace(0, 1, 50, dtype=torch.float64)
    curve = torch.stack([t, 3 * t], -1)
    # identical demonstrations: MAD = 0, the band is centre +/- k floor
    same = curve.expand(5, 50, 2).clone()
    lower, upper, inliers = envelope(same, k=3.0)
    floor = default_noise_floor(same)
    # centre +/- 3 floor, then their difference: roundings of the centre's size (up to 3)
    torch.testing.assert_close(upper - lower, (6 * floor).expand(50, 2), rtol=0, atol=rounding_tol(same.abs().max(), n=2, paths=2))
    assert bool(inliers.all())
    # four agree exactly, three do not: MAD = 0 and the three are rejected
    mixed = same.clone().repeat(2, 1, 1)[:7]
    mixed[4:] += torch.tensor([0.5, -0.5], dtype=torch.float64)
    _, _, inliers = envelope(mixed)
    assert bool(inliers[:4].all()) and not bool(inliers[4:].any())
    # K = 1 and K = 2: everything is an inlier and inside the band
    for count in (1, 2):
        y = curve + torch.arange(count, dtype=torch.float64)[:, None, None] * 10.0
        lower, upper, inliers = envelope(y, k=0.1)
        assert inliers.shape == (count, 50, 2) and bool(inliers.all())
        assert bool((y >= lower).all()) and bool((y <= upper).all())
    # a tiny k still leaves at least one inlier per time and dimension
    y, _ = _demos_with_spread(5)
    _, _, inliers = envelope(y, k=1e-6, floor=0.0, window=1)
    assert int(inliers.sum(0).min()) >= 1


def test_envelope_errors():
    y, _ = _demos_with_spread(6)
    bad = y.clone()
    bad[2, 10, 1] = float("nan")
    with pytest.raises(ValueError, match="^y contains NaN"):
        envelope(bad)
    with pytest.raises(ValueError, match=r"y must have shape \(K, N, D\)"):
        envelope(y[0])
    with pytest.raises(ValueError, match=r"K >= 1"):
        envelope(y[:0])
    with pytest.raises(ValueError, match="^k must"):
        envelope(y, k=0.0)
    with pytest.raises(ValueError, match="^k must"):
        envelope(y, k=float("inf"))
    with pytest.raises(TypeError, match="^k must"):
        envelope(y, k="3")
    with pytest.raises(ValueError, match="^method"):
        envelope(y, method="iqr")
    with pytest.raises(ValueError, match="^floor must be non-negative"):
        envelope(y, floor=-1.0)
    with pytest.raises(ValueError, match="^floor must"):
        envelope(y, floor=torch.ones(3))
    with pytest.raises(ValueError, match="^window"):
        envelope(y, window=0)
    with pytest.raises(TypeError, match="^window"):
        envelope(y, window=2.5)


# --- local statistics ------------------------------------------------------------------------------


def _as_demos(y: torch.Tensor, t: torch.Tensor | None = None) -> list[tp.Demonstration]:
    t = torch.linspace(0, 2, y.shape[1], dtype=y.dtype) if t is None else t
    return [tp.Demonstration(t, yk) for yk in y]


def test_local_statistics_match_masked_numpy():
    y, _ = _demos_with_spread(7, outlier=True)
    demos = _as_demos(y)
    stats = local_statistics(demos)
    assert isinstance(stats, LocalStatistics) and stats.n_demos == K
    lower, upper, inliers = envelope(y)
    assert torch.equal(stats.inliers, inliers) and torch.equal(stats.lower, lower) and torch.equal(stats.upper, upper)  # bit for bit: local_statistics runs the same envelope on the same stacked y
    a, m = y.numpy(), inliers.numpy()
    count = m.sum(0)
    mean = (a * m).sum(0) / count
    var = ((a - mean) ** 2 * m).sum(0) / np.maximum(count - 1, 1)
    np.testing.assert_array_equal(stats.n_inliers.numpy(), count)
    assert stats.n_inliers.dtype == torch.int64
    tol = rounding_tol(float(np.abs(a).max()), n=2 * len(a), paths=2)  # masked K-sample moments, summed two ways
    np.testing.assert_allclose(stats.mean.numpy(), mean, rtol=0, atol=tol)
    np.testing.assert_allclose(stats.std.numpy(), np.where(count >= 2, np.sqrt(var), 0.0), rtol=0, atol=tol)
    assert torch.equal(stats.t, demos[0].t)  # bit for bit: a copy of the demonstrations' clock
    # the outlier does not pull the inlier mean: compare with the mean of the six others
    clean = np.delete(a, 3, axis=0)[:, 200:300, 0].mean(0)
    assert np.abs(mean[200:300, 0] - clean).max() < np.abs(a[:, 200:300, 0].mean(0) - clean).min()


def test_local_std_follows_the_spread():
    y, spread = _demos_with_spread(8)
    stats = local_statistics(_as_demos(y))
    for d in range(2):
        r = np.corrcoef(stats.std[:, d].numpy(), spread.numpy())[0, 1]
        assert r > 0.8  # a standard deviation of 7 samples scatters by about 30 %
    # unbiased variance, but E[s] = c4 sigma = 0.96 sigma for 7 samples, and trimming lowers it
    ratio = float((stats.std / spread[:, None]).mean())
    assert 0.85 < ratio < 1.0
    # where the demonstrations disagree most the noise is largest
    noise = heteroscedastic_noise(stats)
    middle, ends = noise[250:350].mean(), torch.cat([noise[:50], noise[-50:]]).mean()
    assert float(middle) > 20 * float(ends)


def test_all_inliers_gives_plain_sample_moments():
    y, _ = _demos_with_spread(9)
    stats = local_statistics(_as_demos(y), k=50.0)
    assert bool(stats.inliers.all()) and bool((stats.n_inliers == K).all())
    tol = rounding_tol(y.abs().max(), n=2 * y.shape[0], paths=2)  # K-sample moments, summed two ways
    torch.testing.assert_close(stats.mean, y.mean(0), rtol=0, atol=tol)
    torch.testing.assert_close(stats.std, y.std(0, correction=1), rtol=0, atol=tol)


def test_one_demonstration_noise_is_the_floor():
    t = torch.linspace(0, 1, 40, dtype=torch.float64)
    demo = tp.Demonstration(t, torch.stack([torch.sin(t), 10 * t], -1))
    stats = local_statistics([demo])
    assert bool((stats.std == 0).all()) and bool((stats.n_inliers == 1).all())
    assert torch.equal(stats.mean, demo.y)  # bit for bit: a one-sample mean is 1 * y / 1, exact in IEEE arithmetic
    noise = heteroscedastic_noise(stats)
    expected = default_noise_floor(demo.y) ** 2
    torch.testing.assert_close(noise, expected.expand(40, 2), rtol=0, atol=0)
    assert bool((noise > 0).all())
    torch.testing.assert_close(heteroscedastic_noise(stats, floor=0.5), torch.full((40, 2), 0.25, dtype=torch.float64))


def test_heteroscedastic_noise_formula_and_errors():
    y, _ = _demos_with_spread(10)
    stats = local_statistics(_as_demos(y))
    floor = torch.tensor([0.01, 0.2], dtype=torch.float64)
    noise = heteroscedastic_noise(stats, floor=floor)
    torch.testing.assert_close(noise, stats.std**2 + floor**2, rtol=0, atol=0)
    per_time = torch.linspace(0.1, 0.3, N, dtype=torch.float64)[:, None]
    torch.testing.assert_close(heteroscedastic_noise(stats, floor=per_time), stats.std**2 + per_time**2)
    torch.testing.assert_close(
        heteroscedastic_noise(stats), stats.std**2 + default_noise_floor(stats.mean) ** 2, rtol=0, atol=0
    )
    with pytest.raises(ValueError, match="not finite"):
        heteroscedastic_noise(stats, floor=1e200)
    with pytest.raises(ValueError, match="^floor must be non-negative"):
        heteroscedastic_noise(stats, floor=-0.1)
    with pytest.raises(ValueError, match="^floor must"):
        heteroscedastic_noise(stats, floor=torch.ones(N, 3))
    with pytest.raises(ValueError, match="^floor contains NaN"):
        heteroscedastic_noise(stats, floor=float("nan"))
    with pytest.raises(TypeError, match="^stats"):
        heteroscedastic_noise(stats.std)


def test_local_statistics_errors():
    y, _ = _demos_with_spread(11)
    demos = _as_demos(y)
    shifted = tp.Demonstration(demos[1].t * 1.01, demos[1].y)
    with pytest.raises(ValueError, match=r"same time grid.*demos\[1\].*tp\.data\.align"):
        local_statistics([demos[0], shifted])
    shorter = tp.Demonstration(demos[1].t[:-1], demos[1].y[:-1])
    with pytest.raises(ValueError, match=r"tp\.data\.align"):
        local_statistics([demos[0], shorter])
    with pytest.raises(ValueError, match=r"demos\[1\] has dimension"):
        local_statistics([demos[0], tp.Demonstration(demos[0].t, y[1, :, :1])])
    with pytest.raises(ValueError, match=r"K = 0"):
        local_statistics([])
    with pytest.raises(TypeError, match="demos"):
        local_statistics(demos[0])
    with pytest.raises(TypeError, match=r"demos\[1\]"):
        local_statistics([demos[0], y[1]])
    with pytest.raises(ValueError, match="^k must"):
        local_statistics(demos, k=-1.0)


def test_dtype_follows_inputs_and_inputs_are_untouched():
    y, _ = _demos_with_spread(12)
    demos = _as_demos(y.float())
    copies = [d.y.clone() for d in demos]
    stats = local_statistics(demos)
    assert stats.mean.dtype == torch.float32 and stats.std.dtype == torch.float32 and stats.t.dtype == torch.float32
    assert heteroscedastic_noise(stats).dtype == torch.float32
    for d, c in zip(demos, copies):
        assert torch.equal(d.y, c)  # bit for bit: the inputs themselves, which must stay untouched


def test_lasa_heee_statistics():
    aligned = tp.data.align(tp.data.load_lasa("heee"))
    stats = local_statistics(aligned)
    assert stats.mean.shape == (1000, 2) and stats.inliers.shape == (7, 1000, 2)
    assert int(stats.n_inliers.min()) >= 4  # the MAD band keeps at least half
    assert float(stats.inliers.double().mean()) > 0.9
    noise = heteroscedastic_noise(stats)
    assert bool(torch.isfinite(noise).all()) and bool((noise > 0).all())
    # all demonstrations end at the origin: the spread shrinks towards the end
    assert float(stats.std[-50:].mean()) < 0.2 * float(stats.std[:500].mean())


def test_statistics_on_cuda_follow_the_device():
    device = cuda_or_skip()
    y, _ = _demos_with_spread(13, outlier=True)
    stats = local_statistics(_as_demos(y.to(device), torch.linspace(0, 2, N, dtype=torch.float64, device=device)))
    reference = local_statistics(_as_demos(y))
    assert stats.mean.device.type == "cuda" and stats.inliers.device.type == "cuda"
    assert torch.equal(stats.inliers.cpu(), reference.inliers)
    torch.testing.assert_close(heteroscedastic_noise(stats).cpu(), heteroscedastic_noise(reference))
