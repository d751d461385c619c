"""The fitted GP's posterior given the demonstrations, as adaptation reads it.

:class:`PosteriorState` is the explicit contract between :class:`~torchpwlfd.GPMovementPrimitive`
(which builds it after ``fit``, ``load_state_dict`` or ``.to()``) and
:mod:`torchpwlfd.pathwise` (which only reads it): the kernel, the training data, the solved
weights and factor, the standardisation, the time range, the learned mean at any times and
orders, and every cache that adaptation keeps. The caches live here and nowhere else, so a new
state is the one place where they are all cleared.

Units: the GPs work on standardised outputs ``(y - offset) / scale`` per dimension.
"""

from __future__ import annotations

import threading
from typing import Any, Callable

import torch

from torchpwlfd._validation import as_float_tensor, warn_at_caller
from torchpwlfd.kernels import TimeKernel

__all__ = ["PosteriorState", "RESOLUTION"]

# Observations of the same order on the same dimension closer than this fraction of the kernel's
# lengthscale are merged when they agree and rejected when they do not.
RESOLUTION = 1e-6
_FACTOR_CACHE_SIZE = 8  # via-time layouts whose factors are kept
_GRID_CACHE_SIZE = 4  # grids whose learned mean is kept
_MEAN_CHUNK = 1 << 17  # kernel values per dimension in one row chunk of the learned mean


class PosteriorState:
    """The learned posterior, read-only for everything but its caches.

    Attributes:
        kernel: the learned :class:`~torchpwlfd.kernels.TimeKernel` (standardised units).
        train_t: `(N,)` training times (seconds; demonstrations and initial via-points).
        train_y: `(D, N)` standardised training targets.
        train_noise: `(D, N)` standardised noise variances of the training targets.
        weights: `(D, N)` ``(K_XX + R)^-1 y``, so the mean is ``k(t, X) weights``.
        factor: `(D, N, N)` lower Cholesky factor of ``K_XX + R``.
        offset, scale: `(D,)` data = ``offset + scale * standardised``.
        mean_speed: `()` mean speed of the learned mean (data units per second).
        time_range: ``(t_min, t_max)`` the demonstrated time range in seconds (floats).
        dtype, device, n_dims: of the numerics.
        lock: guards the caches, so that several threads may adapt one model at once.

    Methods give the learned mean at any times and derivative orders (:meth:`mean`) and on grids
    seen before (:meth:`mean_on_grid`, cached).
    """

    def __init__(self, kernel: TimeKernel, train_t: torch.Tensor, train_y: torch.Tensor, train_noise: torch.Tensor,
                 weights: torch.Tensor, factor: torch.Tensor, offset: torch.Tensor, scale: torch.Tensor,
                 mean_speed: torch.Tensor, time_range: tuple[float, float], *, key: Any = None,
                 train_mean: torch.Tensor | None = None):
        self.kernel = kernel
        self.train_t, self.train_y, self.train_noise = train_t, train_y, train_noise
        self.weights, self.factor = weights, factor
        self.offset, self.scale, self.mean_speed = offset, scale, mean_speed
        self.time_range = time_range
        self.key = key  # what the model checks to tell whether this state is still its own
        self.dtype, self.device, self.n_dims = train_t.dtype, train_t.device, int(weights.shape[0])
        # derived once: read on every adaptation
        self.views = kernel.views()
        self.weights_column = weights.unsqueeze(-1)  # (D, N, 1)
        self.inv_scale = 1.0 / scale
        self.shift = -offset / scale  # standardised = y * inv_scale + shift
        self.scale_column, self.offset_column = scale[:, None], offset[:, None]  # (D, 1)
        self.min_gap = RESOLUTION * self.views.max_lengthscale  # via times closer than this are merged or rejected
        # caches (all of them)
        self.lock = threading.Lock()
        self._factors: dict = {}  # via-time layout -> dict of factors (see pathwise.prepare)
        self._grids: list[list] = []  # [grid, standardised mean (D, T), data (T, D) or None, data (D, T) or None]
        if train_mean is not None:
            self._grids.append([train_t, train_mean, None, None])
        self.last_grid: torch.Tensor | None = None  # the grid the last adaptation was evaluated on
        self.layouts: dict = {}  # small per-shape tensors of complete value observations
        self._validated: tuple | None = None  # (tensor, version) of the last grid validated

    def __getstate__(self) -> dict:  # copies and pickles carry no lock and no caches
        state = dict(self.__dict__)
        del state["lock"]
        state.update(_factors={}, last_grid=None, layouts={}, _validated=None,
                     _grids=[item for item in self._grids if item[0] is self.train_t])
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self.lock = threading.Lock()

    # --- the learned mean ----------------------------------------------------------------

    def mean(self, t: torch.Tensor, order: torch.Tensor | int = 0) -> torch.Tensor:
        """``d^order/dt^order`` of the standardised posterior mean: `(*batch, D, T)` for
        ``t (*batch, T)`` (``order`` an int or per-time integer tensor).

        ``k(t, X) weights`` in row chunks of about 2**17 kernel values per dimension on long 1-D
        grids (cache-sized: 1.5x faster for 1000 x 1000 here than one `(D, T, N)` tensor)."""
        n = self.train_t.shape[0]
        # derivatives keep more temporaries per kernel value: smaller chunks (measured 2x faster for
        # the 512 x 500 velocity of fit)
        rows = max(1, _MEAN_CHUNK // max(1, n) // (4 if isinstance(order, int) and order else 1))
        if t.dim() != 1 or t.shape[0] <= 2 * rows or not isinstance(order, int):
            return (self.kernel(t, self.train_t, order, 0) @ self.weights_column).squeeze(-1)
        return torch.cat([(self.kernel(t[i:i + rows], self.train_t, order, 0) @ self.weights_column).squeeze(-1)
                          for i in range(0, t.shape[0], rows)], dim=-1)

    def mean_on_grid(self, t: torch.Tensor, data_units: bool = False, dims_first: bool = False) -> torch.Tensor:
        """The standardised mean `(D, T)` on grid ``t (T,)``; with ``data_units`` the mean in data
        units, `(T, D)` (`(D, T)` with ``dims_first``). The last 4 grids are kept."""
        with self.lock:
            for item in self._grids:
                grid = item[0]
                if grid is t or (grid.shape == t.shape and grid.device == t.device and torch.equal(grid, t)):
                    break
            else:
                item = None
        if item is None:
            item = [t.clone(), self.mean(t, 0), None, None]
            with self.lock:
                self._grids = [item] + self._grids[:_GRID_CACHE_SIZE - 1]
        if not data_units:
            return item[1]
        if item[3] is None:
            dims_first_mean = torch.addcmul(self.offset_column, item[1], self.scale_column)  # (D, T)
            item[2] = dims_first_mean.T.contiguous()
            item[3] = dims_first_mean
        return item[3] if dims_first else item[2]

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
        seen = self._validated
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
            self._validated = (t, t._version, inside, span)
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

    def factor_entry(self, key: tuple) -> dict:
        """The factor-cache entry for via-time layout ``key`` (a new empty one if absent), moved to
        the most recently used end; the oldest are dropped beyond 8 layouts."""
        with self.lock:
            cache = self._factors
            entry = cache.pop(key, None)
            if entry is None:
                entry = {}
                while len(cache) >= _FACTOR_CACHE_SIZE:
                    cache.pop(next(iter(cache)))
            cache[key] = entry
        return entry

    def clear_factors(self) -> None:
        """Forget the factors kept per via-time layout (the learned mean on grids stays): what
        adaptation from scratch recomputes."""
        with self.lock:
            self._factors.clear()
            self.last_grid = None

    def converted(self, fn: Callable[[torch.Tensor], torch.Tensor]) -> "PosteriorState":
        """A new state with every tensor passed through ``fn`` (``nn.Module._apply``'s function:
        dtype and device conversions) and empty caches; this state is unchanged."""
        k = self.kernel
        kernel = TimeKernel(k.spec, fn(k.outputscale), fn(k.lengthscale), fn(k.linear_variance), fn(k.center))
        lo, hi = fn(torch.tensor(self.time_range, dtype=self.dtype, device=self.device)).tolist()
        return PosteriorState(kernel, fn(self.train_t), fn(self.train_y), fn(self.train_noise), fn(self.weights),
                              fn(self.factor), fn(self.offset), fn(self.scale), fn(self.mean_speed), (lo, hi))
