"""Zero-shot adaptation by pathwise (Matheron) conditioning.

For each output dimension, a prior trajectory ``h_prior`` (the learned posterior mean, or a sample
path of the learned GP) is corrected so that it meets new via-point observations ``y_o`` at
``t_o``:

    h_post(t) = h_prior(t) + k_c(t, t_o) [k_c(t_o, t_o) + Sigma_obs]^-1 (y_o - h_prior(t_o))

- Observations may be values, velocities or accelerations (derivative orders 0, 1, 2); the
  cross-covariances are the kernel's derivatives ``d^a_t d^b_t' k_c``. A direction of travel is a
  velocity ``speed * direction`` plus a zero acceleration, so the path runs straight there.
- ``h_prior(t_o)`` (and its derivatives) are evaluated at the exact observation times.
- ``k_c`` is the learned kernel (``"learned"``, the paper's choice), the learned GP's posterior
  kernel (``"posterior"``: with a posterior sample as prior this is Matheron's rule, the corrected
  paths are distributed exactly as the GP posterior given the demonstrations plus the new
  via-points, and the corrected mean equals the re-fitted GP's mean), or a GPyTorch kernel.
- NaN in a via value (or an all-NaN direction/velocity row) makes that observation inactive: its
  row and column of the Gram matrix become the identity and its residual zero, so batches with
  different patterns share one batched solve without a Python loop.
- Sample paths: random-feature prior paths plus the exact pathwise update on the demonstrations
  (Wilson et al., 2020, "Efficiently sampling functions from Gaussian process posteriors"). Why
  not exact joint samples on a grid: the adapted module is evaluated on *any* grid and needs the
  paths' derivatives at the via times, so each path must be a function; with per-path features the
  paths' mean and covariance are exact, only their Gaussianity is approximate (many features).

Everything is batched: via-point sets `*B`, sample paths `S`, dimensions `D`. Cost: one
`(M' x M')` Cholesky per set and dimension and one `(T x M')` product, `M'` the number of scalar
observations per dimension.

Latency: with 3 via-points the update is a few microseconds of arithmetic and a few hundred of
tensor-operation overhead, so the common case (mean prior, learned kernel, exact and complete
value via-points at times shared by every set) is specialised inside the one preparation
pipeline (:mod:`~torchpwlfd.pathwise.prepare`); factors that depend only on the via *times* are
kept for the last 8 layouts, the learned mean for the last 4 grids, both in the posterior's one
:class:`~torchpwlfd.posterior_cache.PosteriorCache` (typed entries, its own lock), which the
pipeline is handed explicitly; :class:`Adapter` precomputes everything but the values (mean or
sample paths).

Modules, one concept each:

- :mod:`~torchpwlfd.pathwise.update`: the update as a tensor function, applying a correction;
- :mod:`~torchpwlfd.pathwise.correction_kernels`: the :class:`CorrectionKernel` protocol; learned,
  posterior and GPyTorch kernels;
- :mod:`~torchpwlfd.pathwise.observations`: via-points as scalar observations, merging;
- :mod:`~torchpwlfd.pathwise.solve`: the masked solve and its accuracy check;
- :mod:`~torchpwlfd.pathwise.prepare`: the preparation pipeline (options to solved weights);
- :mod:`~torchpwlfd.pathwise.paths`: posterior sample paths;
- :mod:`~torchpwlfd.pathwise.adapted`: :class:`AdaptedPrimitive`;
- :mod:`~torchpwlfd.pathwise.adapter`: :class:`Adapter`.

The model hands these modules its :class:`~torchpwlfd.posterior.PosteriorState`; nothing here
imports the model.
"""

from torchpwlfd.pathwise.adapted import AdaptedPrimitive
from torchpwlfd.pathwise.adapter import Adapter
from torchpwlfd.pathwise.correction_kernels import (
    CorrectionKernel,
    GPyTorchCorrectionKernel,
    PosteriorKernel,
    correction_kernel,
)
from torchpwlfd.pathwise.observations import Observations, build_observations
from torchpwlfd.pathwise.paths import PosteriorPaths
from torchpwlfd.pathwise.update import pathwise_update

__all__ = [
    "pathwise_update",
    "AdaptedPrimitive",
    "Adapter",
    "Observations",
    "build_observations",
    "CorrectionKernel",
    "PosteriorKernel",
    "GPyTorchCorrectionKernel",
    "correction_kernel",
    "PosteriorPaths",
]
