"""Kernel initialisation from the demonstration statistics, and kernel selection by
Approximate Bayesian Computation (see :func:`select_kernel`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Sequence

import torch

from torchpwlfd.kernels.closed_forms import parse_spec
from torchpwlfd.kernels.time_kernel import TimeKernel

__all__ = ["CANDIDATES", "initial_hyperparameters", "KernelSelection", "select_kernel"]

CANDIDATES = ("rbf", "matern52", "matern32", "rbf+linear", "matern52+linear")


def initial_hyperparameters(t: torch.Tensor, y: torch.Tensor, spec: str) -> dict[str, torch.Tensor]:
    """Hyperparameters from the demonstration statistics (the "heteroscedastic initialisation").

    For standardised data ``y (D, N)`` (zero mean, unit variance per dimension):

    - output scale 1 (the data's spread; with a linear part, the variance left after the trend);
    - lengthscale ``l_d = std(y_d) / rms(dy_d/dt)``, the value for which a stationary GP's
      derivative variance ``s / l^2`` matches the data's, clamped to [2 median(dt), duration];
    - linear variance from the least-squares slope of ``y_d`` on ``t - center``.

    The noise is not a hyperparameter: it is the demonstrations' spread ``R(t)``.
    """
    family, linear = parse_spec(spec)
    dt = t[1:] - t[:-1]
    keep = dt > 0  # via-points may repeat a sample's time
    dt = dt[keep]
    duration = (t[-1] - t[0]).clamp_min(torch.finfo(t.dtype).eps)
    dy = (y[:, 1:] - y[:, :-1])[:, keep] / dt
    rms = dy.pow(2).mean(-1).sqrt().clamp_min(torch.finfo(t.dtype).tiny)
    lengthscale = (y.std(-1).clamp_min(1e-6) / rms).clamp(min=float(2 * dt.median()), max=float(duration))
    out: dict[str, torch.Tensor] = {"lengthscale": lengthscale}
    center = t.mean()
    out["center"] = center
    if linear:
        x = t - center
        slope = (y * x).sum(-1) / (x * x).sum()
        resid = y - slope[:, None] * x
        out["linear_variance"] = slope.pow(2).clamp_min(1e-6)
        out["outputscale"] = resid.var(-1).clamp_min(1e-3)
    else:
        out["outputscale"] = torch.ones_like(lengthscale)
    return out


@dataclass
class KernelSelection:
    """Outcome of :func:`select_kernel`.

    Attributes:
        chosen: the selected kernel spec.
        probabilities: ABC posterior probability of each candidate (share of accepted particles).
        best_distance: smallest discrepancy reached by each candidate.
        accepted: number of accepted particles per candidate.
        discarded: candidates whose probability fell below the discard threshold.
        tolerance: the acceptance tolerance epsilon (a quantile of all discrepancies).
        best_hyperparameters: the accepted particle of ``chosen`` with the smallest discrepancy,
            used to start the marginal-likelihood refinement.
    """

    chosen: str
    probabilities: dict[str, float]
    best_distance: dict[str, float]
    accepted: dict[str, int]
    discarded: list[str]
    tolerance: float
    best_hyperparameters: dict[str, torch.Tensor]

    def summary(self) -> str:
        rows = [f"kernel selection (ABC): chosen {self.chosen!r}, tolerance {self.tolerance:.4g}"]
        for name, p in sorted(self.probabilities.items(), key=lambda kv: -kv[1]):
            flag = " (discarded)" if name in self.discarded else ""
            rows.append(
                f"  {name:<18} p={p:.3f} accepted={self.accepted[name]:>3} best distance={self.best_distance[name]:.4g}{flag}"
            )
        return "\n".join(rows)


def select_kernel(
    t: torch.Tensor,
    y: torch.Tensor,
    noise: torch.Tensor,
    candidates: Sequence[str] = CANDIDATES,
    n_particles: int = 32,
    n_points: int = 48,
    acceptance_quantile: float = 0.2,
    discard_below: float = 0.05,
    generator: torch.Generator | None = None,
) -> KernelSelection:
    """Choose a kernel family by Approximate Bayesian Computation (rejection ABC over models).

    Data: standardised ``y (D, N)`` at times ``t (N,)`` with noise variances ``noise (D, N)``.

    1. The points are thinned to ``2 * n_points`` and split alternately into a conditioning half
       and a held-out half.
    2. Each candidate draws ``n_particles`` hyperparameter sets around its initialisation
       (:func:`initial_hyperparameters`), log-normally (lengthscale sd 0.75, scales sd 0.5).
    3. Simulation: for each particle, the held-out data are *simulated* from the particle's
       posterior predictive given the conditioning half, ``y_sim = m + sqrt(var + noise) * z``.
    4. Discrepancy ``rho = sqrt(mean_d mean_i (y_sim - y_obs)^2)`` over all dimensions
       (standardised units).
    5. Acceptance: particles with ``rho`` below the ``acceptance_quantile`` of all particles'
       discrepancies (epsilon); a model's posterior probability is its share of accepted particles
       (uniform prior over models). Models below ``discard_below`` are discarded; the most
       probable survivor is chosen (ties: smallest best discrepancy).

    The chosen kernel's best particle starts the marginal-likelihood refinement in ``fit``.
    """
    if not candidates:
        raise ValueError("candidates must name at least one kernel")
    split = _split(t, y, noise, n_points)
    distances: dict[str, torch.Tensor] = {}
    particles: dict[str, dict[str, torch.Tensor]] = {}
    for spec in candidates:
        draw, init = _draw_particles(t, y, spec, n_particles, generator)
        distances[spec] = _discrepancies(spec, draw, init, split, generator)
        particles[spec] = {**draw, "center": init["center"]}
    return _tally(distances, particles, candidates, acceptance_quantile, discard_below)


class _Split(NamedTuple):
    """The conditioning half (``c``) and the held-out half (``h``) of the thinned points."""

    tc: torch.Tensor  # (Nc,)
    th: torch.Tensor  # (Nh,)
    yc: torch.Tensor  # (D, Nc)
    yh: torch.Tensor  # (D, Nh)
    nc: torch.Tensor  # (D, Nc) noise variances
    nh: torch.Tensor  # (D, Nh)


def _split(t: torch.Tensor, y: torch.Tensor, noise: torch.Tensor, n_points: int) -> _Split:
    """Step 1: thin to ``2 * n_points`` points and split them alternately (one point: both halves)."""
    n = t.shape[0]
    stride = max(1, n // (2 * n_points))
    idx = torch.arange(0, n, stride, device=t.device)[: 2 * n_points]
    cond, held = idx[0::2], idx[1::2]
    if held.numel() == 0:
        cond = held = idx
    return _Split(t[cond], t[held], y[:, cond], y[:, held], noise[:, cond], noise[:, held])


def _draw_particles(t: torch.Tensor, y: torch.Tensor, spec: str, n_particles: int,
                    generator: torch.Generator | None) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
    """Step 2: ``n_particles`` log-normal draws `(P, D)` around the initialisation, and that
    initialisation."""
    _, linear = parse_spec(spec)
    d = y.shape[0]
    kw = dict(dtype=t.dtype, device=t.device)
    init = initial_hyperparameters(t, y, spec)
    p = n_particles
    draw = {
        "lengthscale": init["lengthscale"] * torch.exp(0.75 * torch.randn((p, d), generator=generator, **kw)),
        "outputscale": init["outputscale"] * torch.exp(0.5 * torch.randn((p, d), generator=generator, **kw)),
    }
    if linear:
        draw["linear_variance"] = init["linear_variance"] * torch.exp(0.5 * torch.randn((p, d), generator=generator, **kw))
    return draw, init


def _discrepancies(spec: str, draw: dict[str, torch.Tensor], init: dict[str, torch.Tensor], split: _Split,
                   generator: torch.Generator | None) -> torch.Tensor:
    """Steps 3-4: each particle's discrepancy `(P,)` between held-out data simulated from its
    posterior predictive and the observed ones (inf where its factorisation failed)."""
    _, linear = parse_spec(spec)
    tc, th, yc, yh, nc, nh = split
    p, d = draw["lengthscale"].shape
    n_cond, n_held = tc.numel(), th.numel()
    kw = dict(dtype=tc.dtype, device=tc.device)
    eye = torch.eye(n_cond, **kw)
    kernel = TimeKernel(
        spec,
        draw["outputscale"].reshape(-1),
        draw["lengthscale"].reshape(-1),
        draw["linear_variance"].reshape(-1) if linear else None,
        init["center"],
    )
    # all particles x dims as one batch of P * D kernels
    kcc = kernel(tc, tc).reshape(p, d, n_cond, n_cond) + torch.diag_embed(nc).unsqueeze(0)
    khc = kernel(th, tc).reshape(p, d, n_held, n_cond)
    khh = kernel.diag(th).reshape(p, d, n_held)
    chol, info = torch.linalg.cholesky_ex(kcc + 1e-8 * eye)
    alpha = torch.cholesky_solve(yc.unsqueeze(0).unsqueeze(-1), chol).squeeze(-1)
    mean = (khc @ alpha.unsqueeze(-1)).squeeze(-1)
    v = torch.linalg.solve_triangular(chol, khc.transpose(-1, -2), upper=False)
    var = (khh - v.pow(2).sum(-2)).clamp_min(0) + nh.unsqueeze(0)
    sim = mean + var.sqrt() * torch.randn(mean.shape, generator=generator, **kw)
    rho = (sim - yh.unsqueeze(0)).pow(2).mean(dim=(-1, -2)).sqrt()
    return torch.where(info.reshape(p, d).any(-1), torch.full_like(rho, float("inf")), rho)


def _tally(distances: dict[str, torch.Tensor], particles: dict[str, dict[str, torch.Tensor]],
           candidates: Sequence[str], acceptance_quantile: float, discard_below: float) -> KernelSelection:
    """Step 5: acceptance below the tolerance, model probabilities, discards, the choice and its
    best particle."""
    everything = torch.cat(list(distances.values()))
    tolerance = float(torch.quantile(everything[torch.isfinite(everything)], acceptance_quantile))
    accepted = {s: int((r <= tolerance).sum()) for s, r in distances.items()}
    total = max(1, sum(accepted.values()))
    probabilities = {s: a / total for s, a in accepted.items()}
    best_distance = {s: float(r.min()) for s, r in distances.items()}
    discarded = [s for s, pr in probabilities.items() if pr < discard_below]
    survivors = [s for s in candidates if s not in discarded] or list(candidates)
    chosen = max(survivors, key=lambda s: (probabilities[s], -best_distance[s]))
    best = int(torch.argmin(distances[chosen]))
    best_hyper = {k: (v[best] if v.dim() == 2 else v) for k, v in particles[chosen].items()}
    return KernelSelection(chosen, probabilities, best_distance, accepted, discarded, tolerance, best_hyper)

