"""Demonstration.names: validated, optional, and kept by to(), resample and align."""

from __future__ import annotations

import pytest
import torch

import torchpwlfd as tp


def _demo(names=("a", "b")) -> tp.Demonstration:
    t = torch.linspace(0.0, 1.0, 11, dtype=torch.float64)
    return tp.Demonstration(t, torch.stack([torch.sin(t), torch.cos(t)], -1), names=names)


def test_names_are_optional_and_validated():
    assert tp.Demonstration(torch.arange(3.0), torch.zeros(3, 2)).names is None
    demo = _demo(["a", "b"])
    assert demo.names == ("a", "b") and "names=['a', 'b']" in repr(demo)
    with pytest.raises(ValueError, match=r"one name per output dimension \(D = 2\), got 3"):
        _demo(("a", "b", "c"))
    with pytest.raises(ValueError, match="names repeats 'a'"):
        _demo(("a", "a"))
    with pytest.raises(TypeError, match="names must be strings"):
        _demo(("a", 1))
    with pytest.raises(TypeError, match="sequence of strings"):
        _demo("ab")


def test_names_survive_conversion_resampling_and_alignment():
    demo = _demo()
    assert demo.to(torch.float32).names == ("a", "b")
    grid = torch.linspace(0.0, 1.0, 7, dtype=torch.float64)
    assert tp.data.resample(demo, grid).names == ("a", "b")
    shifted = tp.Demonstration(demo.t * 1.1, demo.y, names=demo.names)
    assert [d.names for d in tp.data.align([demo, shifted])] == [("a", "b"), ("a", "b")]
