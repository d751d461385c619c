"""The real-time Adapter (torchpwlfd.pathwise.adapter) against adapt."""

from __future__ import annotations

import torch

import torchpwlfd as tp

from .common import GRID, T_VIA, Y_VIA, _solved


def test_adapter_matches_adapt(model):
    adapter = model.adapter(T_VIA, GRID)
    g = torch.Generator().manual_seed(5)
    for _ in range(3):
        y = Y_VIA + 0.2 * torch.randn(3, 2, generator=g, dtype=torch.float64)
        expected = model.adapt(tp.ViaPoints(t=T_VIA, y=y))  # the same Gram, factored once by the Adapter
        torch.testing.assert_close(adapter.update(y), expected(GRID), rtol=0, atol=_solved(expected, expected(GRID)))
    y = Y_VIA.clone()
    y[0, 1] = float("nan")  # a missing detection falls back to the exact masked update
    expected = model.adapt(tp.ViaPoints(t=T_VIA, y=y))
    torch.testing.assert_close(adapter.update(y), expected(GRID), rtol=0, atol=_solved(expected, expected(GRID)))
    batch = Y_VIA.expand(6, 3, 2)
    assert adapter.update(batch).shape == (6, 301, 2)
    with_dir = model.adapter(T_VIA, GRID, direction=True)
    d = torch.tensor([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]], dtype=torch.float64)
    expected = model.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA, direction=d))
    torch.testing.assert_close(with_dir.update(Y_VIA, direction=d), expected(GRID), rtol=0,
                               atol=_solved(expected, expected(GRID)))


def test_adapter_with_sample_paths_matches_adapt(model):
    """An Adapter with ``n_samples`` corrects the same paths on every update: each equals
    ``adapt`` with those paths (same seed), for values, batches, NaN fallbacks and directions."""
    def paths_adapt(vias, seed):
        return model.adapt(vias, n_samples=4, generator=torch.Generator().manual_seed(seed), n_features=64)(GRID)

    def agree(ours, vias, seed):  # the same paths and the same Gram: the two solves' bounds
        reference = paths_adapt(vias, seed)
        torch.testing.assert_close(ours, reference, rtol=0, atol=_solved(model.adapt(vias), reference))

    adapter = model.adapter(T_VIA, GRID, n_samples=4, generator=torch.Generator().manual_seed(11), n_features=64)
    g = torch.Generator().manual_seed(5)
    for _ in range(3):
        y = Y_VIA + 0.2 * torch.randn(3, 2, generator=g, dtype=torch.float64)
        out = adapter.update(y)
        assert out.shape == (4, 301, 2)
        agree(out, tp.ViaPoints(t=T_VIA, y=y), 11)
    assert float((out[0] - out[1]).abs().max()) > 1e-3  # distinct paths
    batch = Y_VIA + 0.1 * torch.randn(5, 3, 2, generator=g, dtype=torch.float64)
    agree(adapter.update(batch), tp.ViaPoints(t=T_VIA, y=batch), 11)
    y = Y_VIA.clone()
    y[1, 0] = float("nan")  # the fallback keeps the adapter's paths
    agree(adapter.update(y), tp.ViaPoints(t=T_VIA, y=y), 11)
    d = torch.tensor([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]], dtype=torch.float64)
    with_dir = model.adapter(T_VIA, GRID, direction=True, n_samples=4, generator=torch.Generator().manual_seed(3),
                             n_features=64)
    agree(with_dir.update(Y_VIA, direction=d), tp.ViaPoints(t=T_VIA, y=Y_VIA, direction=d), 3)
