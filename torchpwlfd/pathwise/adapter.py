"""Real-time re-adaptation for via-points whose times stay fixed while their values move."""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from torchpwlfd._threads import elements, latency_path
from torchpwlfd._validation import as_float_tensor, warn_at_caller
from torchpwlfd.pathwise.adapted import AdaptedPrimitive, posterior_state_of
from torchpwlfd.pathwise.solve import MISFIT_WARNING
from torchpwlfd.pathwise.update import apply_correction, block_diagonal
from torchpwlfd.viapoints import ViaPoints

__all__ = ["Adapter"]


class Adapter(nn.Module):
    """Real-time re-adaptation for via-points whose *times* stay fixed and values move.

    The weights ``W = k_c(t, t_o) [k_c(t_o, t_o) + Sigma]^-1`` on the grid ``t`` and the learned
    mean there are computed once; each :meth:`update` is then one small product:

        h_post(t) = m(t) + W (y_o - m(t_o))

    Args:
        model: a fitted :class:`GPMovementPrimitive`.
        t_via: `(M,)` via-point times.
        t: `(T,)` the grid the trajectory is wanted on.
        direction: also constrain a direction of travel at every via-point (velocity + zero
            acceleration); then :meth:`update` takes ``direction=``.
        kernel: correction kernel, as in :meth:`GPMovementPrimitive.adapt`.
        speed_factor, jitter, extrapolate: as in :meth:`GPMovementPrimitive.adapt`.
        n_samples, generator, n_features: ``S`` posterior sample paths of the learned GP, drawn
            once here (as in :meth:`GPMovementPrimitive.adapt`) and corrected by every update:
            :meth:`update` then returns `(S, *B, T, D)`, the same paths moved to each new set of
            values, so a control loop can carry the primitive's uncertainty at loop rate.

    A via-point set with NaN (a missing detection) falls back to the general masked solve for that
    call (with the same sample paths), so the answer is always the exact update for the
    coordinates given. Its tensors are buffers (``weights`` `(D, T, K)`, ``prior_grid``,
    ``prior_obs``, ``t``, ``t_via``): ``.to()`` and ``state_dict()`` work as on any module.

    Example::

        adapter = model.adapter(t_via=torch.tensor([0.0, 1.0]), t=torch.linspace(0, 1, 200))
        traj = adapter.update(y_new)          # y_new (*B, 2, D) -> (*B, 200, D)
    """

    @latency_path(lambda self, model, t_via, t, *, n_samples=None, **_: elements(t_via, t, n_samples))
    def __init__(self, model: Any, t_via: Any, t: Any, *, direction: bool = False, kernel: Any = "learned",
                 speed_factor: float = 2.0, jitter: float | None = None, extrapolate: bool = False,
                 n_samples: int | None = None, generator: torch.Generator | None = None, n_features: int = 1024):
        super().__init__()
        state = posterior_state_of(model)
        dt = state.dtype
        t_via = as_float_tensor(t_via, "t_via", dtype=dt, device=state.device)
        if t_via.dim() != 1:
            raise ValueError(f"t_via must be 1-D (M,), got shape {tuple(t_via.shape)}")
        t = state.as_times(t, "t", extrapolate=extrapolate).to(dt)
        if not isinstance(direction, bool):
            raise TypeError(f"direction must be True or False, got {direction!r}")
        m, d = t_via.shape[0], state.n_dims
        zeros = torch.zeros((m, d), dtype=dt, device=state.device)
        template = ViaPoints(t=t_via, y=zeros, direction=torch.ones_like(zeros) if direction else None)
        adapted = AdaptedPrimitive(state, template, kernel=kernel, extrapolate=extrapolate, speed_factor=speed_factor,
                                   jitter=jitter, n_samples=n_samples, generator=generator, n_features=n_features)
        self.state, self.options, self.paths = state, adapted.options, adapted.paths  # none of them a module
        self.direction, self.n_samples, self.n_via = direction, n_samples, m
        obs = adapted.obs
        inv = self._inverse(adapted)
        cross = adapted.kc(obs.times, t, obs.order_arg, 0).transpose(-1, -2)  # (D, T, K)
        weights = (cross @ inv).contiguous()  # W in data units: the scale cancels for every order
        prior_grid, prior_obs = self._priors(adapted, t)
        self._buffers.update(t=t, t_via=t_via, weights=weights, blocks=block_diagonal(weights), prior_grid=prior_grid,
                             prior_obs=prior_obs, speed=speed_factor * state.mean_speed)

    @staticmethod
    def _inverse(adapted: AdaptedPrimitive) -> torch.Tensor:
        """``G^-1`` `(D, K, K)`, checked once: every update misses its via-points by
        ``(G G^-1 - I) r`` (each observation in units of its prior standard deviation, so values and
        derivatives compare)."""
        obs, chol = adapted.obs, adapted.chol
        eye = torch.eye(obs.times.shape[-1], dtype=chol.dtype, device=chol.device).expand(chol.shape)
        inv = torch.cholesky_solve(eye, chol)
        gram = adapted.kc(obs.times, obs.times, obs.order_arg, obs.order_arg)
        sd = gram.diagonal(dim1=-2, dim2=-1).sqrt()
        miss = float(((gram @ inv - eye) * sd.unsqueeze(-2) / sd.unsqueeze(-1)).abs().sum(-1).amax())
        if not miss <= MISFIT_WARNING:
            dtype = chol.dtype
            warn_at_caller(
                f"the via times of this Adapter are ill-conditioned for {dtype}: updates may miss the via-points by up "
                f"to {miss:.2g} x their residual; space them further apart{'; use float64' if dtype != torch.float64 else ''}")
        return inv

    @staticmethod
    def _priors(adapted: AdaptedPrimitive, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The prior on the grid and at the observations, data units: `(T, D)`, `(K, D)` for the
        mean; `(S, T, D)`, `(S, K, D)` for paths."""
        state, obs, paths = adapted.state, adapted.obs, adapted.paths
        offset = torch.where(obs.orders == 0, 1.0, 0.0).to(state.dtype) * state.offset_column  # values only
        if paths is None:
            at_obs = state.mean(obs.times, obs.order_arg)  # (D, K)
            on_grid = state.mean_on_grid(t, data_units=True)  # (T, D)
            return on_grid.contiguous(), torch.addcmul(offset, at_obs, state.scale_column).T.contiguous()
        on_grid = torch.addcmul(state.offset_column, paths(t, 0), state.scale_column)
        at_obs = paths.at_observations(obs) * state.scale_column + offset
        return on_grid.transpose(-1, -2).contiguous(), at_obs.transpose(-1, -2).contiguous()

    def _apply(self, fn, recurse=True):
        super()._apply(fn, recurse)
        state = self.state.converted(fn)
        self.state, self.paths = state, None if self.paths is None else self.paths.converted(fn, state)
        return self

    def _targets(self, y: torch.Tensor, direction: Any) -> tuple[torch.Tensor, torch.Tensor | None, bool]:
        """The observation targets `(*B, K, D)` in data units, the checked directions, and whether
        any coordinate is NaN (free)."""
        if not self.direction:
            return y, None, not bool(torch.isfinite(y).all())
        if direction is None:
            raise ValueError("this Adapter constrains directions: pass direction=")
        direction = as_float_tensor(direction, "direction", dtype=y.dtype, allow_nan=True)
        if direction.shape != y.shape:
            raise ValueError(f"direction must have the shape of y {tuple(y.shape)}, got {tuple(direction.shape)}")
        if bool(torch.isnan(y).any()) or bool(torch.isnan(direction).any()):
            return y, direction, True
        norm = direction.norm(dim=-1, keepdim=True)
        if (norm <= torch.finfo(norm.dtype).eps).any():
            raise ValueError("direction has a zero-length row; give a non-zero direction or NaN for none")
        unit = direction / norm
        return torch.cat([y, unit * self.speed, torch.zeros_like(y)], dim=-2), direction, False

    @latency_path(lambda self, y, *_, **__: elements(y, self._buffers["t"], self.n_samples) // max(self.n_via, 1))
    def update(self, y: Any, direction: Any = None) -> torch.Tensor:
        """New via values `(*B, M, D)` (and directions `(*B, M, D)`) -> trajectory `(*B, T, D)`
        (`(S, *B, T, D)` with sample paths). NaN: that coordinate is free for this call."""
        state = self.state
        y = as_float_tensor(y, "y", dtype=state.dtype, allow_nan=True)
        if y.shape[-2:] != (self.n_via, state.n_dims):
            raise ValueError(f"y must have shape (*B, {self.n_via}, {state.n_dims}), got {tuple(y.shape)}")
        if y.device != state.device:
            raise ValueError(f"y is on {y.device} but the Adapter is on {state.device}; move one with .to()")
        target, direction, free = self._targets(y, direction)
        b = self._buffers
        if free:
            opts = self.options
            vias = ViaPoints(t=b["t_via"], y=y, direction=direction)
            return AdaptedPrimitive(state, vias, kernel=opts.kernel, extrapolate=opts.extrapolate,
                                    speed_factor=opts.speed_factor, jitter=opts.jitter, n_samples=self.n_samples,
                                    paths=self.paths)(b["t"])
        prior_grid, prior_obs = b["prior_grid"], b["prior_obs"]
        if self.paths is None:
            residual = (target - prior_obs).transpose(-1, -2)  # (*B, D, K)
            return apply_correction(b["weights"], residual, prior_grid, b["blocks"])
        batch = target.dim() - 2
        s = prior_grid.shape[0]
        residual = (target - prior_obs.reshape(s, *([1] * batch), *prior_obs.shape[1:])).transpose(-1, -2)
        prior = prior_grid.reshape(s, *([1] * batch), *prior_grid.shape[1:])
        return apply_correction(b["weights"], residual, prior, None)
