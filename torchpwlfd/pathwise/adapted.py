"""The adapted primitive: a module that evaluates the corrected mean (or sample paths) on any
time grid."""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from torchpwlfd._threads import elements, latency_path
from torchpwlfd.pathwise.correction_kernels import correction_kernel
from torchpwlfd.pathwise.observations import Observations
from torchpwlfd.pathwise.prepare import SPARE_GRID_LIMIT, AdaptOptions, Preparation, check_options, prepare
from torchpwlfd.pathwise.update import apply_correction, block_diagonal
from torchpwlfd.posterior import PosteriorState
from torchpwlfd.viapoints import ViaPoints

__all__ = ["AdaptedPrimitive", "posterior_state_of"]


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
        self._install(state, opts, prepare(state, via_points, opts), via_points)

    def _install(self, state: PosteriorState, opts: AdaptOptions, prep: Preparation, vias: ViaPoints) -> None:
        obs = prep.obs
        # plain attributes and a direct buffer update: adapt() sits on the real-time path
        self.__dict__.update(
            state=state, options=opts, kc=prep.kc, kernel_name=opts.kernel_name, obs=obs, paths=prep.paths,
            n_samples=opts.n_samples, via_points=vias, batch_shape=vias.batch_shape, _entry=prep.entry,
            _joint=prep.joint, _spare=prep.spare, _grid=None, _cross_t=None, _prior_data=None, _blocks=None)
        self._buffers.update(weights=prep.weights, weights_data=prep.weights * state.scale_column,
                             residual=prep.residual, chol=prep.chol, via_times=obs.times, via_orders=obs.orders,
                             via_active=obs.active)

    def _apply(self, fn, recurse=True):
        super()._apply(fn, recurse)
        b, obs = self._buffers, self.obs
        state = self.state.converted(fn)
        obs = Observations(times=b["via_times"], orders=b["via_orders"], targets=fn(obs.targets), active=b["via_active"],
                           noise=fn(obs.noise), via_index=fn(obs.via_index), blocks=obs.blocks, all_active=obs.all_active,
                           any_noise=obs.any_noise, time_key=obs.time_key)
        self.__dict__.update(
            state=state, kc=correction_kernel(state, self.options.kernel), obs=obs,
            paths=None if self.paths is None else self.paths.converted(fn, state),
            _entry=None, _joint=None, _spare=None, _grid=None, _cross_t=None, _prior_data=None, _blocks=None)
        return self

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

    def _cached_cross(self, t: torch.Tensor) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        """``k_c(t_o, t)`` from the model's factor cache or this preparation's joint kernel call."""
        entry, state = self._entry, self.state
        if entry is not None:
            grid, cached = entry.get("cross", (None, None))
            if _same_grid(grid, t):
                return grid, cached
        joint, spare = self._joint, self._spare
        if joint is not None and state.is_training_grid(t):
            # the grid is the training inputs: k(t_o, t) is a part of the joint evaluation
            state.last_grid = None  # the next adaptation prepares no other grid
            return state.train_t, joint.narrow(-1, self.obs.times.shape[-1], state.train_t.shape[0])
        if joint is not None and _same_grid(spare, t):
            return spare, joint.narrow(-1, joint.shape[-1] - spare.shape[0], spare.shape[0])  # prepared at adapt
        return None, None

    def _on_grid(self, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``k_c(t_o, t)`` `(*Bt, D, K, T)` and the prior in data units on grid ``t``, cached per grid.

        The cross-covariance is kept as ``k_c(t_o, t)``: the layout in which one set's correction
        ``w^T k_c(t_o, t)`` is a fast product. The prior is `(D, T)` for the mean of one set,
        `(T, D)` for the mean of a batch, `(S, 1.., T, D)` for paths."""
        if _same_grid(self._grid, t):
            return self._cross_t, self._prior_data
        state, entry = self.state, self._entry
        one_mean = self.paths is None and self._buffers["weights"].dim() == 2
        grid, cross_t = self._cached_cross(t)
        blocks = None
        if cross_t is not None and entry is not None and entry.get("cross", (None,))[0] is grid:
            blocks = entry.get("blocks")
        if cross_t is None:
            cross_t = self.kc(self.obs.times, t, self.obs.order_arg, 0)  # (*Bt, D, K, T)
            grid = t.clone()  # one private copy of the grid for every cache below
            if self.kc is state.kernel and t.dim() == 1 and t.shape[0] <= SPARE_GRID_LIMIT:
                state.last_grid = grid  # the next adaptation prepares it too
        if blocks is None and cross_t.dim() == 3 and not one_mean:
            blocks = block_diagonal(cross_t.transpose(-1, -2))
        if entry is not None:
            entry["cross"] = (grid, cross_t)
            entry["blocks"] = blocks
        prior = self._prior_on(grid, one_mean)
        self.__dict__.update(_grid=grid, _cross_t=cross_t, _prior_data=prior, _blocks=blocks)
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
            out = apply_correction(cross_t.transpose(-1, -2), w, prior, self._blocks)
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
        if order > getattr(self.kc, "max_order", 2):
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
