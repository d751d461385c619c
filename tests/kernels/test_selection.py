"""Kernel selection (torchpwlfd.kernels.selection)."""

from __future__ import annotations

import math

import torch

from torchpwlfd.kernels import CANDIDATES, FAMILIES, TimeKernel, select_kernel


def test_selection_is_a_distribution_and_reproducible():
    g = torch.Generator().manual_seed(5)
    t = torch.linspace(0, 4, 300, dtype=torch.float64)
    truth = TimeKernel("rbf", torch.ones(2, dtype=torch.float64), torch.tensor([0.5, 0.8], dtype=torch.float64))
    y = truth.sample_paths(1, 2048, g)(t)[0]
    y = (y - y.mean(-1, keepdim=True)) / y.std(-1, keepdim=True)
    noise = torch.full_like(y, 1e-6)
    a = select_kernel(t, y, noise, generator=torch.Generator().manual_seed(0))
    b = select_kernel(t, y, noise, generator=torch.Generator().manual_seed(0))
    assert a.chosen == b.chosen and a.probabilities == b.probabilities
    assert set(a.probabilities) == set(CANDIDATES)
    assert math.isclose(sum(a.probabilities.values()), 1.0)
    assert a.chosen not in a.discarded
    assert all(p < 0.05 for name, p in a.probabilities.items() if name in a.discarded)
    # a very smooth signal is not explained best by the rough Matern 3/2
    assert a.chosen != "matern32"
    assert "kernel selection" in a.summary()
    assert set(FAMILIES) >= {"rbf", "matern52"}
