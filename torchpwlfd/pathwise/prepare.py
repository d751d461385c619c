"""One preparation pipeline for every adaptation: options, observations, the correction kernel,
the factor cache, the prior at the observations, the solve.

The common case (the mean prior, the learned kernel, exact and complete value via-points at
times shared by every set) is a specialisation inside the same steps, not a second copy: its
observations are built in a few operations (:func:`~torchpwlfd.pathwise.observations.value_observations`),
one kernel evaluation ``k(t_o, [t_o, X, grid])`` gives the Gram matrix, the learned mean at the
via times and the cross-covariance on the training inputs and on the grid the last adaptation
was evaluated on (a control loop's), and the factors that depend on the via times only are
kept per model (:meth:`~torchpwlfd.posterior_cache.PosteriorCache.factor_entry`, typed
:class:`~torchpwlfd.posterior_cache.FactorEntry`). The posterior's cache is passed to every step
that reads or writes it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

import torch

from torchpwlfd.kernels import value_kernel
from torchpwlfd.pathwise.correction_kernels import correction_kernel
from torchpwlfd.pathwise.observations import Observations, build_observations, merge_close, needs_merge
from torchpwlfd.pathwise.paths import PosteriorPaths
from torchpwlfd.pathwise.solve import check_misfit, solve_weights, well_conditioned
from torchpwlfd.posterior import PosteriorState
from torchpwlfd.posterior_cache import FactorEntry, PosteriorCache
from torchpwlfd.viapoints import ViaPoints

__all__ = ["AdaptOptions", "Preparation", "check_options", "prepare"]

SPARE_GRID_LIMIT = 8192  # longest grid an adaptation prepares before it is asked for


@dataclass(frozen=True)
class AdaptOptions:
    """The validated options of an adaptation (see :meth:`GPMovementPrimitive.adapt`)."""

    n_samples: int | None = None
    generator: torch.Generator | None = None
    kernel: Any = "learned"
    extrapolate: bool = False
    speed_factor: float = 2.0
    jitter: float = 0.0
    n_features: int = 1024
    residual_fn: Callable | None = None
    paths: PosteriorPaths | None = None

    @property
    def kernel_name(self) -> str:
        return self.kernel if isinstance(self.kernel, str) else type(self.kernel).__name__


def _positive_int(value: Any, name: str, allow_none: bool = False) -> None:
    if value is None and allow_none:
        return
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name} must be a positive int{' or None' if allow_none else ''}, got {value!r}")


def check_options(n_samples: int | None = None, generator: torch.Generator | None = None, kernel: Any = "learned",
                  extrapolate: bool = False, speed_factor: float = 2.0, jitter: float | None = None,
                  n_features: int = 1024, residual_fn: Callable | None = None,
                  paths: PosteriorPaths | None = None) -> AdaptOptions:
    """Validate adaptation options (named in every error)."""
    if n_samples is None and generator is None and jitter is None and residual_fn is None and paths is None \
            and speed_factor == 2.0 and type(speed_factor) is float and type(extrapolate) is bool:
        return _DEFAULTS[extrapolate] if type(kernel) is str and kernel == "learned" else \
            AdaptOptions(kernel=kernel, extrapolate=extrapolate)  # the defaults: nothing to check
    _positive_int(n_samples, "n_samples", allow_none=True)
    if isinstance(speed_factor, bool) or not (isinstance(speed_factor, (int, float)) and math.isfinite(speed_factor)
                                              and speed_factor > 0):
        raise ValueError(f"speed_factor must be a finite positive number, got {speed_factor}")
    if jitter is not None and not (isinstance(jitter, (int, float)) and math.isfinite(jitter) and jitter >= 0):
        raise ValueError(f"jitter must be a finite non-negative number or None, got {jitter}")
    if n_samples is not None:
        _positive_int(n_features, "n_features")
    if generator is not None and not isinstance(generator, torch.Generator):
        raise TypeError(f"generator must be a torch.Generator or None, got {type(generator).__name__}")
    if not isinstance(extrapolate, bool):
        raise TypeError(f"extrapolate must be True or False, got {extrapolate!r}")
    return AdaptOptions(n_samples, generator, kernel, extrapolate, float(speed_factor),
                        0.0 if jitter is None else float(jitter), n_features, residual_fn, paths)


_DEFAULTS = {False: AdaptOptions(), True: AdaptOptions(extrapolate=True)}


@dataclass
class Preparation:
    """Everything an adapted primitive needs, solved.

    Attributes:
        obs: the observations; kc: the correction kernel; paths: the sample paths (or None).
        weights: `(*B, D, K)` (or `(S, *B, D, K)`) standardised solve weights.
        residual: the residuals they solve for; chol: the masked Cholesky factor `(*, D, K, K)`.
        entry: the posterior cache's entry for these via times (or None).
        joint: ``k(t_o, [t_o, X, spare])`` from the preparation (or None); spare: the grid it
            covers beyond the training inputs (or None).
    """

    obs: Observations
    kc: Any
    paths: PosteriorPaths | None
    weights: torch.Tensor
    residual: torch.Tensor
    chol: torch.Tensor
    entry: FactorEntry | None
    joint: torch.Tensor | None
    spare: torch.Tensor | None


def _factor_entry(cache: PosteriorCache, opts: AdaptOptions, obs: Observations) -> FactorEntry | None:
    """The model's cache entry for this layout of via times; None where caching does not apply
    (user kernels, masked or noisy observations, per-set times, jitter)."""
    if not isinstance(opts.kernel, str) or not obs.all_active or obs.any_noise or obs.times.dim() != 1 \
            or opts.jitter != 0.0:
        return None
    return cache.factor_entry((opts.kernel, obs.blocks, obs.time_key))


def _resolve_close(state: PosteriorState, obs: Observations, entry: FactorEntry | None) -> FactorEntry | None:
    """Via-points closer than the kernel resolves: merged when they agree, else an error; decided
    once per cached layout (it depends on the times only)."""
    if entry is not None and entry.separated:
        return entry
    if needs_merge(state, obs.time_key if obs.time_key is not None else obs.block_times(0)):
        merge_close(obs, state.kernel.lengthscale)
        if not obs.all_active:
            return None  # a merge changed the layout
    if entry is not None:
        entry.separated = True
    return entry


def _joint_kernel(state: PosteriorState, obs: Observations, spare: torch.Tensor | None) -> torch.Tensor:
    """``k(t_o, [t_o, X, spare])`` `(D, K, K + N [+ T])` in one kernel call."""
    parts = [obs.times, state.train_t] if spare is None else [obs.times, state.train_t, spare]
    both = torch.cat(parts)
    if len(obs.blocks) == 1 and obs.blocks[0][0] == 0:
        return value_kernel(state.views, obs.times, both)  # plain values: no module call, no autograd
    zeros = torch.zeros(both.shape[0] - obs.times.shape[0], dtype=torch.long, device=both.device)
    return state.kernel(obs.times, both, obs.orders, torch.cat([obs.orders, zeros]))


def _prior_at_observations(state: PosteriorState, cache: PosteriorCache, kc: Any, obs: Observations,
                           entry: FactorEntry | None, paths: PosteriorPaths | None, batch_dims: int):
    """The prior at the observations `(*, D, K)` (standardised), the Gram matrix when it came out
    of the same kernel call, and that call's joint evaluation and spare grid."""
    if paths is not None:
        prior_obs = paths.at_observations(obs)  # (S, *Bt, D, K)
        while prior_obs.dim() < batch_dims + 3:
            prior_obs = prior_obs.unsqueeze(1)
        return prior_obs, None, None, None
    if entry is not None and entry.prior_obs is not None:
        return entry.prior_obs, None, None, None
    gram = joint = spare = None
    if kc is state.kernel and obs.times.dim() == 1:
        spare = cache.last_grid
        joint = _joint_kernel(state, obs, spare)
        k, n = obs.times.shape[-1], state.train_t.shape[0]
        gram = joint.narrow(-1, 0, k)
        # k(t_o, X) alpha, as the mean on a grid is computed: the same rounding, so a grid through
        # the via times meets them to the last digit in float32 too
        prior_obs = torch.matmul(joint.narrow(-1, k, n), state.weights_column).squeeze(-1)
    else:
        prior_obs = state.mean(obs.times, obs.order_arg)  # (*Bt, D, K)
    if entry is not None:
        entry.prior_obs = prior_obs
    return prior_obs, gram, joint, spare


def _solve(kc: Any, obs: Observations, residual: torch.Tensor, jitter: float, entry: FactorEntry | None,
           gram: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
    """Weights and factor: a cached factor is reused (its accuracy decided once, on its first
    reuse, and checked for every residual where it is not well conditioned)."""
    factor = None if entry is None else entry.factor
    if factor is not None:
        chol, system = factor
        weights = torch.cholesky_solve(residual.unsqueeze(-1), chol).squeeze(-1)
        if entry.safe is None:
            entry.safe = well_conditioned(system)
        if not entry.safe:
            check_misfit(system, weights, residual)
        return weights, chol
    if gram is None:
        gram = kc(obs.times, obs.times, obs.order_arg, obs.order_arg)  # (*Bt, D, K, K)
    weights, chol, system = solve_weights(gram, residual, None if obs.all_active else obs.active,
                                          obs.noise if obs.any_noise else None, jitter)
    if entry is not None:
        entry.factor = (chol, system)  # one assignment: other threads see both or neither
    return weights, chol


def prepare(state: PosteriorState, vias: ViaPoints, opts: AdaptOptions,
            cache: PosteriorCache | None = None) -> Preparation:
    """Validate ``vias`` against the model's posterior ``state`` and solve the update, reading
    and filling ``cache`` (the posterior's :class:`~torchpwlfd.posterior_cache.PosteriorCache`;
    default ``state.cache``)."""
    cache = state.cache if cache is None else cache
    obs = build_observations(state, vias, speed_factor=opts.speed_factor, extrapolate=opts.extrapolate,
                             check_resolution=False, cache=cache)
    kc = correction_kernel(state, opts.kernel)
    entry = _resolve_close(state, obs, _factor_entry(cache, opts, obs))
    paths = None
    if opts.n_samples is not None:
        # paths= : sample paths drawn before (an Adapter's), corrected again
        paths = opts.paths if opts.paths is not None else PosteriorPaths(state, opts.n_samples, opts.n_features,
                                                                         opts.generator)
    prior_obs, gram, joint, spare = _prior_at_observations(state, cache, kc, obs, entry, paths,
                                                           len(vias.batch_shape))
    residual = obs.targets - prior_obs if opts.residual_fn is None else opts.residual_fn(obs, prior_obs)
    weights, chol = _solve(kc, obs, residual, opts.jitter, entry, gram)
    return Preparation(obs, kc, paths, weights, residual, chol, entry, joint, spare)
