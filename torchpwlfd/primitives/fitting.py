"""The fit pipeline of :class:`~torchpwlfd.primitives.position.GPMovementPrimitive` (``docs/METHOD.md``
section 3), one named step each, read from the model's options and never changing the model:

1. :func:`aligned_demonstrations`: the demonstrations in the model's dtype, on one DTW clock;
2. :func:`demonstration_statistics`: the envelope's inlier mean and its noise ``R(t) / n_in``;
3. :func:`with_fit_vias`: the initial via-points joined to the training set;
4. :func:`standardise`: outputs standardised per dimension;
5. :func:`learn_kernel`: ABC kernel selection (or the given spec) and :func:`refine_kernel`, the
   marginal-likelihood refinement of the GPyTorch model :func:`make_gpytorch_model` builds;
6. the exact factor and weights on all training points (:func:`fit_posterior` runs 1-6).
"""

from __future__ import annotations

import math
import warnings
from typing import Any, NamedTuple, Sequence

import torch

from torchpwlfd._validation import as_float_tensor
from torchpwlfd.data.demonstration import Demonstration
from torchpwlfd.kernels import KernelSelection, TimeKernel, initial_hyperparameters, parse_spec, select_kernel
from torchpwlfd.primitives.model_files import factorize
from torchpwlfd.viapoints import ViaPoints

__all__ = ["FittedPosterior", "fit_posterior", "check_options", "as_demonstrations", "aligned_demonstrations",
           "demonstration_statistics", "with_fit_vias", "standardise", "learn_kernel", "refine_kernel",
           "make_gpytorch_model"]


class FittedPosterior(NamedTuple):
    """What :func:`fit_posterior` hands back for the model to commit."""

    t: torch.Tensor  # (N,) the demonstrations' clock
    per_sample_noise: torch.Tensor  # (N, D) R(t)
    t_all: torch.Tensor  # (N + M,) training times, via-points joined
    ys: torch.Tensor  # (D, N + M) standardised targets
    rs: torch.Tensor  # (D, N + M) standardised noise variances
    offset: torch.Tensor  # (D,)
    scale: torch.Tensor  # (D,)
    spec: str
    selection: KernelSelection | None
    kernel: TimeKernel
    chol: torch.Tensor  # (D, N + M, N + M)
    alpha: torch.Tensor  # (D, N + M)


def fit_posterior(model: Any, demos: Any, via_points: ViaPoints | None, extrapolate: bool) -> FittedPosterior:
    """Steps 1-6 on ``model``'s options (``model`` is only read)."""
    demos = aligned_demonstrations(model, demos)
    t, y_mean, noise_of_mean, per_sample_noise = demonstration_statistics(model, demos)
    t_all, y_all, r_all = with_fit_vias(model, t, y_mean, noise_of_mean, via_points, extrapolate)
    if not torch.isfinite(r_all).all() or (r_all <= 0).any():
        raise ValueError("the noise model produced non-finite or non-positive variances; check noise_floor")
    offset, scale, ys, rs = standardise(y_mean, y_all, r_all)
    spec, selection, kernel = learn_kernel(model, t_all, ys, rs)
    chol, alpha = factorize(kernel, t_all, ys, rs)
    return FittedPosterior(t, per_sample_noise, t_all, ys, rs, offset, scale, spec, selection, kernel, chol, alpha)


def check_options(kernel: str, candidates: Sequence[str], via_noise: float, envelope_k: float, dtype: torch.dtype,
                  max_hyperparameter_points: Any) -> None:
    """The constructor's checks of the fitting options (``ValueError``/``TypeError`` naming them)."""
    if kernel != "auto":
        parse_spec(kernel)
    for c in candidates:
        parse_spec(c)
    if via_noise < 0 or not math.isfinite(via_noise):
        raise ValueError(f"via_noise must be a finite non-negative variance, got {via_noise}")
    if not envelope_k > 0 or not math.isfinite(envelope_k):
        raise ValueError(f"envelope_k must be positive and finite, got {envelope_k}")
    if dtype not in (torch.float64, torch.float32):
        raise TypeError(f"dtype must be torch.float64 or torch.float32, got {dtype}")
    if isinstance(max_hyperparameter_points, bool) or not isinstance(max_hyperparameter_points, int) \
            or max_hyperparameter_points < 4:  # 1-3 points fit a lengthscale to nothing (measured: 0.37 error)
        raise ValueError(f"max_hyperparameter_points must be an int >= 4, got {max_hyperparameter_points!r}")


def as_demonstrations(demos: Any) -> list[Demonstration]:
    """``demos`` as a non-empty list of :class:`Demonstration` of one `D` (checked)."""
    if isinstance(demos, Demonstration):
        return [demos]
    if not isinstance(demos, (list, tuple)):
        raise TypeError(f"demos must be a Demonstration or a list of them, got {type(demos).__name__}")
    if len(demos) == 0:
        raise ValueError("demos is empty: give at least one Demonstration")
    for i, d in enumerate(demos):
        if not isinstance(d, Demonstration):
            raise TypeError(f"demos[{i}] must be a Demonstration, got {type(d).__name__}")
    dims = {d.dim for d in demos}
    if len(dims) != 1:
        raise ValueError(f"demos must all have the same output dimension D, got {sorted(dims)}")
    return list(demos)


def aligned_demonstrations(model: Any, demos: Any) -> list[Demonstration]:
    """The demonstrations in the model's dtype, on one clock (DTW when ``align``)."""
    demos = [d.to(dtype=model.dtype) for d in as_demonstrations(demos)]
    if len(demos) > 1:
        same_clock = all(d.t.shape == demos[0].t.shape and torch.equal(d.t, demos[0].t) for d in demos)
        if model.align:
            from torchpwlfd.data.align import align

            demos = align(demos)
        elif not same_clock:
            raise ValueError("demos have different time stamps; pass align=True or align them with tp.data.align")
    for i, d in enumerate(demos):
        if d.n_samples < 2:
            raise ValueError(f"demos[{i}] has {d.n_samples} sample(s); a primitive needs at least 2")
    return demos


def demonstration_statistics(model: Any, demos: list[Demonstration]):
    """Times `(N,)`, the inlier mean `(N, D)`, its noise ``R(t) / n_in`` and ``R(t)`` (METHOD 2)."""
    from torchpwlfd import noise as noise_model

    stats = noise_model.local_statistics(demos, k=model.envelope_k, method=model.envelope)
    floor = model.noise_floor
    if floor is not None:
        floor = as_float_tensor(floor, "noise_floor", dtype=model.dtype, device=demos[0].y.device)
        if (floor <= 0).any():
            raise ValueError("noise_floor must be positive")
    per_sample_noise = noise_model.heteroscedastic_noise(stats, floor)  # R(t) (N, D)
    n_in = stats.n_inliers.to(model.dtype).clamp_min(1)
    return demos[0].t, stats.mean, per_sample_noise / n_in, per_sample_noise


def with_fit_vias(model: Any, t, y_mean, noise_of_mean, via_points, extrapolate):
    """The training set with the initial via-points joined at noise ``via_noise`` x variance
    (a free coordinate joins with a huge variance: it cannot move that GP), sorted by time."""
    if via_points is None:
        return t, y_mean, noise_of_mean
    d_out, device = y_mean.shape[1], t.device
    t_min, t_max = float(t[0]), float(t[-1])
    if not isinstance(via_points, ViaPoints):
        raise TypeError(f"via_points must be ViaPoints, got {type(via_points).__name__}")
    if via_points.y is None or via_points.direction is not None or via_points.velocity is not None:
        raise ValueError("via_points in fit must give values y only; derivative constraints belong in adapt()")
    if len(via_points.batch_shape) != 0:
        raise ValueError(f"via_points in fit must be one set (M, D), got batch {tuple(via_points.batch_shape)}")
    if via_points.dim != d_out:
        raise ValueError(f"via_points have D = {via_points.dim} but the demonstrations have D = {d_out}")
    tv = via_points.t.to(device=device, dtype=model.dtype)
    if not extrapolate and ((tv < t_min) | (tv > t_max)).any():
        raise ValueError(
            f"via_points times must lie in the demonstrated range [{t_min:.6g}, {t_max:.6g}] s; pass extrapolate=True"
        )
    yv = via_points.y.to(device=device, dtype=model.dtype)
    free = torch.isnan(yv)
    scale = y_mean.var(0).clamp_min(torch.finfo(model.dtype).tiny)
    rv = (model.via_noise * scale).expand_as(yv).clone()
    if via_points.noise is not None:
        rv = rv + via_points.noise.to(device=device, dtype=model.dtype)
    rv = torch.where(free, torch.full_like(rv, 1e12) * scale, rv)
    yv = torch.where(free, y_mean.mean(0).expand_as(yv), yv)
    order = torch.argsort(torch.cat([t, tv]), stable=True)
    return torch.cat([t, tv])[order], torch.cat([y_mean, yv])[order], torch.cat([noise_of_mean, rv])[order]


def standardise(y_mean: torch.Tensor, y_all: torch.Tensor, r_all: torch.Tensor):
    """Per-dimension standardisation by the inlier mean's offset and spread: ``(offset, scale,
    ys (D, N), rs (D, N))`` (a constant dimension keeps scale 1)."""
    offset = y_mean.mean(0)
    scale = y_mean.std(0) if y_mean.shape[0] > 1 else torch.ones_like(offset)
    scale = torch.where(scale > 1e-12 * offset.abs().clamp_min(1), scale, torch.ones_like(scale))
    ys = ((y_all - offset) / scale).T.contiguous()  # (D, N) standardised
    rs = (r_all / scale.pow(2)).T.contiguous()
    return offset, scale, ys, rs


def learn_kernel(model: Any, t, ys, rs):
    """Kernel selection (``kernel="auto"``) or the given spec, then the marginal-likelihood
    refinement: ``(spec, selection or None, TimeKernel)``."""
    generator = torch.Generator(device="cpu").manual_seed(model.seed)  # ABC draws: reproducible on any device
    selection = None
    if model.kernel_spec == "auto":
        selection = select_kernel(t, ys, rs, candidates=model.candidates, generator=generator)
        spec, start = selection.chosen, selection.best_hyperparameters
    else:
        spec = model.kernel_spec
        start = initial_hyperparameters(t, ys, spec)
    return spec, selection, refine_kernel(model, spec, start, t, ys, rs)


def refine_kernel(model: Any, spec: str, start: dict[str, torch.Tensor], t: torch.Tensor, y: torch.Tensor,
                  noise: torch.Tensor) -> TimeKernel:
    """Maximise the exact marginal likelihood of the GPyTorch model (:func:`make_gpytorch_model`)
    from ``start`` with L-BFGS on a subsample; the objective and its gradient are GPyTorch's,
    computed in closed form by :mod:`torchpwlfd._mll` (tested equal to GPyTorch's)."""
    from torchpwlfd._mll import refine_hyperparameters

    family, linear = parse_spec(spec)
    n = t.shape[0]
    if n > model.max_hyperparameter_points:
        idx = torch.linspace(0, n - 1, model.max_hyperparameter_points, device=t.device).round().long().unique()
    else:
        idx = torch.arange(n, device=t.device)
    center = start.get("center", t.mean())
    kernel0 = TimeKernel(spec, start["outputscale"], start["lengthscale"], start.get("linear_variance"), center)
    if model.optimizer_iterations <= 0:
        return kernel0
    outputscale, lengthscale, linear_variance = refine_hyperparameters(
        family, linear, kernel0.outputscale, kernel0.lengthscale, kernel0.linear_variance if linear else None,
        t[idx], y[:, idx], noise[:, idx], kernel0.center, model.optimizer_iterations)
    # keep hyperparameters in a numerically sane range
    duration = float(t[-1] - t[0]) if n > 1 else 1.0
    dt_min = float((t[1:] - t[:-1]).min()) if n > 1 else 1.0
    lengthscale = lengthscale.clamp(min=max(dt_min, 1e-6 * duration), max=100 * duration)
    outputscale = outputscale.clamp(min=1e-6, max=1e6)
    return TimeKernel(spec, outputscale, lengthscale, linear_variance, center)


def make_gpytorch_model(kernel: TimeKernel, t: torch.Tensor, y: torch.Tensor, noise: torch.Tensor):
    """GPyTorch ``ExactGP`` with ``batch_shape = [D]`` and ``FixedNoiseGaussianLikelihood``."""
    import gpytorch

    d = y.shape[0]
    batch = torch.Size([d])
    x = (t - kernel.center).reshape(1, -1, 1).expand(d, -1, 1).contiguous()
    with warnings.catch_warnings(), gpytorch.settings.min_fixed_noise(float_value=1e-10, double_value=1e-14, half_value=1e-4):
        warnings.simplefilter("ignore")
        likelihood = gpytorch.likelihoods.FixedNoiseGaussianLikelihood(noise=noise, batch_shape=batch)

    class BatchExactGP(gpytorch.models.ExactGP):
        def __init__(self):
            super().__init__(x, y, likelihood)
            self.mean_module = gpytorch.means.ZeroMean(batch_shape=batch)
            self.covar_module = kernel.to_gpytorch()

        def forward(self, inputs):
            return gpytorch.distributions.MultivariateNormal(self.mean_module(inputs), self.covar_module(inputs))

    return BatchExactGP().to(dtype=t.dtype, device=t.device)
