"""Every cache adaptation keeps for one fitted posterior, in one object with its own lock.

A :class:`~torchpwlfd.posterior.PosteriorState` is immutable; what adaptation learns while it
runs (factors per layout of via times, the learned mean on grids, small layout tensors, the last
grid validated and evaluated) lives in the :class:`PosteriorCache` the model builds with each
state. The preparation pipeline (:mod:`torchpwlfd.pathwise.prepare`) is handed it explicitly.
Every size is bounded; :meth:`PosteriorCache.clear` forgets everything but the learned mean on
the training inputs. Copies and pickles carry a fresh cache with only that entry.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Any, Callable

import torch

__all__ = ["PosteriorCache", "FactorEntry", "CrossOnGrid", "GridMean", "FACTOR_CACHE_SIZE", "GRID_CACHE_SIZE",
           "LAYOUT_CACHE_SIZE"]

FACTOR_CACHE_SIZE = 8  # via-time layouts whose factors are kept
GRID_CACHE_SIZE = 4  # grids whose learned mean is kept
LAYOUT_CACHE_SIZE = 64  # observation layouts (batch shapes) kept; many shapes: the memo starts again


@dataclass(slots=True)
class CrossOnGrid:
    """``k_c(t_o, t)`` `(*Bt, D, K, T)` on one grid and its block-diagonal form (or None); never
    changed after construction, only replaced whole (slots, not frozen: built on the real-time
    path, where a frozen dataclass's constructor costs 4x as much)."""

    grid: torch.Tensor
    cross_t: torch.Tensor
    blocks: torch.Tensor | None


@dataclass
class FactorEntry:
    """What depends on one layout of via times only (the key: kernel name, blocks, times).

    Each field is written once by one assignment, so a reader on another thread sees a field
    either unset or complete.

    Attributes:
        separated: the via times were checked to lie further apart than the kernel resolves.
        prior_obs: `(D, K)` the learned mean at the observations (standardised).
        factor: ``(chol, system)``: the Cholesky factor `(D, K, K)` and the matrix it factors.
        safe: whether ``system`` is conditioned well enough that new residuals need no check
            (None: not decided yet).
        cross: the cross-covariance on the grid evaluated last with this layout.
    """

    separated: bool = False
    prior_obs: torch.Tensor | None = None
    factor: tuple[torch.Tensor, torch.Tensor] | None = None
    safe: bool | None = None
    cross: CrossOnGrid | None = None


@dataclass
class GridMean:
    """The learned mean on one grid: standardised `(D, T)`, in data units `(T, D)` and `(D, T)`."""

    grid: torch.Tensor
    standardised: torch.Tensor
    data: torch.Tensor | None = None
    data_dims_first: torch.Tensor | None = None


class PosteriorCache:
    """The caches of one posterior (see the module docstring), guarded by ``lock``.

    Args:
        train_t: `(N,)` the training inputs; the learned mean there is kept across copies.
        train_mean: `(D, N)` the standardised learned mean on ``train_t`` (None: not known).
    """

    def __init__(self, train_t: torch.Tensor, train_mean: torch.Tensor | None = None):
        self.lock = threading.Lock()
        self._train_t = train_t
        self._factors: dict[tuple, FactorEntry] = {}
        self._grids: list[GridMean] = [] if train_mean is None else [GridMean(train_t, train_mean)]
        self._layouts: dict[tuple, tuple[torch.Tensor, ...]] = {}
        self.last_grid: torch.Tensor | None = None  # the grid the last adaptation was evaluated on
        self.validated: tuple | None = None  # (tensor, version, inside, span) of the last grid validated

    def __getstate__(self) -> dict:  # copies and pickles carry no lock and only the training mean
        return {"train_t": self._train_t, "grids": [g for g in self._grids if g.grid is self._train_t]}

    def __setstate__(self, state: dict) -> None:
        train = state["grids"]
        self.__init__(state["train_t"], train[0].standardised if train else None)

    # --- factors per layout of via times ------------------------------------------------

    def factor_entry(self, key: tuple) -> FactorEntry:
        """The entry for via-time layout ``key`` (a new empty one if absent), moved to the most
        recently used end; the oldest are dropped beyond ``FACTOR_CACHE_SIZE`` layouts."""
        with self.lock:
            cache = self._factors
            entry = cache.pop(key, None)
            if entry is None:
                entry = FactorEntry()
                while len(cache) >= FACTOR_CACHE_SIZE:
                    cache.pop(next(iter(cache)))
            cache[key] = entry
        return entry

    def clear_factors(self) -> None:
        """Forget the factors kept per via-time layout and the last grid (the learned mean on
        grids stays): what adaptation from scratch recomputes."""
        with self.lock:
            self._factors.clear()
            self.last_grid = None

    # --- the learned mean on grids ------------------------------------------------------

    def grid_mean(self, t: torch.Tensor, compute: Callable[[torch.Tensor], torch.Tensor]) -> GridMean:
        """The learned mean on grid ``t`` (``compute(t)`` the first time); the last
        ``GRID_CACHE_SIZE`` grids are kept."""
        with self.lock:
            for item in self._grids:
                grid = item.grid
                if grid is t or (grid.shape == t.shape and grid.device == t.device and torch.equal(grid, t)):
                    return item
        item = GridMean(t.clone(), compute(t))
        with self.lock:
            self._grids = [item] + self._grids[:GRID_CACHE_SIZE - 1]
        return item

    # --- small layout tensors -----------------------------------------------------------

    def layout(self, key: tuple, build: Callable[[], tuple[torch.Tensor, ...]]) -> tuple[torch.Tensor, ...]:
        """The tensors ``build()`` makes for layout ``key``, kept (at most ``LAYOUT_CACHE_SIZE``)."""
        found = self._layouts.get(key)
        if found is not None:
            return found
        made = build()
        with self.lock:
            if len(self._layouts) >= LAYOUT_CACHE_SIZE:  # many batch shapes: keep the memo small
                self._layouts = {}
            self._layouts[key] = made
        return made

    # --- everything ---------------------------------------------------------------------

    def clear(self) -> None:
        """Forget every entry but the learned mean on the training inputs."""
        with self.lock:
            self._factors.clear()
            self._grids = [g for g in self._grids if g.grid is self._train_t]
            self._layouts = {}
            self.last_grid = None
            self.validated = None

    def sizes(self) -> dict[str, Any]:
        """How many entries each cache holds (for tests and diagnostics)."""
        with self.lock:
            return {"factors": len(self._factors), "grids": len(self._grids), "layouts": len(self._layouts)}
