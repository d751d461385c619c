"""Kernels shared by the tests of torchpwlfd.kernels: the specs, a fixed two-output TimeKernel per spec,
and the rounding bound of two evaluations of a closed-form kernel."""

from __future__ import annotations

import math

import torch

from torchpwlfd.kernels import TimeKernel

from conftest import rounding_tol


SPECS = ["rbf", "matern52", "matern32", "matern12", "rbf+linear", "matern52+linear"]

def _kernel_tol(k: TimeKernel, span: float, orders: int = 0) -> float:
    """Two evaluations of a closed-form kernel (or its derivative of total order ``orders``): the
    squared distance r^2 = (span / lengthscale)^2 is rounded to ~ eps (1 + r^2) (GPyTorch forms it
    as x^2 + x'^2 - 2 x x'), which exp / the polynomial carry to k; each further derivative adds a
    factor 1 / lengthscale and a polynomial term. Both evaluations' errors, on the largest value."""
    ls = float(k.lengthscale.min())
    reach = 1.0 + (span / ls) ** 2
    scale = float(k.outputscale.max()) * max(1.0, ls ** -orders)
    if k.linear_variance is not None:  # the linear part: variance x (t - c)(t' - c)
        scale += float(k.linear_variance.max()) * span**2
    return rounding_tol(scale, n=math.ceil(reach * (orders + 1)), paths=2)

def make_kernel(spec: str) -> TimeKernel:
    lin = torch.tensor([0.2, 0.5], dtype=torch.float64) if "linear" in spec else None
    return TimeKernel(spec, torch.tensor([1.3, 0.7], dtype=torch.float64), torch.tensor([0.4, 1.1], dtype=torch.float64),
                      lin, center=1.0)
