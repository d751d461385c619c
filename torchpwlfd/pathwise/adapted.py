"""The adapted primitive: a module that evaluates the corrected mean (or sample paths) on any
time grid.

Its parts are typed: :class:`_Adaptation` what the preparation solved (fixed), :class:`_OnGrid`
the kernel values on the grid evaluated last (replaced per grid), the solved tensors buffers.
Other corrections on top of this one (the obstacle route) read :attr:`AdaptedPrimitive.via_correction`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from torchpwlfd._threads import elements, latency_path
from torchpwlfd.pathwise.correction_kernels import CorrectionKernel, correction_kernel
from torchpwlfd.pathwise.observations import Observations
from torchpwlfd.pathwise.paths import PosteriorPaths
from torchpwlfd.pathwise.prepare import SPARE_GRID_LIMIT, AdaptOptions, Preparation, check_options, prepare
from torchpwlfd.pathwise.update import apply_correction, block_diagonal
from torchpwlfd.posterior import PosteriorState
from torchpwlfd.posterior_cache import CrossOnGrid, FactorEntry
from torchpwlfd.viapoints import ViaPoints

__all__ = ["AdaptedPrimitive", "ViaCorrection", "posterior_state_of"]


def posterior_state_of(model: Any) -> PosteriorState:
    """The :class:`~torchpwlfd.posterior.PosteriorState` of a fitted model (or the state itself)."""
    if isinstance(model, PosteriorState):
        return model
    state = getattr(model, "posterior_state", None)
    if state is None:
        raise TypeError(f"model must be a fitted GPMovementPrimitive, got {type(model).__name__}")
    return state()


def _same_grid(grid: torch.Tensor | None, t: torch.Tensor) -> bool:
    return grid is not None and (grid is t or (grid.shape == t.shape and torch.equal(grid, t)))


def _output_elements(adapted: "AdaptedPrimitive", t: Any, *rest: Any) -> int:
    """`(S, *B, D) x T`: the size of an evaluation's output (the latency scope's estimate)."""
    return elements(adapted._buffers["weights"].shape[:-1], t)


@dataclass(frozen=True)
class ViaCorrection:
    """The via-point correction of an :class:`AdaptedPrimitive`, as a further correction reads it.

    Attributes:
        kernel: the correction kernel ``k_c`` (standardised units).
        obs: the via-point observations.
        chol: `(*, D, K, K)` the masked Cholesky factor of ``k_c(t_o, t_o) + Sigma``.
        scale: `(D,)` the posterior's output scale (data = offset + scale * standardised).
    """

    kernel: CorrectionKernel
    obs: Observations
    chol: torch.Tensor
    scale: torch.Tensor


# slots, not frozen: these records are built on every adaptation (a frozen dataclass's constructor
# costs 4x as much) and never changed after it, only replaced whole
@dataclass(slots=True)
class _Adaptation:
    """What one adaptation solved and keeps: the posterior, the options, the correction kernel,
    the observations, the sample paths (or None), the via-points; the memo of the grid
    evaluated last; and the preparation's links into the posterior's cache (``entry``) and its
    joint kernel call (``joint``, ``spare``), None after a conversion."""

    state: PosteriorState
    options: AdaptOptions
    kc: CorrectionKernel
    obs: Observations
    paths: PosteriorPaths | None
    via_points: ViaPoints
    memo: _GridMemo
    entry: FactorEntry | None = None
    joint: torch.Tensor | None = None
    spare: torch.Tensor | None = None


@dataclass(slots=True)
class _OnGrid:
    """``k_c(t_o, t)`` on the grid evaluated last, its block-diagonal form and the prior there."""

    grid: torch.Tensor | None = None
    cross_t: torch.Tensor | None = None
    prior_data: torch.Tensor | None = None
    blocks: torch.Tensor | None = None


_NO_GRID = _OnGrid()


class _GridMemo:
    """Holds the :class:`_OnGrid` of the grid evaluated last, replaced by one assignment (so a
    thread reading it sees one grid's values, never a mix)."""

    __slots__ = ("on",)

    def __init__(self) -> None:
        self.on = _NO_GRID


class AdaptedPrimitive(nn.Module):
    """A primitive adapted to via-points; evaluate it on any time grid.

    Built by :meth:`GPMovementPrimitive.adapt` (which documents the arguments); the fitted model
    is shared, never changed.

    Calling ``adapted(t)`` with ``t (T,)`` returns `(*B, T, D)` for the mean prior, or
    `(S, *B, T, D)` for ``n_samples = S`` sample paths. The numerics run in the module's dtype
    (the model's, or the one given to ``.to()``); the result has the lower precision of that and
    ``t``'s. Its tensors are buffers: ``.to(dtype/device)``, ``.double()`` and ``state_dict()``
    work as on any module (``.to()`` converts a private copy of the model's posterior too).

    Buffers: ``weights`` `(*B, D, K)` standardised solve weights (`(S, *B, D, K)` for paths),
    ``weights_data`` the same in data units, ``residual`` what they solve for, ``chol`` the masked
    Cholesky factor `(*, D, K, K)`, ``via_times`` `(*Bt, K)`, ``via_orders`` `(K,)` and
    ``via_active`` `(*B, D, K)` the observations (``K`` scalar observations per dimension).
    """

    @latency_path(lambda self, model, via_points, *, n_samples=None, **_: elements(via_points.y, n_samples))
    def __init__(self, model: Any, via_points: ViaPoints, *, n_samples: int | None = None,
                 generator: torch.Generator | None = None, kernel: Any = "learned", extrapolate: bool = False,
                 speed_factor: float = 2.0, jitter: float | None = None, n_features: int = 1024,
                 residual_fn=None, paths=None):
        super().__init__()
        state = posterior_state_of(model)
        opts = check_options(n_samples, generator, kernel, extrapolate, speed_factor, jitter, n_features,
                             residual_fn, paths)
        self._install(state, opts, prepare(state, via_points, opts, state.cache), via_points)

    def _install(self, state: PosteriorState, opts: AdaptOptions, prep: Preparation, vias: ViaPoints) -> None:
        obs = prep.obs
        # one attribute: adapt() sits on the real-time path
        self._adaptation = _Adaptation(state, opts, prep.kc, obs, prep.paths, vias, _GridMemo(), prep.entry,
                                       prep.joint, prep.spare)
        # a direct buffer update: adapt() sits on the real-time path
        self._buffers.update(weights=prep.weights, weights_data=prep.weights * state.scale_column,
                             residual=prep.residual, chol=prep.chol, via_times=obs.times, via_orders=obs.orders,
                             via_active=obs.active)

    def _apply(self, fn, recurse=True):
        super()._apply(fn, recurse)
        b, old = self._buffers, self._adaptation
        obs, state = old.obs, old.state.converted(fn)
        obs = Observations(times=b["via_times"], orders=b["via_orders"], targets=fn(obs.targets), active=b["via_active"],
                           noise=fn(obs.noise), via_index=fn(obs.via_index), blocks=obs.blocks, all_active=obs.all_active,
                           any_noise=obs.any_noise, time_key=obs.time_key)
        paths = None if old.paths is None else old.paths.converted(fn, state)
        self._adaptation = _Adaptation(state, old.options, correction_kernel(state, old.options.kernel), obs, paths,
                                       old.via_points, _GridMemo())
        return self

    # --- the parts -----------------------------------------------------------------------

    @property
    def state(self) -> PosteriorState:
        """The posterior corrected (the model's, or a converted private copy after ``.to()``)."""
        return self._adaptation.state

    @property
    def options(self) -> AdaptOptions:
        return self._adaptation.options

    @property
    def kc(self) -> CorrectionKernel:
        """The correction kernel ``k_c``."""
        return self._adaptation.kc

    @property
    def kernel_name(self) -> str:
        return self._adaptation.options.kernel_name

    @property
    def obs(self) -> Observations:
        """The via-point observations."""
        return self._adaptation.obs

    @property
    def paths(self) -> PosteriorPaths | None:
        """The sample paths corrected (None for the mean prior)."""
        return self._adaptation.paths

    @property
    def n_samples(self) -> int | None:
        return self._adaptation.options.n_samples

    @property
    def via_points(self) -> ViaPoints:
        return self._adaptation.via_points

    @property
    def batch_shape(self) -> torch.Size:
        return self._adaptation.via_points.batch_shape

    @property
    def via_correction(self) -> ViaCorrection:
        """The via-point correction's kernel, observations, factor and output scale: what a
        further correction on top of this one (:func:`torchpwlfd.obstacles.adapt`) reads."""
        a = self._adaptation
        return ViaCorrection(a.kc, a.obs, self._buffers["chol"], a.state.scale)

    def condition_number(self) -> torch.Tensor:
        """2-norm condition number of each masked Gram matrix ``k_c(t_o, t_o) + Sigma``: `(*B, D)`
        (or `(S, *B, D)`). The via-point values are met to about ``cond x 1e-16`` relative in
        float64 (``cond x 6e-8`` in float32)."""
        return torch.linalg.cond(self.chol).pow(2).expand(self.weights.shape[:-1])

    # --- the grid ------------------------------------------------------------------------

    def _times(self, t: Any) -> tuple[torch.Tensor, torch.Tensor]:
        """``t`` validated, and in the numerics' dtype."""
        state = self.state
        t_in = state.as_times(t, "t", extrapolate=self.options.extrapolate)
        return t_in, t_in if t_in.dtype == state.dtype else t_in.to(state.dtype)

    def _output(self, out: torch.Tensor, t_in: torch.Tensor) -> torch.Tensor:
        dtype = t_in.dtype if self.state.dtype == torch.float64 else self.state.dtype
        return out if out.dtype == dtype else out.to(dtype)

    def _cached_cross(self, t: torch.Tensor) -> CrossOnGrid | None:
        """``k_c(t_o, t)`` from the posterior's factor cache or this preparation's joint kernel call
        (blocks None: not known)."""
        a = self._adaptation
        cached = None if a.entry is None else a.entry.cross
        if cached is not None and _same_grid(cached.grid, t):
            return cached
        joint, spare, state = a.joint, a.spare, a.state
        if joint is not None and state.is_training_grid(t):
            # the grid is the training inputs: k(t_o, t) is a part of the joint evaluation
            state.cache.last_grid = None  # the next adaptation prepares no other grid
            return CrossOnGrid(state.train_t, joint.narrow(-1, a.obs.times.shape[-1], state.train_t.shape[0]), None)
        if joint is not None and _same_grid(spare, t):  # prepared at adapt
            return CrossOnGrid(spare, joint.narrow(-1, joint.shape[-1] - spare.shape[0], spare.shape[0]), None)
        return None

    def _on_grid(self, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``k_c(t_o, t)`` `(*Bt, D, K, T)` and the prior in data units on grid ``t``, cached per grid.

        The cross-covariance is kept as ``k_c(t_o, t)``: the layout in which one set's correction
        ``w^T k_c(t_o, t)`` is a fast product. The prior is `(D, T)` for the mean of one set,
        `(T, D)` for the mean of a batch, `(S, 1.., T, D)` for paths."""
        a = self._adaptation
        on = a.memo.on
        if _same_grid(on.grid, t):
            return on.cross_t, on.prior_data
        state, kc = a.state, a.kc
        one_mean = a.paths is None and self._buffers["weights"].dim() == 2
        cached = self._cached_cross(t)
        if cached is None:
            cross_t = kc(a.obs.times, t, a.obs.order_arg, 0)  # (*Bt, D, K, T)
            grid, blocks = t.clone(), None  # one private copy of the grid for every cache below
            if kc is state.kernel and t.dim() == 1 and t.shape[0] <= SPARE_GRID_LIMIT:
                state.cache.last_grid = grid  # the next adaptation prepares it too
        else:
            grid, cross_t, blocks = cached.grid, cached.cross_t, cached.blocks
        if blocks is None and cross_t.dim() == 3 and not one_mean:
            blocks = block_diagonal(cross_t.transpose(-1, -2))
        if a.entry is not None and not (cached is not None and cached is a.entry.cross and cached.blocks is blocks):
            a.entry.cross = CrossOnGrid(grid, cross_t, blocks)  # one assignment: other threads see all or none
        prior = self._prior_on(grid, one_mean)
        a.memo.on = _OnGrid(grid, cross_t, prior, blocks)
        return cross_t, prior

    def _prior_on(self, grid: torch.Tensor, one_mean: bool) -> torch.Tensor:
        state = self.state
        if self.paths is None:
            return state.mean_on_grid(grid, data_units=True, dims_first=one_mean)  # (D, T) / (T, D)
        prior = self.paths(grid, 0)  # (S, D, T)
        prior = prior.reshape(prior.shape[0], *([1] * len(self.batch_shape)), *prior.shape[1:])
        return torch.addcmul(state.offset_column, prior, state.scale_column).transpose(-1, -2)

    # --- evaluation ----------------------------------------------------------------------

    @latency_path(_output_elements)
    def forward(self, t: Any) -> torch.Tensor:
        """Adapted trajectory at times ``t (T,)``: `(*B, T, D)` or `(S, *B, T, D)`.

        ``h_post(t) = h_prior(t) + k_c(t, t_o) w``, ``w = [k_c(t_o, t_o) + Sigma]^-1 (y_o - h_prior(t_o))``
        """
        t_in, ts = self._times(t)
        cross_t, prior = self._on_grid(ts)
        w = self._buffers["weights_data"]
        if prior.dim() == 2 and w.dim() == 2 and cross_t.dim() == 3:
            # one set, mean prior: (D, 1, K) x (D, K, T) on top of the mean (D, T), returned as (T, D)
            out = torch.baddbmm(prior.unsqueeze(1), w.unsqueeze(1), cross_t).squeeze(1).transpose(0, 1)
        else:
            out = apply_correction(cross_t.transpose(-1, -2), w, prior, self._adaptation.memo.on.blocks)
        return self._output(out, t_in)

    @latency_path(_output_elements)
    def correction(self, t: Any) -> torch.Tensor:
        """The correction alone, standardised: `(*B, D, T)` or `(S, *B, D, T)`."""
        return (self.weights.unsqueeze(-2) @ self._on_grid(self._times(t)[1])[0]).squeeze(-2)

    @latency_path(_output_elements)
    def prior(self, t: Any) -> torch.Tensor:
        """The prior being corrected, in data units: `(T, D)` (mean) or `(S, 1.., T, D)` (paths)."""
        ts = self._times(t)[1]
        if self.paths is None:
            return self.state.mean_on_grid(ts, data_units=True)
        return self._on_grid(ts)[1]

    @latency_path(_output_elements)
    def correction_data(self, t: Any) -> torch.Tensor:
        """The correction in data units: `(*B, T, D)` or `(S, *B, T, D)`."""
        cross_t = self._on_grid(self._times(t)[1])[0]
        return torch.einsum("...dkt,...dk->...td", cross_t, self.weights_data)

    @latency_path(_output_elements)
    def derivative(self, t: Any, order: int = 1) -> torch.Tensor:
        """``d^order/dt^order`` of the adapted trajectory, same shapes as :meth:`forward`."""
        if isinstance(order, bool) or order not in (0, 1, 2):
            raise ValueError(f"order must be 0, 1 or 2, got {order!r}")
        if order > self.kc.max_order:
            raise ValueError(f"order {order} exceeds what the correction kernel supports")
        t_in, ts = self._times(t)
        state = self.state
        cross = self.kc(ts, self.obs.times, order, self.obs.order_arg)
        corr = torch.einsum("...dtk,...dk->...td", cross, self.weights_data)
        if self.paths is None:
            prior = state.mean(ts, order)
        else:
            prior = self.paths(ts, order)
            prior = prior.reshape(prior.shape[0], *([1] * len(self.batch_shape)), *prior.shape[1:])
        return self._output(corr + state.to_data(prior, order), t_in)

    @latency_path(_output_elements)
    def variance(self, t: Any) -> torch.Tensor:
        """``k_c(t, t) - k_c(t, t_o) G^-1 k_c(t_o, t)`` per dimension, `(*B, T, D)`, data units.

        With ``kernel="posterior"`` this is the posterior variance given demonstrations and
        via-points (0 at exact via-points).
        """
        t_in, ts = self._times(t)
        cross_t = self._on_grid(ts)[0] * self.via_active.unsqueeze(-1).to(ts.dtype)  # (*B, D, K, T)
        v = torch.linalg.solve_triangular(self.chol, cross_t, upper=False)
        var = self.kc.diag(ts) - v.pow(2).sum(-2)
        return self._output((var.clamp_min(0) * self.state.scale_column.pow(2)).transpose(-1, -2), t_in)
