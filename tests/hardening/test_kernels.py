"""The learned kernel never mutates caller tensors."""

from __future__ import annotations

import pytest
import torch


from .battery import check_not_mutated, mutation, mutation_params


@mutation("kernels")
def _(c, x):
    kernel = c.model.kernel_
    kernel(x(c.grid), x(c.grid[:5]), x(torch.tensor([0, 1, 2] * 12 + [0])), 1)


@pytest.mark.parametrize("name,call", mutation_params(__name__))
def test_caller_tensors_are_never_mutated(ctx, name, call):
    check_not_mutated(ctx, call)
