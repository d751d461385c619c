"""The learned kernel never mutates caller tensors."""

from __future__ import annotations

import torch


from .battery import mutation, mutation_test


@mutation("kernels")
def _(c, x):
    kernel = c.model.kernel_
    kernel(x(c.grid), x(c.grid[:5]), x(torch.tensor([0, 1, 2] * 12 + [0])), 1)


test_caller_tensors_are_never_mutated = mutation_test(__name__)
