"""The fitted GP's posterior given the demonstrations, as adaptation reads it.

:class:`PosteriorState` is the explicit, immutable contract between
:class:`~torchpwlfd.GPMovementPrimitive` (which builds it after ``fit``, ``load_state_dict`` or
``.to()``) and :mod:`torchpwlfd.pathwise` (which only reads it): the kernel, the training data,
the solved weights and factor, the standardisation, the time range, the mean speed and the
learned mean at any times and orders. What adaptation caches lives in the state's
:class:`~torchpwlfd.posterior_cache.PosteriorCache` (one per state, with its own lock), so a new
state is the one place where every cache starts empty.

Units: the GPs work on standardised outputs ``(y - offset) / scale`` per dimension.
"""

from __future__ import annotations

import dataclasses
import threading
from dataclasses import InitVar, dataclass, field
from typing import Any, Callable

import torch

from torchpwlfd._validation import as_float_tensor, warn_at_caller
from torchpwlfd.kernels import TimeKernel
from torchpwlfd.posterior_cache import PosteriorCache

__all__ = ["PosteriorState", "RESOLUTION", "learned_mean", "learned_mean_speed"]

# Observations of the same order on the same dimension closer than this fraction of the kernel's
# lengthscale are merged when they agree and rejected when they do not.
RESOLUTION = 1e-6
_MEAN_CHUNK = 1 << 17  # kernel values per dimension in one row chunk of the learned mean


def learned_mean(kernel: TimeKernel, train_t: torch.Tensor, weights_column: torch.Tensor, t: torch.Tensor,
                 order: torch.Tensor | int = 0) -> torch.Tensor:
    """``d^order/dt^order`` of the standardised posterior mean ``k(t, X) weights``: `(*batch, D, T)`
    for ``t (*batch, T)`` (``weights_column`` `(D, N, 1)`, ``order`` an int or per-time tensor).

    In row chunks of about 2**17 kernel values per dimension on long 1-D grids (cache-sized:
    1.5x faster for 1000 x 1000 here than one `(D, T, N)` tensor)."""
    n = train_t.shape[0]
    # derivatives keep more temporaries per kernel value: smaller chunks (measured 2x faster for
    # the 512 x 500 velocity of fit)
    rows = max(1, _MEAN_CHUNK // max(1, n) // (4 if isinstance(order, int) and order else 1))
    if t.dim() != 1 or t.shape[0] <= 2 * rows or not isinstance(order, int):
        return (kernel(t, train_t, order, 0) @ weights_column).squeeze(-1)
    return torch.cat([(kernel(t[i:i + rows], train_t, order, 0) @ weights_column).squeeze(-1)
                      for i in range(0, t.shape[0], rows)], dim=-1)


def learned_mean_speed(kernel: TimeKernel, train_t: torch.Tensor, weights: torch.Tensor, scale: torch.Tensor,
                       time_range: tuple[float, float]) -> torch.Tensor:
    """Mean speed `()` of the learned mean over ``time_range`` (data units per second), on 512
    points: its derivative where the kernel has one, else central differences (matern12 is not
    differentiable). ``weights`` `(D, N)`, ``scale`` `(D,)`."""
    lo, hi = time_range
    grid = torch.linspace(lo, hi, 512, dtype=train_t.dtype, device=train_t.device)
    column = weights.unsqueeze(-1)
    if kernel.max_order >= 1:
        velocity = learned_mean(kernel, train_t, column, grid, 1)
    else:
        velocity = torch.gradient(learned_mean(kernel, train_t, column, grid, 0), spacing=(grid,), dim=-1)[0]
    return (velocity.T * scale).norm(dim=-1).mean()


@dataclass(frozen=True, eq=False)
class PosteriorState:
    """The learned posterior, immutable; its caches are in ``cache``.

    Attributes:
        kernel: the learned :class:`~torchpwlfd.kernels.TimeKernel` (standardised units).
        train_t: `(N,)` training times (seconds; demonstrations and initial via-points).
        train_y: `(D, N)` standardised training targets.
        train_noise: `(D, N)` standardised noise variances of the training targets.
        weights: `(D, N)` ``(K_XX + R)^-1 y``, so the mean is ``k(t, X) weights``.
        factor: `(D, N, N)` lower Cholesky factor of ``K_XX + R``.
        offset, scale: `(D,)` data = ``offset + scale * standardised``.
        mean_speed: `()` mean speed of the learned mean (data units per second; see
            :func:`learned_mean_speed`), given at construction.
        time_range: ``(t_min, t_max)`` the demonstrated time range in seconds (floats).
        key: what the model checks to tell whether this state is still its own.
        cache: the :class:`~torchpwlfd.posterior_cache.PosteriorCache` of this posterior (a new
            one unless given); ``train_mean`` `(D, N)`, the standardised learned mean on
            ``train_t`` when known, seeds it.
        dtype, device, n_dims: of the numerics (derived).
        lock: the cache's lock, so that several threads may adapt one model at once.

    Methods give the learned mean at any times and derivative orders (:meth:`mean`) and on grids
    seen before (:meth:`mean_on_grid`, cached).
    """

    kernel: TimeKernel
    train_t: torch.Tensor
    train_y: torch.Tensor
    train_noise: torch.Tensor
    weights: torch.Tensor
    factor: torch.Tensor
    offset: torch.Tensor
    scale: torch.Tensor
    mean_speed: torch.Tensor
    time_range: tuple[float, float]
    _: dataclasses.KW_ONLY
    key: Any = None
    train_mean: InitVar[torch.Tensor | None] = None
    cache: PosteriorCache | None = None
    # derived in the constructor from the fields above
    dtype: torch.dtype = field(init=False, repr=False)
    device: torch.device = field(init=False, repr=False)
    n_dims: int = field(init=False, repr=False)
    views: Any = field(init=False, repr=False)
    weights_column: torch.Tensor = field(init=False, repr=False)
    inv_scale: torch.Tensor = field(init=False, repr=False)
    shift: torch.Tensor = field(init=False, repr=False)
    scale_column: torch.Tensor = field(init=False, repr=False)
    offset_column: torch.Tensor = field(init=False, repr=False)
    min_gap: float = field(init=False, repr=False)

    def __post_init__(self, train_mean: torch.Tensor | None) -> None:
        # derived once, read on every adaptation; set in the constructor, never changed after
        init = object.__setattr__
        init(self, "dtype", self.train_t.dtype)
        init(self, "device", self.train_t.device)
        init(self, "n_dims", int(self.weights.shape[0]))
        init(self, "views", self.kernel.views())
        init(self, "weights_column", self.weights.unsqueeze(-1))  # (D, N, 1)
        init(self, "inv_scale", 1.0 / self.scale)
        init(self, "shift", -self.offset / self.scale)  # standardised = y * inv_scale + shift
        init(self, "scale_column", self.scale[:, None])  # (D, 1)
        init(self, "offset_column", self.offset[:, None])
        init(self, "min_gap", RESOLUTION * self.views.max_lengthscale)  # closer via times are merged or rejected
        if self.cache is None:
            init(self, "cache", PosteriorCache(self.train_t, train_mean))

    @property
    def lock(self) -> threading.Lock:
        return self.cache.lock

    @property
    def last_grid(self) -> torch.Tensor | None:
        """The grid the last adaptation was evaluated on (kept in :attr:`cache`)."""
        return self.cache.last_grid

    # --- the learned mean ----------------------------------------------------------------

    def mean(self, t: torch.Tensor, order: torch.Tensor | int = 0) -> torch.Tensor:
        """``d^order/dt^order`` of the standardised posterior mean: `(*batch, D, T)` for
        ``t (*batch, T)`` (``order`` an int or per-time integer tensor; see :func:`learned_mean`)."""
        return learned_mean(self.kernel, self.train_t, self.weights_column, t, order)

    def mean_on_grid(self, t: torch.Tensor, data_units: bool = False, dims_first: bool = False) -> torch.Tensor:
        """The standardised mean `(D, T)` on grid ``t (T,)``; with ``data_units`` the mean in data
        units, `(T, D)` (`(D, T)` with ``dims_first``). The last 4 grids are kept."""
        item = self.cache.grid_mean(t, self._mean_of_grid)
        if not data_units:
            return item.standardised
        if item.data_dims_first is None:
            dims_first_mean = torch.addcmul(self.offset_column, item.standardised, self.scale_column)  # (D, T)
            item.data = dims_first_mean.T.contiguous()
            item.data_dims_first = dims_first_mean
        return item.data_dims_first if dims_first else item.data

    def _mean_of_grid(self, t: torch.Tensor) -> torch.Tensor:
        return self.mean(t, 0)

    def to_data(self, standardised: torch.Tensor, order: int = 0) -> torch.Tensor:
        """`(..., D, T)` standardised values (or derivatives) -> `(..., T, D)` data units."""
        out = (standardised * self.scale_column).transpose(-1, -2)
        return out + self.offset if order == 0 else out

    # --- inputs --------------------------------------------------------------------------

    def is_training_grid(self, t: torch.Tensor) -> bool:
        return t is self.train_t or (t.shape == self.train_t.shape and torch.equal(t, self.train_t))

    def as_times(self, t: Any, name: str = "t", *, extrapolate: bool = False) -> torch.Tensor:
        """``t`` validated as a finite 1-D float tensor on this state's device (its own dtype kept).

        Times outside the demonstrated range warn (naming it) unless ``extrapolate``: there the
        mean drifts back to the prior. A control loop evaluates on the same grid tensor again and
        again: a tensor validated before and not written to since (same in-place version counter)
        is not checked again."""
        seen = self.cache.validated
        if seen is not None and seen[0] is t and seen[1] == t._version:
            if not (seen[2] or extrapolate):
                self._warn_outside(name, seen[3])
            return t
        t = as_float_tensor(t, name)
        if t.dim() != 1:
            raise ValueError(f"{name} must be 1-D (T,), got shape {tuple(t.shape)}")
        if t.device != self.device:
            raise ValueError(f"{name} is on {t.device} but the model is on {self.device}; move one with .to()")
        inside, span = self._inside(t)
        if not (inside or extrapolate):
            self._warn_outside(name, span)
        if t.is_floating_point() and not t.requires_grad:
            self.cache.validated = (t, t._version, inside, span)
        return t
    def _inside(self, t: torch.Tensor) -> tuple[bool, tuple[float, float]]:
        """Whether ``t`` lies in the time range, to the rounding of ``t``'s dtype."""
        if t.numel() == 0:
            return True, self.time_range
        lo, hi = self.time_range
        t_lo, t_hi = torch.aminmax(t)
        t_lo, t_hi = t_lo.item(), t_hi.item()
        eps = max(torch.finfo(t.dtype).eps, torch.finfo(self.dtype).eps)  # either may have rounded the range
        slack = 4 * eps * max(abs(lo), abs(hi), 1.0)
        return (t_lo >= lo - slack and t_hi <= hi + slack), (t_lo, t_hi)

    def _warn_outside(self, name: str, span: tuple[float, float]) -> None:
        lo, hi = self.time_range
        warn_at_caller(
            f"{name} spans [{span[0]:.6g}, {span[1]:.6g}] s, beyond the demonstrated range [{lo:.6g}, {hi:.6g}] s: "
            "there the primitive drifts back to its prior; pass extrapolate=True if that is intended")

    # --- caches --------------------------------------------------------------------------

    def factor_entry(self, key: tuple):
        """The cache's entry for via-time layout ``key`` (:meth:`PosteriorCache.factor_entry`)."""
        return self.cache.factor_entry(key)

    def clear_factors(self) -> None:
        """Forget the factors kept per via-time layout (the learned mean on grids stays): what
        adaptation from scratch recomputes."""
        self.cache.clear_factors()

    def converted(self, fn: Callable[[torch.Tensor], torch.Tensor]) -> "PosteriorState":
        """A new state with every tensor passed through ``fn`` (``nn.Module._apply``'s function:
        dtype and device conversions) and empty caches; this state is unchanged."""
        k = self.kernel
        kernel = TimeKernel(k.spec, fn(k.outputscale), fn(k.lengthscale), fn(k.linear_variance), fn(k.center))
        lo, hi = fn(torch.tensor(self.time_range, dtype=self.dtype, device=self.device)).tolist()
        return PosteriorState(kernel, fn(self.train_t), fn(self.train_y), fn(self.train_noise), fn(self.weights),
                              fn(self.factor), fn(self.offset), fn(self.scale), fn(self.mean_speed), (lo, hi))
