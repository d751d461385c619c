"""torchpwlfd.metrics never mutates caller tensors."""

from __future__ import annotations

import pytest
import torch

import torchpwlfd as tp

from .battery import check_not_mutated, F64, mutation, mutation_params


@mutation("metrics")
def _(c, x):
    path = x(c.y)
    tp.metrics.arc_length(path)
    tp.metrics.resample_by_arc_length(path, 10)
    tp.metrics.start_cos(path, x(torch.tensor([1.0, 0.0], dtype=F64)))
    tp.metrics.end_dist(path, x(c.y[0]), x(c.y[-1]))
    tp.metrics.trajectory_extent(path)


@pytest.mark.parametrize("name,call", mutation_params(__name__))
def test_caller_tensors_are_never_mutated(ctx, name, call):
    check_not_mutated(ctx, call)
