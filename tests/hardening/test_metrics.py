"""torchpwlfd.metrics never mutates caller tensors."""

from __future__ import annotations

import torch

import torchpwlfd as tp

from .battery import F64, mutation, mutation_test


@mutation("metrics")
def _(c, x):
    path = x(c.y)
    tp.metrics.arc_length(path)
    tp.metrics.resample_by_arc_length(path, 10)
    tp.metrics.start_cos(path, x(torch.tensor([1.0, 0.0], dtype=F64)))
    tp.metrics.end_dist(path, x(c.y[0]), x(c.y[-1]))
    tp.metrics.trajectory_extent(path)


test_caller_tensors_are_never_mutated = mutation_test(__name__)
