"""Posterior sample paths of the learned GP given the demonstrations, as functions of time.

Random-feature prior paths plus the exact pathwise update on the demonstrations (Wilson et al.,
2020, "Efficiently sampling functions from Gaussian process posteriors"). Why not exact joint
samples on a grid: an adapted primitive is evaluated on *any* grid and needs the paths'
derivatives at the via times, so each path must be a function; with per-path features the paths'
mean and covariance are exact, only their Gaussianity is approximate (many features).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Callable

import torch

from torchpwlfd.kernels import PriorPaths

if TYPE_CHECKING:
    from torchpwlfd.pathwise.observations import Observations
    from torchpwlfd.posterior import PosteriorState

__all__ = ["PosteriorPaths"]


class PosteriorPaths:
    """``f_s(t) = g_s(t) + k(t, X) (K + R)^-1 (y - g_s(X) - eps_s)``, ``g_s`` random-feature prior
    paths, ``eps_s ~ N(0, R)``; standardised units. ``S`` paths per output dimension."""

    def __init__(self, state: "PosteriorState", n_samples: int, n_features: int, generator: torch.Generator | None,
                 *, _parts: tuple | None = None):
        self.state = state
        if _parts is not None:  # converted(): the same paths in another dtype / on another device
            self.prior, self.beta = _parts
            return
        self.prior = state.kernel.sample_paths(n_samples, n_features, generator)
        eps = torch.randn((n_samples, *state.train_y.shape), generator=generator, dtype=state.dtype,
                          device=state.device)
        eps = eps * state.train_noise.sqrt()
        g_x = self.prior(state.train_t, 0)  # (S, D, N)
        # one solve per dimension with the S paths as right-hand sides (an expanded (S, D, N, N)
        # factor would be copied S times)
        rhs = (state.train_y - g_x - eps).permute(1, 2, 0)  # (D, N, S)
        self.beta = torch.cholesky_solve(rhs, state.factor).permute(2, 0, 1)  # (S, D, N)

    @property
    def n_samples(self) -> int:
        return int(self.beta.shape[0])

    def __call__(self, t: torch.Tensor, order: int = 0) -> torch.Tensor:
        """`(S, D, T)` for ``t (T,)``."""
        k = self.state.kernel(t, self.state.train_t, order, 0)  # (D, T, N)
        update = torch.einsum("dtn,sdn->sdt", k, self.beta)
        return self.prior(t, order) + update

    def at_observations(self, obs: "Observations") -> torch.Tensor:
        """Path values/derivatives at the observations: `(S, *Bt, D, K)`."""
        bt = obs.times.shape[:-1]
        parts = []
        for i, (order, start, stop) in enumerate(obs.blocks):
            v = self(obs.block_times(i).reshape(-1), order)  # (S, D, prod(Bt) * m)
            parts.append(v.reshape(v.shape[0], v.shape[1], *bt, stop - start).movedim(1, -2))  # (S, *Bt, D, m)
        return parts[0] if len(parts) == 1 else torch.cat(parts, dim=-1)

    def converted(self, fn: Callable[[torch.Tensor], torch.Tensor], state: "PosteriorState") -> "PosteriorPaths":
        """The same paths with every tensor passed through ``fn``, on the converted ``state``."""
        p = self.prior
        prior = PriorPaths(state.kernel, fn(p.omega), fn(p.phase), fn(p.weight), fn(p.linear_weight))
        return PosteriorPaths(state, 0, 0, None, _parts=(prior, fn(self.beta)))
