"""Kernels over time, their derivatives, random-feature prior paths, and kernel selection.

- :mod:`~torchpwlfd.kernels.closed_forms`: the stationary profiles and their derivatives (one
  coefficient table), the plain covariance in few passes;
- :mod:`~torchpwlfd.kernels.time_kernel`: :class:`TimeKernel`, the kernel module (one kernel per
  output dimension) and its bridge to GPyTorch;
- :mod:`~torchpwlfd.kernels.prior_paths`: :class:`PriorPaths`, random-feature prior paths;
- :mod:`~torchpwlfd.kernels.selection`: initialisation and ABC kernel selection.
"""

from torchpwlfd.kernels.closed_forms import FAMILIES, KernelViews, parse_spec, stationary_derivative, value_kernel
from torchpwlfd.kernels.prior_paths import PriorPaths, uniform_step
from torchpwlfd.kernels.selection import CANDIDATES, KernelSelection, initial_hyperparameters, select_kernel
from torchpwlfd.kernels.time_kernel import TimeKernel

__all__ = [
    "FAMILIES",
    "CANDIDATES",
    "TimeKernel",
    "PriorPaths",
    "KernelSelection",
    "initial_hyperparameters",
    "select_kernel",
    "parse_spec",
    "stationary_derivative",
    "value_kernel",
    "KernelViews",
    "uniform_step",
]
