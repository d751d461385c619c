"""Zero-shot adaptation by pathwise (Matheron) conditioning.

For each output dimension, a prior trajectory ``h_prior`` (the learned posterior mean, or a sample
path of the learned GP) is corrected so that it meets new via-point observations ``y_o`` at
``t_o``:

    h_post(t) = h_prior(t) + k_c(t, t_o) [k_c(t_o, t_o) + Sigma_obs]^-1 (y_o - h_prior(t_o))

- Observations may be values, velocities or accelerations (derivative orders 0, 1, 2); the
  cross-covariances are the kernel's derivatives ``d^a_t d^b_t' k_c``. A direction of travel is a
  velocity ``speed * direction`` plus a zero acceleration, so the path runs straight there.
- ``h_prior(t_o)`` (and its derivatives) are evaluated at the exact observation times.
- ``k_c`` is the learned kernel (``"learned"``, the paper's choice), the learned GP's posterior
  kernel (``"posterior"``: with a posterior sample as prior this is Matheron's rule, the corrected
  paths are distributed exactly as the GP posterior given the demonstrations plus the new
  via-points, and the corrected mean equals the re-fitted GP's mean), or a GPyTorch kernel.
- NaN in a via value (or an all-NaN direction/velocity row) makes that observation inactive: its
  row and column of the Gram matrix become the identity and its residual zero, so batches with
  different patterns share one batched solve without a Python loop.
- Sample paths: random-feature prior paths plus the exact pathwise update on the demonstrations
  (Wilson et al., 2020, "Efficiently sampling functions from Gaussian process posteriors"). Why
  not exact joint samples on a grid: the adapted module is evaluated on *any* grid and needs the
  paths' derivatives at the via times, so each path must be a function; with per-path features the
  paths' mean and covariance are exact, only their Gaussianity is approximate (many features).

Everything is batched: via-point sets `*B`, sample paths `S`, dimensions `D`. Cost: one
`(M' x M')` Cholesky per set and dimension and one `(T x M')` product, `M'` the number of scalar
observations per dimension.

Latency: with 3 via-points the update is a few microseconds of arithmetic and a few hundred of
tensor-operation overhead, so the common case (mean prior, learned kernel, exact and complete
value via-points at times shared by every set) takes a path arranged for few operations
(:meth:`AdaptedPrimitive._adapt_values`; the same answer as the general path, tested); factors
that depend only on the via *times* are kept per model for the last 8 layouts, the learned mean
for the last 4 grids; :class:`Adapter` precomputes everything but the values (mean or sample
paths).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from torchpwlfd._validation import as_float_tensor
from torchpwlfd.kernels import _value_kernel
from torchpwlfd.viapoints import ViaPoints

__all__ = ["pathwise_update", "AdaptedPrimitive", "Adapter", "Observations", "PosteriorKernel"]

# Observations of the same order on the same dimension closer than this fraction of the kernel's
# lengthscale are merged when they agree and rejected when they do not.
_RESOLUTION = 1e-6


def pathwise_update(
    prior: torch.Tensor,
    prior_at_observations: torch.Tensor,
    observations: torch.Tensor,
    cross_covariance: torch.Tensor,
    gram: torch.Tensor,
    noise: torch.Tensor | None = None,
    jitter: float = 0.0,
) -> torch.Tensor:
    """The Matheron update, as a tensor function.

    ``h_post = h_prior + K_to (K_oo + Sigma)^-1 (y_o - h_prior(t_o))``

    Args:
        prior: `(*batch, T)` prior values on the grid.
        prior_at_observations: `(*batch, M)` prior at the observation points.
        observations: `(*batch, M)` observed values ``y_o``.
        cross_covariance: `(*batch, T, M)` ``k_c(t, t_o)``.
        gram: `(*batch, M, M)` ``k_c(t_o, t_o)``.
        noise: `(*batch, M)` observation noise variances (default 0).
        jitter: added to the diagonal relative to its mean; by default none, and a factorisation
            that fails gets adaptive jitter (``psd_safe_cholesky``).

    Returns:
        `(*batch, T)` the corrected values.
    """
    from torchpwlfd.primitive import _cholesky

    named = {"prior": prior, "prior_at_observations": prior_at_observations, "observations": observations,
             "cross_covariance": cross_covariance, "gram": gram, **({} if noise is None else {"noise": noise})}
    named = {k: as_float_tensor(v, k) for k, v in named.items()}
    dtype = torch.promote_types(named["prior"].dtype, named["gram"].dtype)
    device = named["gram"].device
    for k, v in named.items():
        if v.device != device:
            raise ValueError(f"{k} is on {v.device} but gram is on {device}")
        if v.dim() < (2 if k in ("gram", "cross_covariance") else 1):
            raise ValueError(f"{k} has too few dimensions: shape {tuple(v.shape)}")
    prior, prior_at_observations, observations, cross_covariance, gram = (
        named[k].to(dtype) for k in ("prior", "prior_at_observations", "observations", "cross_covariance", "gram"))
    m, t = gram.shape[-1], prior.shape[-1]
    expect = {"prior_at_observations": m, "observations": m, "noise": m}
    for k, size in expect.items():
        if k in named and named[k].shape[-1] != size:
            raise ValueError(f"{k} must have last dimension M = {size} (gram is {m} x {m}), got shape {tuple(named[k].shape)}")
    if gram.shape[-2] != m or cross_covariance.shape[-2:] != (t, m):
        raise ValueError(f"gram must be (*batch, M, M) and cross_covariance (*batch, T, M) = (..., {t}, {m}), got "
                         f"{tuple(gram.shape)} and {tuple(cross_covariance.shape)}")
    if noise is not None:
        noise = named["noise"].to(dtype)
        if (noise < 0).any():
            raise ValueError("noise must be non-negative (variances)")
    if not (math.isfinite(jitter) and jitter >= 0):
        raise ValueError(f"jitter must be a finite non-negative number, got {jitter}")
    diag = gram.diagonal(dim1=-2, dim2=-1)
    extra = jitter * diag.mean(-1, keepdim=True).expand_as(diag)
    if noise is not None:
        extra = extra + noise
    system = gram + torch.diag_embed(extra)
    try:
        chol = _cholesky(system)
    except RuntimeError as error:  # linear_operator's NotPSDError
        raise ValueError(f"gram (+ noise) must be symmetric positive definite: {error}") from None
    residual = (observations - prior_at_observations).unsqueeze(-1)
    weights = torch.cholesky_solve(residual, chol)
    assert weights.shape[-2] == m
    _warn_if_inaccurate(system, weights.squeeze(-1), residual.squeeze(-1), torch.ones_like(residual.squeeze(-1), dtype=torch.bool))
    return prior + (cross_covariance @ weights).squeeze(-1)


class PosteriorKernel:
    """The learned GP's posterior kernel (given the demonstrations), in standardised units.

    ``k_post(a, b) = k(a, b) - k(a, X) (K_XX + R)^-1 k(X, b)``, derivatives included.
    """

    def __init__(self, model):
        self.model = model
        self.max_order = model.kernel_.max_order

    def __call__(self, t1, t2, order1=0, order2=0):
        m = self.model
        k = m.kernel_
        a = k(t1, m.train_t, order1, 0)  # (*, D, n1, N)
        b = k(m.train_t, t2, 0, order2)  # (*, D, N, n2)
        chol = m.chol
        while chol.dim() < b.dim():
            chol = chol.unsqueeze(0)
        z = torch.cholesky_solve(b, chol.expand(*b.shape[:-2], *chol.shape[-2:]))
        return k(t1, t2, order1, order2) - a @ z

    def diag(self, t, order=0):
        m = self.model
        kxt = m.kernel_(m.train_t, t, 0, order)
        v = torch.linalg.solve_triangular(m.chol, kxt, upper=False)
        return m.kernel_.diag(t, order) - v.pow(2).sum(-2)


class GPyTorchCorrectionKernel:
    """A user's GPyTorch kernel used as correction kernel ``k_c``.

    It is evaluated on raw times (seconds) and read in data units (divided by each dimension's
    output scale squared to match the standardised residuals). Derivative cross-covariances come
    from autograd, element by element (each output depends on its own pair of inputs only).
    """

    max_order = 2

    def __init__(self, kernel, model):
        self.kernel = kernel.to(dtype=model.train_t.dtype, device=model.train_t.device)
        self.model = model

    def _pairs(self, t1, t2, o1, o2):
        d = self.model.n_dims
        t1, t2 = torch.broadcast_tensors(t1.unsqueeze(-1), t2.unsqueeze(-2))
        batch = t1.shape[:-2]
        a = t1.reshape(*batch, 1, -1).expand(*batch, d, -1).clone().requires_grad_(True)
        b = t2.reshape(*batch, 1, -1).expand(*batch, d, -1).clone().requires_grad_(True)
        with torch.enable_grad():
            k = self.kernel(a.unsqueeze(-1), b.unsqueeze(-1), diag=True)
            k = k.expand(*batch, d, a.shape[-1])
            for _ in range(o1):
                (k,) = torch.autograd.grad(k.sum(), a, create_graph=True)
            for _ in range(o2):
                (k,) = torch.autograd.grad(k.sum(), b, create_graph=True)
        return k.detach().reshape(*batch, d, t1.shape[-2], t1.shape[-1])

    def __call__(self, t1, t2, order1=0, order2=0):
        o1 = torch.as_tensor(order1).expand(t1.shape) if not isinstance(order1, int) else None
        o2 = torch.as_tensor(order2).expand(t2.shape) if not isinstance(order2, int) else None
        pairs = {(a, b) for a in (range(3) if o1 is not None else [order1]) for b in (range(3) if o2 is not None else [order2])}
        out = None
        for a, b in pairs:
            sel = torch.ones((), dtype=torch.bool, device=t1.device)
            if o1 is not None:
                sel = sel & (o1 == a).unsqueeze(-2).unsqueeze(-1)
                if not bool((o1 == a).any()):
                    continue
            if o2 is not None:
                sel = sel & (o2 == b).unsqueeze(-2).unsqueeze(-2)
                if not bool((o2 == b).any()):
                    continue
            k = self._pairs(t1, t2, a, b)
            out = torch.where(sel, k, torch.zeros_like(k)) if out is None else torch.where(sel, k, out)
        if not bool(torch.isfinite(out).all()):
            raise ValueError(
                "the GPyTorch correction kernel has no finite derivative here (autograd through its distance "
                "computation); use an RBF/Matern kernel, kernel='learned', or value-only via-points"
            )
        return out / self.model.y_scale.pow(2)[:, None, None]

    def diag(self, t, order=0):
        k = self(t.unsqueeze(-1), t.unsqueeze(-1), order, order)
        return k.squeeze(-1).squeeze(-1) if k.shape[-1] == 1 else k[..., 0, 0]


def _closed_form_kernel(kernel, model):
    """A GPyTorch RBF/Matern kernel (scaled, optionally plus a linear kernel) as a TimeKernel in
    standardised units, so its derivatives are exact closed forms; None for other structures."""
    import gpytorch
    from torchpwlfd.kernels import TimeKernel

    d = model.n_dims
    kw = dict(dtype=model.train_t.dtype, device=model.train_t.device)
    parts = list(kernel.kernels) if isinstance(kernel, gpytorch.kernels.AdditiveKernel) else [kernel]
    stationary = [p for p in parts if not isinstance(p, gpytorch.kernels.LinearKernel)]
    linear = [p for p in parts if isinstance(p, gpytorch.kernels.LinearKernel)]
    if len(stationary) != 1 or len(linear) > 1:
        return None
    part = stationary[0]
    scale = torch.ones((), **kw)
    if isinstance(part, gpytorch.kernels.ScaleKernel):
        scale = part.outputscale.detach().to(**kw)
        part = part.base_kernel
    if isinstance(part, gpytorch.kernels.RBFKernel):
        family = "rbf"
    elif isinstance(part, gpytorch.kernels.MaternKernel) and part.nu in (0.5, 1.5, 2.5):
        family = {0.5: "matern12", 1.5: "matern32", 2.5: "matern52"}[part.nu]
    else:
        return None
    if part.ard_num_dims not in (None, 1) or part.active_dims is not None:
        return None
    try:
        ls = part.lengthscale.detach().to(**kw).reshape(-1).expand(d)
        out = scale.reshape(-1).expand(d) / model.y_scale.pow(2)
        lin = None
        if linear:
            lin = linear[0].variance.detach().to(**kw).reshape(-1).expand(d) / model.y_scale.pow(2)
    except RuntimeError:
        return None  # batch shapes that are not one kernel per output dimension
    return TimeKernel(family + ("+linear" if linear else ""), out.clone(), ls.clone(), None if lin is None else lin.clone(), 0.0)


def _correction_kernel(model, kernel: Any):
    if isinstance(kernel, str):
        if kernel == "learned":
            return model.kernel_
        if kernel == "posterior":
            return PosteriorKernel(model)
        raise ValueError(f"kernel must be 'learned', 'posterior' or a GPyTorch kernel, got {kernel!r}")
    import gpytorch

    if isinstance(kernel, gpytorch.kernels.Kernel):
        closed = _closed_form_kernel(kernel, model)
        return closed if closed is not None else GPyTorchCorrectionKernel(kernel, model)
    raise TypeError(f"kernel must be 'learned', 'posterior' or a gpytorch.kernels.Kernel, got {type(kernel).__name__}")


@dataclass
class Observations:
    """Scalar observations per dimension built from :class:`ViaPoints`, in standardised units.

    Attributes:
        times: `(*Bt, K)` observation times (``Bt`` empty when all sets share their times).
        orders: `(K,)` derivative order of each observation (0 value, 1 velocity, 2 acceleration).
        targets: `(*B, D, K)` target values (0 where inactive).
        active: `(*B, D, K)` which observations constrain the path.
        noise: `(*B, D, K)` observation noise variances.
        via_index: `(K,)` the via-point each observation comes from.
        residual_override: `(*B, D, K)` or None: residuals given directly (orientation).
    """

    times: torch.Tensor
    orders: torch.Tensor
    targets: torch.Tensor
    active: torch.Tensor
    noise: torch.Tensor
    via_index: torch.Tensor
    blocks: tuple[tuple[int, int, int], ...] = ()  # (order, start, stop): observations come in blocks
    all_active: bool = False
    any_noise: bool = True
    time_key: tuple | None = None  # the via times as floats (one set of times shared by all sets)

    @property
    def n_orders(self) -> list[int]:
        return [b[0] for b in self.blocks]

    @property
    def order_arg(self) -> torch.Tensor | int:
        """The derivative orders as kernels take them: an int when all observations share one."""
        return self.blocks[0][0] if len(self.blocks) == 1 else self.orders

    def block_times(self, i: int) -> torch.Tensor:
        _, start, stop = self.blocks[i]
        return self.times[..., start:stop]


_LAYOUTS: dict = {}


def _layout(m: int, block_orders: tuple[int, ...], device) -> tuple[torch.Tensor, torch.Tensor]:
    """Cached ``orders`` and ``via_index`` vectors `(K,)` of a block layout."""
    key = (m, block_orders, str(device))
    if key not in _LAYOUTS:
        orders = torch.tensor([o for o in block_orders for _ in range(m)], dtype=torch.long, device=device)
        index = torch.arange(m, device=device).repeat(len(block_orders))
        _LAYOUTS[key] = (orders, index)
    return _LAYOUTS[key]


def build_observations(model, vias: ViaPoints, *, speed_factor: float = 2.0, extrapolate: bool = False,
                       check_resolution: bool = True) -> Observations:
    """Turn via-points into standardised scalar observations for ``model`` (validated)."""
    if not isinstance(vias, ViaPoints):
        raise TypeError(f"via_points must be ViaPoints, got {type(vias).__name__}")
    d = model.n_dims
    if vias.dim != d:
        raise ValueError(f"via_points have D = {vias.dim} but the primitive has D = {d}")
    dev, dt = model.train_t.device, model.train_t.dtype
    if vias.device != dev:
        raise ValueError(f"via_points are on {vias.device} but the model is on {dev}; move one with .to()")
    t = vias.t.to(dt)
    time_list = t.tolist() if t.dim() == 1 else None  # one transfer: range check and cache key
    if not extrapolate:
        lo, hi = model.time_range
        if time_list is not None:
            t_lo, t_hi = min(time_list), max(time_list)
        else:
            t_lo, t_hi = (float(v) for v in torch.aminmax(t))
        if t_lo < lo or t_hi > hi:
            bad = t_lo if t_lo < lo else t_hi
            raise ValueError(
                f"via_points time {bad:.6g} s lies outside the demonstrated range [{float(lo):.6g}, {float(hi):.6g}] s; "
                "pass extrapolate=True to allow it"
            )
    m = vias.n_points
    batch = vias.batch_shape
    scale = model.y_scale
    targets, active, noise, block_orders = [], [], [], []
    zero = torch.zeros((), dtype=dt, device=dev)

    def add(order: int, value: torch.Tensor | None, act: torch.Tensor, var: torch.Tensor | None):
        """value `(*B, M, D)` data units (None: zeros) -> `(*B, D, M)` standardised, 0 where inactive."""
        block_orders.append(order)
        a = act.transpose(-1, -2)
        if value is None:
            targets.append(zero.expand(a.shape))
        else:
            v = ((value - model.y_offset if order == 0 else value) / scale).transpose(-1, -2)
            targets.append(torch.nan_to_num(v) if order == 0 else v)
        active.append(a)
        noise.append(zero.expand(a.shape) if var is None else (var / scale.pow(2)).transpose(-1, -2))

    if vias.y is not None:
        y = vias.y.to(dt)
        add(0, y, ~torch.isnan(y), None if vias.noise is None else vias.noise.to(dt))
    accel_active = None  # (*B, M, D): where the acceleration is fixed to zero
    if vias.direction is not None:
        direction = vias.direction.to(dt)
        rows = ~torch.isnan(direction[..., :1])
        unit = direction / direction.norm(dim=-1, keepdim=True)
        if vias.speed is not None:
            speed = vias.speed.to(dt).unsqueeze(-1)
        else:
            speed = speed_factor * model.mean_speed_
        velocity = unit * speed
        act = rows.expand_as(direction)
        if vias.zero_acceleration in (None, True):
            accel_active = act
        if vias.velocity is not None:
            given = ~torch.isnan(vias.velocity)
            velocity = torch.where(given, vias.velocity.to(dt), velocity)
            if vias.zero_acceleration:
                accel_active = act | given
            act = act | given
        add(1, torch.nan_to_num(velocity), act, None)
    elif vias.velocity is not None:
        velocity = vias.velocity.to(dt)
        act = ~torch.isnan(velocity)
        add(1, torch.nan_to_num(velocity), act, None)
        if vias.zero_acceleration:
            accel_active = act
    if accel_active is not None and bool(accel_active.any()):
        if model.kernel_.max_order < 2:
            raise ValueError(
                f"a direction constraint fixes the acceleration, which kernel {model.kernel_.spec!r} cannot; "
                "fit with kernel='rbf' or 'matern52', or pass velocity= with zero_acceleration=False"
            )
        add(2, None, accel_active.expand(*batch, m, d), None)

    cat = (lambda xs, dim=-1: xs[0] if len(xs) == 1 else torch.cat(xs, dim=dim))
    orders, via_index = _layout(m, tuple(block_orders), dev)
    obs = Observations(
        times=t if len(block_orders) == 1 else t.repeat(*([1] * (t.dim() - 1)), len(block_orders)),
        orders=orders,
        targets=cat(targets),
        active=cat(active),
        noise=cat(noise),
        via_index=via_index,
        blocks=tuple((order, i * m, (i + 1) * m) for i, order in enumerate(block_orders)),
    )
    obs.all_active = bool(obs.active.all())
    obs.time_key = None if time_list is None else tuple(time_list)
    obs.any_noise = vias.noise is not None and bool((obs.noise > 0).any())
    top = max(block_orders)
    if top > 0 and model.kernel_.max_order < top:
        raise ValueError(model.kernel_._order_message(2 * top))
    if check_resolution and m > 1:
        _merge_close(obs, model.kernel_.lengthscale)
    return obs


def _merge_close(obs: Observations, lengthscale: torch.Tensor) -> None:
    """Merge agreeing, reject contradicting observations closer than the kernel resolves."""
    t = obs.times
    first = obs.block_times(0).sort(dim=-1).values
    if float((first[..., 1:] - first[..., :-1]).min()) >= _RESOLUTION * float(lengthscale.max()):
        return
    same_order = obs.orders[:, None] == obs.orders[None, :]
    gap = (t.unsqueeze(-1) - t.unsqueeze(-2)).abs().unsqueeze(-3)  # (*Bt, 1, K, K)
    close = gap < _RESOLUTION * lengthscale[:, None, None]
    upper = torch.ones_like(same_order).triu(1) & same_order
    exact = obs.noise <= 0
    both = (obs.active & exact).unsqueeze(-1) & (obs.active & exact).unsqueeze(-2)
    pairs = close & upper & both
    if not bool(pairs.any()):
        return
    scale = obs.targets.abs().amax(-1, keepdim=True).clamp_min(1.0)
    diff = (obs.targets.unsqueeze(-1) - obs.targets.unsqueeze(-2)).abs() > 1e-9 * scale.unsqueeze(-1)
    conflict = pairs & diff
    if bool(conflict.any()):
        idx = torch.nonzero(conflict)[0]
        i, j = int(idx[-2]), int(idx[-1])
        vi, vj = int(obs.via_index[i]), int(obs.via_index[j])
        raise ValueError(
            f"via_points {vi} and {vj} are {float(gap.reshape(-1, *gap.shape[-2:])[0, i, j]):.3g} s apart, closer than "
            f"the kernel resolves ({_RESOLUTION:g} x lengthscale), with different targets; merge them or give them noise"
        )
    # agreeing duplicates: keep the first of each pair
    drop = pairs.any(-2)
    obs.active = obs.active & ~drop
    obs.all_active = False
    obs.targets = torch.where(obs.active, obs.targets, torch.zeros_like(obs.targets))


def _warn_if_inaccurate(gram: torch.Tensor, weights: torch.Tensor, residual: torch.Tensor, active: torch.Tensor,
                        stacklevel: int = 5) -> float:
    """Warn when the solved weights do not reproduce the via-point residuals in this dtype.

    ``G w - r`` on the active observations is exactly how far the adapted path misses its
    via-points (standardised units: a fraction of the data's standard deviation), whether from
    ill-conditioning, the jitter a failed factorisation needed, or float32. O(K^2) per set.
    """
    if residual.numel() == 0:
        return 0.0
    misfit = torch.baddbmm(residual.unsqueeze(-1), gram.expand(*weights.shape[:-1], *gram.shape[-2:]),
                           weights.unsqueeze(-1), beta=-1).squeeze(-1) if gram.dim() == 3 and weights.dim() == 2 \
        else (gram @ weights.unsqueeze(-1)).squeeze(-1) - residual
    if active is not None:  # None: every observation is active
        misfit = torch.where(active, misfit, 0.0)
        residual = torch.where(active, residual, 0.0)
    both = torch.stack([misfit.abs().amax(), residual.abs().amax()]).tolist()
    worst = both[0] / max(1.0, both[1])
    if not worst <= 1e-3:
        hint = "; adapt in float64" if weights.dtype != torch.float64 else ""
        warnings.warn(
            f"via-points are met only to {worst:.2g} of the data's standard deviation in {weights.dtype}: the "
            f"via-point Gram matrix is ill-conditioned; space them further apart or give them noise{hint} "
            "(see condition_number())",
            UserWarning,
            stacklevel=stacklevel,
        )
    return worst


def _check_misfit(gram: torch.Tensor, weights: torch.Tensor, residual: torch.Tensor) -> None:
    """:func:`_warn_if_inaccurate` for complete observations, ``weights (*, D, K, 1)``, with the
    cheap test first (two levels below ``adapt``: the warning points at the caller's line)."""
    if weights.dim() == 3:  # one set: one fused product
        misfit = torch.baddbmm(residual.unsqueeze(-1), gram, weights, beta=-1)
    else:
        misfit = torch.matmul(gram, weights).sub_(residual.unsqueeze(-1))
    worst = torch.linalg.vector_norm(misfit, float("inf")).item()
    if not worst <= 1e-3 and not worst / max(1.0, torch.linalg.vector_norm(residual, float("inf")).item()) <= 1e-3:
        _warn_if_inaccurate(gram, weights.squeeze(-1), residual, None, stacklevel=6)


def _well_conditioned(gram: torch.Tensor) -> bool:
    """``cond(G) x eps < 1e-9`` for every matrix (then any values are met to better than 1e-9 of
    their size and a cached factor need not be re-checked); small Grams only (one SVD each)."""
    if gram.shape[-1] > 64:
        return False
    return float(torch.linalg.cond(gram).max()) * torch.finfo(gram.dtype).eps < 1e-9


def _solve_weights(kc, obs: Observations, residual: torch.Tensor, jitter: float, entry: dict | None = None,
                   gram: torch.Tensor | None = None):
    """``[k_c(t_o, t_o) + Sigma]^-1 residual`` with inactive observations masked out.

    Returns the weights `(*, D, K)` and the masked Cholesky factor `(*, D, K, K)`. ``gram`` is
    ``k_c(t_o, t_o)`` when the caller computed it already.
    """
    from torchpwlfd.primitive import _cholesky

    if gram is None:
        gram = kc(obs.times, obs.times, obs.order_arg, obs.order_arg)  # (*Bt, D, K, K)
    if obs.all_active and jitter == 0.0:
        if obs.any_noise:
            gram = gram + torch.diag_embed(obs.noise)
        chol = _cholesky(gram)
        weights = torch.cholesky_solve(residual.unsqueeze(-1), chol)
        _check_misfit(gram, weights, residual)
        weights = weights.squeeze(-1)
        if entry is not None:
            entry["gram"] = gram  # so a cached factor still checks how well new values are met
        return weights, chol
    act = obs.active
    both = act.unsqueeze(-1) & act.unsqueeze(-2)
    gram = torch.where(both, gram, torch.zeros((), dtype=gram.dtype, device=gram.device))
    diag = gram.diagonal(dim1=-2, dim2=-1)
    extra = torch.where(act, obs.noise + jitter * diag.abs(), torch.ones_like(diag))
    gram = gram + torch.diag_embed(extra)
    chol = _cholesky(gram)
    r = torch.where(act, residual, torch.zeros_like(residual))
    weights = torch.cholesky_solve(r.unsqueeze(-1), chol).squeeze(-1)
    _warn_if_inaccurate(gram, weights, r, act)
    return weights, chol


_FACTOR_CACHE_SIZE = 8
_SPARE_GRID_LIMIT = 8192  # longest grid an adaptation prepares before it is asked for
_BLOCK_LIMIT = 1 << 23  # elements of the block-diagonal cross-covariance kept for one GEMM


def _block_diagonal(cross: torch.Tensor) -> torch.Tensor | None:
    """``cross (D, T, K)`` -> `(D K, T D)` with ``[(d, k), (t, d')] = cross[d, t, k] delta_dd'``.

    One GEMM against it writes `(B, T, D)` trajectories in their final layout (no permuted copy of
    the large output); None where it would be large (then einsum is used).
    """
    d, t, k = cross.shape
    if d * k * t * d > _BLOCK_LIMIT:
        return None
    out = cross.new_zeros(d, k, t, d)
    index = torch.arange(d, device=cross.device)
    out[index, :, :, index] = cross.transpose(-1, -2)
    return out.reshape(d * k, t * d)


def _apply_correction(cross: torch.Tensor, weights: torch.Tensor, prior: torch.Tensor, blocks: torch.Tensor | None) -> torch.Tensor:
    """``prior + sum_k cross[..., d, t, k] weights[..., d, k]`` as `(..., T, D)`."""
    if weights.dim() == 2 and cross.dim() == 3 and prior.dim() == 2:  # one set: (D, T, K) x (D, K)
        return torch.baddbmm(prior.T.unsqueeze(-1), cross, weights.unsqueeze(-1)).squeeze(-1).T
    if blocks is not None and cross.dim() == 3 and prior.dim() == 2:
        d, t, k = cross.shape
        batch = weights.shape[:-2]
        flat = weights.reshape(-1, d * k)
        return torch.addmm(prior.reshape(-1), flat, blocks).view(*batch, t, d)
    out = torch.einsum("...dtk,...dk->...td", cross, weights)
    return out.add_(prior)  # out has every batch dimension; the prior broadcasts into it


def _factor_entry(model, kernel: Any, obs: Observations, jitter: float) -> dict | None:
    """The model's cache entry for this layout of via times (None where caching does not apply:
    user kernels, masked or noisy observations, per-set times)."""
    if not isinstance(kernel, str) or not obs.all_active or obs.any_noise or obs.times.dim() != 1 or jitter != 0.0:
        return None
    return _cache_entry(model, (kernel, obs.blocks, obs.time_key))


def _cache_entry(model, key: tuple) -> dict:
    """The model's factor-cache entry for ``key`` (a new empty one if absent), moved to the most
    recently used end; the oldest are dropped beyond ``_FACTOR_CACHE_SIZE``."""
    cache = model.__dict__.setdefault("_factor_cache", {})
    entry = cache.pop(key, None)
    if entry is None:
        entry = {}
        while len(cache) >= _FACTOR_CACHE_SIZE:
            cache.pop(next(iter(cache)))
    cache[key] = entry  # most recently used last
    return entry


class _Hot:
    """What the fast path reads from a fitted model on every call, fetched once per fitted state
    (buffers live behind ``nn.Module.__getattr__``, about a microsecond per read)."""

    __slots__ = ("key", "held", "kernel", "train_t", "alpha", "inv_scale", "shift", "scale", "views", "dtype", "device",
                 "n_dims", "t_lo", "t_hi", "min_gap", "layouts", "train_mean")

    def __init__(self, model, key: tuple):
        kernel = model.kernel_
        self.key = key
        self.kernel = kernel
        self.train_mean = None  # the learned mean on train_t in data units: ((D, N), (N, D)), on first use
        self.held = (model.alpha, model.train_t, model.y_scale, model.y_offset, model.t_range_, kernel.outputscale,
                     kernel.lengthscale, kernel.linear_variance, kernel.center)  # keeps the ids in key unique
        self.train_t = model.train_t
        self.alpha = model.alpha.unsqueeze(-1)  # (D, N, 1)
        self.inv_scale = 1.0 / model.y_scale
        self.shift = -model.y_offset / model.y_scale  # standardised = y * inv_scale + shift
        self.scale = model.y_scale[:, None]  # (D, 1)
        self.views = kernel._view_cache()
        self.dtype, self.device, self.n_dims = self.train_t.dtype, self.train_t.device, int(model.alpha.shape[0])
        self.t_lo, self.t_hi = model.time_range
        self.min_gap = _RESOLUTION * self.views[5]  # via times closer than this go to the merging path
        self.layouts = {}  # (orders, via_index, active, noise) of complete exact observations, per shape


def _hot_state(model) -> _Hot:
    """The model's :class:`_Hot`, rebuilt whenever a buffer it reads was replaced (``fit``,
    ``load_state_dict``, ``.to()``): found by identity, a few dict reads."""
    b, kb = model._buffers, model._modules["kernel_"]._buffers
    # ids of live objects are unique, and the entry holds the objects it was built from
    key = (id(b["alpha"]), id(b["train_t"]), id(b["y_scale"]), id(b["y_offset"]), id(b["t_range_"]),
           id(kb["outputscale"]), id(kb["lengthscale"]), id(kb["linear_variance"]), id(kb["center"]))
    hot = model.__dict__.get("_hot_state")
    if hot is None or hot.key != key:
        hot = _Hot(model, key)
        model.__dict__["_hot_state"] = hot
    return hot


def _is_training_grid(model, t: torch.Tensor) -> bool:
    train_t = model._buffers["train_t"]
    return t is train_t or (t.shape == train_t.shape and torch.equal(t, train_t))


class AdaptedPrimitive(nn.Module):
    """A primitive adapted to via-points; evaluate it on any time grid.

    Built by :meth:`GPMovementPrimitive.adapt`; the fitted model is shared, never changed.

    Calling ``adapted(t)`` with ``t (T,)`` returns `(*B, T, D)` for the mean prior, or
    `(S, *B, T, D)` for ``n_samples = S`` sample paths, in the dtype of ``t``.
    """

    def __init__(self, model, via_points: ViaPoints, *, n_samples: int | None = None,
                 generator: torch.Generator | None = None, kernel: Any = "learned", extrapolate: bool = False,
                 speed_factor: float = 2.0, jitter: float | None = None, n_features: int = 1024,
                 residual_fn=None, paths: "_PosteriorPaths | None" = None):
        super().__init__()
        if n_samples is not None and (isinstance(n_samples, bool) or not isinstance(n_samples, int) or n_samples < 1):
            raise ValueError(f"n_samples must be a positive int or None, got {n_samples!r}")
        if not (isinstance(speed_factor, (int, float)) and math.isfinite(speed_factor) and speed_factor > 0):
            raise ValueError(f"speed_factor must be a finite positive number, got {speed_factor}")
        if jitter is not None and not (math.isfinite(jitter) and jitter >= 0):
            raise ValueError(f"jitter must be a finite non-negative number or None, got {jitter}")
        if n_samples is not None and (isinstance(n_features, bool) or not isinstance(n_features, int) or n_features < 1):
            raise ValueError(f"n_features must be a positive int, got {n_features!r}")
        if generator is not None and not isinstance(generator, torch.Generator):
            raise TypeError(f"generator must be a torch.Generator or None, got {type(generator).__name__}")
        # plain attributes (not nn.Module registrations): adapt() sits on the real-time path
        put = self.__dict__.update
        # a fixed relative jitter perturbs the solution by ~jitter x cond(G); only failed
        # factorisations get jitter (adaptively, linear_operator's psd_safe_cholesky)
        put(model=model, jitter=0.0 if jitter is None else float(jitter))  # the model is shared, not a child
        if n_samples is None and residual_fn is None and jitter is None and type(kernel) is str \
                and kernel == "learned" and self._adapt_values(model, via_points, extrapolate):
            return
        put(kc=_correction_kernel(model, kernel), kernel_name=kernel if isinstance(kernel, str) else type(kernel).__name__)
        obs = build_observations(model, via_points, speed_factor=speed_factor, extrapolate=extrapolate,
                                 check_resolution=False)
        put(via_points=via_points, obs=obs, n_samples=n_samples, batch_shape=via_points.batch_shape,
            out_dtype=via_points.dtype)
        # Factors that depend only on the via *times* (Gram Cholesky, the learned mean there, the
        # cross-covariance on a grid) are kept by the model for the last few time layouts, so a
        # loop that moves via-point values at fixed times pays only for the small solve.
        entry = _factor_entry(model, kernel, obs, self.jitter)
        if entry is None or not entry.get("separated"):
            # via-points closer than the kernel resolves: merged when they agree, else an error
            if via_points.n_points > 1:
                _merge_close(obs, model.kernel_.lengthscale)
            if not obs.all_active:
                entry = None  # a merge changed the layout
            elif entry is not None:
                entry["separated"] = True  # depends on the times only
        put(_entry=entry)
        gram = None
        if n_samples is None:
            put(paths=None)
            if entry is not None and "prior_obs" in entry:
                prior_obs = entry["prior_obs"]
            else:
                if self.kc is model.kernel_ and obs.times.dim() == 1:
                    # one kernel evaluation for the Gram matrix and the learned mean at the via
                    # times: k(t_o, [t_o, X]) (the mean needs k(t_o, X) alpha)
                    gram, prior_obs = self._gram_and_prior(obs)
                else:
                    prior_obs = self._prior_mean_at(obs)
                if entry is not None:
                    entry["prior_obs"] = prior_obs
        else:
            # paths= : sample paths drawn before (an Adapter's), corrected again
            put(paths=paths if paths is not None else _PosteriorPaths(model, n_samples, n_features, generator))
            prior_obs = self.paths.at_observations(obs)  # (S, *Bt, D, K)
            while prior_obs.dim() < len(self.batch_shape) + 3:
                prior_obs = prior_obs.unsqueeze(1)
        residual = obs.targets - prior_obs if residual_fn is None else residual_fn(obs, prior_obs)
        if entry is not None and "chol" in entry:
            chol = entry["chol"]
            weights = torch.cholesky_solve(residual.unsqueeze(-1), chol).squeeze(-1)
            if "gram" in entry:
                if "safe" not in entry:  # decided once, on the first reuse of the factor
                    entry["safe"] = _well_conditioned(entry["gram"])
                if not entry["safe"]:
                    _warn_if_inaccurate(entry["gram"], weights, residual, None)
        else:
            weights, chol = _solve_weights(self.kc, obs, residual, self.jitter, entry, gram)
            if entry is not None:
                entry["chol"] = chol
        put(residual=residual, weights=weights, _chol=chol, _weights_data=weights * model.y_scale[:, None],
            _grid=None, _cross_t=None, _prior_data=None, _blocks=None, _joint=None, _hot=None, _spare=None)

    def _adapt_values(self, model, vias: ViaPoints, extrapolate: bool) -> bool:
        """The common case in few tensor operations: the mean prior, the learned kernel, one set
        of via times shared by every set, values only, exact and complete (no NaN).

        The same update as the general path (tested against it), arranged for latency: one
        kernel evaluation ``k(t_v, [t_v, X])`` gives the Gram matrix and the learned mean at the
        via times (and, for a grid equal to the training times, the cross-covariance too); the
        checks run on Python floats; one host transfer decides whether the solve met its
        via-points. Returns False (nothing changed) for anything else, or for via times that need
        the general path's merging, jitter or error messages.
        """
        if type(vias) is not ViaPoints:
            return False  # build_observations says what it should be
        y, t = vias.y, vias.t
        if y is None or vias.direction is not None or vias.velocity is not None or vias.noise is not None \
                or not vias._complete or t.dim() != 1:
            return False
        hot = _hot_state(model)
        if y.dtype != hot.dtype or y.shape[-1] != hot.n_dims or y.device != hot.device:
            return False
        times = t.tolist()
        m = len(times)
        if not extrapolate and (min(times) < hot.t_lo or max(times) > hot.t_hi):
            return False  # the general path says which via-point and by how much
        if m > 1:
            ordered = sorted(times)
            if min(map(float.__sub__, ordered[1:], ordered[:-1])) < hot.min_gap:
                return False  # merged or rejected by the general path
        blocks = ((0, 0, m),)
        time_key = tuple(times)
        entry = _cache_entry(model, ("learned", blocks, time_key))  # the general path's key for this layout
        joint = None
        if "gram" in entry and "prior_obs" in entry and "chol" in entry:
            chol, prior_obs, gram = entry["chol"], entry["prior_obs"], entry["gram"]
            if "safe" not in entry:  # decided once, on the first reuse of the factor
                entry["safe"] = _well_conditioned(gram)
            check = not entry["safe"]
        else:
            # the grid this model's adaptations were last evaluated on (other than the training
            # inputs) joins the same kernel call: a control loop evaluates the same grid every tick
            spare = model.__dict__.get("_last_grid")
            n = hot.train_t.shape[0]
            joint = _value_kernel(hot.views, t, torch.cat([t, hot.train_t] if spare is None else [t, hot.train_t, spare]))
            gram = joint.narrow(-1, 0, m)  # (D, M, M)
            # k(t_o, X) alpha, as _mean_standardized computes the mean on a grid: the same rounding,
            # so a grid through the via times meets them to the last digit in float32 too
            prior_obs = torch.matmul(joint.narrow(-1, m, n), hot.alpha).squeeze(-1)  # (D, M)
            try:
                chol = torch.linalg.cholesky(gram)
            except torch.linalg.LinAlgError:
                return False  # not numerically positive definite: the general path adds jitter
            entry.update(separated=True, chol=chol, prior_obs=prior_obs, gram=gram)
            check = True
        targets = torch.addcmul(hot.shift, y, hot.inv_scale).transpose(-1, -2)  # (*B, D, M) standardised
        residual = targets - prior_obs
        weights = torch.cholesky_solve(residual.unsqueeze(-1), chol)
        if check:
            _check_misfit(gram, weights, residual)
        weights = weights.squeeze(-1)
        layout = hot.layouts.get(targets.shape)
        if layout is None:
            if len(hot.layouts) >= 64:  # many batch shapes: keep the memo small
                hot.layouts.clear()
            orders, via_index = _layout(m, (0,), t.device)
            layout = hot.layouts[targets.shape] = (
                orders, via_index, torch.ones((), dtype=torch.bool, device=t.device).expand(targets.shape),
                torch.zeros((), dtype=t.dtype, device=t.device).expand(targets.shape))
        orders, via_index, active, noise = layout
        obs = Observations(times=t, orders=orders, targets=targets, active=active, noise=noise, via_index=via_index,
                           blocks=blocks, all_active=True, any_noise=False, time_key=time_key)
        self.__dict__.update(
            kc=hot.kernel, kernel_name="learned",
            via_points=vias, obs=obs, n_samples=None, batch_shape=y.shape[:-2], out_dtype=y.dtype, _entry=entry,
            paths=None, residual=residual, weights=weights, _chol=chol, _weights_data=weights * hot.scale,
            _grid=None, _cross_t=None, _prior_data=None, _blocks=None, _joint=joint, _hot=hot,
            _spare=None if joint is None else spare)
        return True

    def condition_number(self) -> torch.Tensor:
        """2-norm condition number of each masked Gram matrix ``k_c(t_o, t_o) + Sigma``: `(*B, D)`
        (or `(S, *B, D)`). The via-point values are met to about ``cond x 1e-16`` relative in
        float64 (``cond x 6e-8`` in float32)."""
        return torch.linalg.cond(self._chol).pow(2).expand(self.weights.shape[:-1])

    # prior ------------------------------------------------------------------------------
    def _gram_and_prior(self, obs: Observations) -> tuple[torch.Tensor, torch.Tensor]:
        """``k(t_o, t_o)`` `(D, K, K)` and the learned mean (and derivatives) at ``t_o`` `(D, K)`,
        from one kernel evaluation ``k(t_o, [t_o, X])``."""
        model = self.model
        k = obs.times.shape[-1]
        both = torch.cat([obs.times, model.train_t])
        if isinstance(obs.order_arg, int) and obs.order_arg == 0:
            joint = model.kernel_(obs.times, both, 0, 0)
        else:
            order2 = torch.cat([obs.orders, torch.zeros(model.train_t.shape, dtype=torch.long, device=both.device)])
            joint = model.kernel_(obs.times, both, obs.orders, order2)
        gram = joint[..., :k]
        prior = (joint[..., k:] @ model.alpha.unsqueeze(-1)).squeeze(-1)
        return gram, prior

    def _prior_mean_at(self, obs: Observations) -> torch.Tensor:
        model = self.model
        return model._mean_standardized(obs.times, obs.order_arg)  # (*Bt, D, K)

    def _on_grid(self, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``k_c(t_o, t)`` `(*Bt, D, K, T)` and the prior in data units on grid ``t``, cached per grid.

        The cross-covariance is kept as ``k_c(t_o, t)``, the transpose of ``k_c(t, t_o)``: the
        layout in which one set's correction ``w^T k_c(t_o, t)`` is a fast product. The prior is
        `(D, T)` for the mean of one set, `(T, D)` for the mean of a batch, `(S, 1.., T, D)` for
        paths."""
        grid = self._grid
        if grid is not None and (grid is t or (grid.shape == t.shape and torch.equal(grid, t))):
            return self._cross_t, self._prior_data
        model = self.model
        cross_t = None
        entry = self._entry
        if entry is not None:
            grid, cached = entry.get("cross", (None, None))
            if grid is not None and grid.shape == t.shape and torch.equal(grid, t):
                cross_t = cached
        blocks = None
        one_mean = self.paths is None and self.weights.dim() == 2
        if cross_t is not None:
            blocks = entry.get("blocks")
            if blocks is None and cross_t.dim() == 3 and not one_mean:
                blocks = entry["blocks"] = _block_diagonal(cross_t.transpose(-1, -2))
        else:
            joint, spare = self._joint, self._spare
            if joint is not None and _is_training_grid(model, t):
                # the grid is the training inputs: k(t_o, t) is a part of the joint evaluation
                n = model._buffers["train_t"].shape[0]
                cross_t = joint.narrow(-1, self.obs.times.shape[-1], n)
                grid = model._buffers["train_t"]  # the model's own, never written to: no private copy
                model.__dict__["_last_grid"] = None  # the next adaptation prepares no other grid
            elif joint is not None and spare is not None and spare.shape == t.shape and torch.equal(spare, t):
                cross_t = joint.narrow(-1, joint.shape[-1] - spare.shape[0], spare.shape[0])  # prepared at adapt
                grid = spare
            else:
                cross_t = self.kc(self.obs.times, t, self.obs.order_arg, 0)  # (*Bt, D, K, T)
                grid = t.clone()  # one private copy of the grid for every cache below
                if self._hot is not None and t.dim() == 1 and t.shape[0] <= _SPARE_GRID_LIMIT:
                    model.__dict__["_last_grid"] = grid  # the next adaptation prepares it too
            if cross_t.dim() == 3 and not one_mean:
                blocks = _block_diagonal(cross_t.transpose(-1, -2))
            if entry is not None:
                entry["cross"] = (grid, cross_t)
                entry["blocks"] = blocks
        if self.paths is None:
            hot = self._hot
            if hot is not None and grid is model._buffers["train_t"]:
                if hot.train_mean is None:
                    hot.train_mean = (model._mean_on_grid(grid, data_units=True, dims_first=True),
                                      model._mean_on_grid(grid, data_units=True))
                prior = hot.train_mean[0 if one_mean else 1]
            else:
                prior = model._mean_on_grid(t, data_units=True, dims_first=one_mean)  # (D, T) / (T, D)
        else:
            prior = self.paths(t, 0)  # (S, D, T)
            prior = prior.reshape(prior.shape[0], *([1] * len(self.batch_shape)), *prior.shape[1:])
            prior = (prior * model.y_scale[:, None] + model.y_offset[:, None]).transpose(-1, -2)
        self.__dict__.update(_grid=grid, _cross_t=cross_t, _prior_data=prior, _blocks=blocks)
        return cross_t, prior

    def _cross_covariance(self, t: torch.Tensor) -> torch.Tensor:
        """``k_c(t, t_o)`` `(*Bt, D, T, K)` (a transposed view)."""
        return self._on_grid(t)[0].transpose(-1, -2)

    def _times(self, t: Any) -> tuple[torch.Tensor, torch.Tensor]:
        t_in = self.model._as_times(t, "t")
        return t_in, t_in.to(self.model.train_t.dtype)

    def correction(self, t: Any) -> torch.Tensor:
        """The correction alone, standardised: `(*B, D, T)` or `(S, *B, D, T)`."""
        return (self.weights.unsqueeze(-2) @ self._on_grid(self._times(t)[1])[0]).squeeze(-2)

    def prior(self, t: Any) -> torch.Tensor:
        """The prior being corrected, in data units: `(T, D)` (mean) or `(S, 1.., T, D)` (paths)."""
        ts = self._times(t)[1]
        if self.paths is None:
            return self.model._mean_on_grid(ts, data_units=True)
        return self._on_grid(ts)[1]

    def correction_data(self, t: Any) -> torch.Tensor:
        """The correction in data units: `(*B, T, D)` or `(S, *B, T, D)`."""
        cross_t = self._on_grid(self._times(t)[1])[0]
        return torch.einsum("...dkt,...dk->...td", cross_t, self._weights_data)

    def forward(self, t: Any) -> torch.Tensor:
        """Adapted trajectory at times ``t (T,)``: `(*B, T, D)` or `(S, *B, T, D)`.

        ``h_post(t) = h_prior(t) + k_c(t, t_o) w``, ``w = [k_c(t_o, t_o) + Sigma]^-1 (y_o - h_prior(t_o))``
        """
        t_in = self.model._as_times(t, "t")
        dtype = self.obs.times.dtype
        ts = t_in if t_in.dtype == dtype else t_in.to(dtype)
        cross_t, prior = self._on_grid(ts)
        w = self._weights_data
        if prior.dim() == 2 and w.dim() == 2 and cross_t.dim() == 3:
            # one set, mean prior: (D, 1, K) x (D, K, T) on top of the mean (D, T), returned as (T, D)
            out = torch.baddbmm(prior.unsqueeze(1), w.unsqueeze(1), cross_t).squeeze(1).transpose(0, 1)
        else:
            out = _apply_correction(cross_t.transpose(-1, -2), w, prior, self._blocks)
        return out if out.dtype == t_in.dtype else out.to(t_in.dtype)

    def derivative(self, t: Any, order: int = 1) -> torch.Tensor:
        """``d^order/dt^order`` of the adapted trajectory, same shapes as :meth:`forward`."""
        model = self.model
        t_in = model._as_times(t, "t")
        ts = t_in.to(model.train_t.dtype)
        if isinstance(order, bool) or order not in (0, 1, 2):
            raise ValueError(f"order must be 0, 1 or 2, got {order!r}")
        if order > self.kc.max_order if hasattr(self.kc, "max_order") else False:
            raise ValueError(f"order {order} exceeds what the correction kernel supports")
        cross = self.kc(ts, self.obs.times, order, self.obs.order_arg)
        corr = torch.einsum("...dtk,...dk->...td", cross, self.weights * model.y_scale[:, None])
        if self.paths is None:
            prior = model._mean_standardized(ts, order)
        else:
            prior = self.paths(ts, order)
            prior = prior.reshape(prior.shape[0], *([1] * len(self.batch_shape)), *prior.shape[1:])
        out = corr + (prior * model.y_scale[:, None]).transpose(-1, -2)
        if order == 0:
            out = out + model.y_offset
        return out.to(t_in.dtype)

    def variance(self, t: Any) -> torch.Tensor:
        """``k_c(t, t) - k_c(t, t_o) G^-1 k_c(t_o, t)`` per dimension, `(*B, T, D)`, data units.

        With ``kernel="posterior"`` this is the posterior variance given demonstrations and
        via-points (0 at exact via-points).
        """
        model = self.model
        ts = model._as_times(t, "t").to(model.train_t.dtype)
        cross = self._cross_covariance(ts) * self.obs.active.unsqueeze(-2).to(ts.dtype)  # (*B, D, T, K)
        v = torch.linalg.solve_triangular(self._chol, cross.transpose(-1, -2), upper=False)
        var = self.kc.diag(ts) - v.pow(2).sum(-2)
        return (var.clamp_min(0) * model.y_scale.pow(2)[:, None]).transpose(-1, -2)


class _PosteriorPaths:
    """Posterior sample paths of the learned GP given the demonstrations, as functions of time.

    ``f_s(t) = g_s(t) + k(t, X) (K + R)^-1 (y - g_s(X) - eps_s)``, ``g_s`` random-feature prior
    paths, ``eps_s ~ N(0, R)``; standardised units.
    """

    def __init__(self, model, n_samples: int, n_features: int, generator):
        self.model = model
        self.prior = model.kernel_.sample_paths(n_samples, n_features, generator)
        eps = torch.randn((n_samples, *model.train_y.shape), generator=generator, dtype=model.train_t.dtype,
                          device=model.train_t.device)
        eps = eps * model.train_noise.sqrt()
        g_x = self.prior(model.train_t, 0)  # (S, D, N)
        # one solve per dimension with the S paths as right-hand sides (an expanded (S, D, N, N)
        # factor would be copied S times)
        rhs = (model.train_y - g_x - eps).permute(1, 2, 0)  # (D, N, S)
        self.beta = torch.cholesky_solve(rhs, model.chol).permute(2, 0, 1)  # (S, D, N)

    def __call__(self, t: torch.Tensor, order: int = 0) -> torch.Tensor:
        """`(S, D, T)` for ``t (T,)``."""
        k = self.model.kernel_(t, self.model.train_t, order, 0)  # (D, T, N)
        update = torch.einsum("dtn,sdn->sdt", k, self.beta)
        return self.prior(t, order) + update

    def at_observations(self, obs: Observations) -> torch.Tensor:
        """Path values/derivatives at the observations: `(S, *Bt, D, K)`."""
        bt = obs.times.shape[:-1]
        parts = []
        for i, (order, start, stop) in enumerate(obs.blocks):
            v = self(obs.block_times(i).reshape(-1), order)  # (S, D, prod(Bt) * m)
            parts.append(v.reshape(v.shape[0], v.shape[1], *bt, stop - start).movedim(1, -2))  # (S, *Bt, D, m)
        return parts[0] if len(parts) == 1 else torch.cat(parts, dim=-1)


class Adapter:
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
        n_samples, generator, n_features: ``S`` posterior sample paths of the learned GP, drawn
            once here (as in :meth:`GPMovementPrimitive.adapt`) and corrected by every update:
            :meth:`update` then returns `(S, *B, T, D)`, the same paths moved to each new set of
            values, so a control loop can carry the primitive's uncertainty at loop rate.

    A via-point set with NaN (a missing detection) falls back to the general masked solve for that
    call (with the same sample paths), so the answer is always the exact update for the
    coordinates given.
    """

    def __init__(self, model, t_via: Any, t: Any, *, direction: bool = False, kernel: Any = "learned",
                 speed_factor: float = 2.0, jitter: float | None = None, extrapolate: bool = False,
                 n_samples: int | None = None, generator: torch.Generator | None = None, n_features: int = 1024):
        self.model = model
        dt = model.train_t.dtype
        t_via = as_float_tensor(t_via, "t_via", dtype=dt, device=model.train_t.device)
        if t_via.dim() != 1:
            raise ValueError(f"t_via must be 1-D (M,), got shape {tuple(t_via.shape)}")
        self.t = model._as_times(t, "t").to(dt)
        self.t_via = t_via
        self.direction = direction
        self.kernel = kernel
        self.speed_factor = speed_factor
        self.jitter = jitter
        self.extrapolate = extrapolate
        m, d = t_via.shape[0], model.n_dims
        zeros = torch.zeros((m, d), dtype=dt, device=t_via.device)
        template = ViaPoints(t=t_via, y=zeros, direction=torch.ones_like(zeros) if direction else None)
        adapted = AdaptedPrimitive(model, template, kernel=kernel, extrapolate=extrapolate,
                                   speed_factor=speed_factor, jitter=jitter, n_samples=n_samples,
                                   generator=generator, n_features=n_features)
        obs = adapted.obs
        self._obs = obs
        self._paths = adapted.paths  # None for the mean
        self._prior_obs = adapted._prior_mean_at(obs)  # (D, K) standardised
        cross = adapted.kc(obs.times, self.t, obs.order_arg, 0).transpose(-1, -2)  # (D, T, K)
        eye = torch.eye(obs.times.shape[-1], dtype=dt, device=t_via.device).expand(d, -1, -1)
        chol = adapted._chol
        inv = torch.cholesky_solve(eye, chol)  # (D, K, K)
        # every update misses its via-points by (G G^-1 - I) r: checked once, here (each observation
        # in units of its prior standard deviation, so values and derivatives compare)
        gram = adapted.kc(obs.times, obs.times, obs.order_arg, obs.order_arg)
        sd = gram.diagonal(dim1=-2, dim2=-1).sqrt()
        miss = float(((gram @ inv - eye) * sd.unsqueeze(-2) / sd.unsqueeze(-1)).abs().sum(-1).amax())
        if not miss <= 1e-3:
            warnings.warn(
                f"the via times of this Adapter are ill-conditioned for {dt}: updates may miss the via-points by up to "
                f"{miss:.2g} x their residual; space them further apart{'; use float64' if dt != torch.float64 else ''}",
                UserWarning,
                stacklevel=3,
            )
        # W in data units: the scale cancels for every observation order
        self._weights = (cross @ inv).contiguous()  # (D, T, K)
        self._blocks = _block_diagonal(self._weights)
        offset = torch.where(obs.orders == 0, 1.0, 0.0).to(dt) * model.y_offset[:, None]  # values only
        if self._paths is None:
            self._prior_grid = (model._mean_on_grid(self.t) * model.y_scale[:, None] + model.y_offset[:, None]).T.contiguous()
            self._prior_obs_data = (self._prior_obs * model.y_scale[:, None] + offset).T.contiguous()  # (K, D)
        else:  # the paths: (S, T, D) on the grid and (S, K, D) at the observations, data units
            on_grid = self._paths(self.t, 0) * model.y_scale[:, None] + model.y_offset[:, None]
            self._prior_grid = on_grid.transpose(-1, -2).contiguous()
            at_obs = self._paths.at_observations(obs) * model.y_scale[:, None] + offset
            self._prior_obs_data = at_obs.transpose(-1, -2).contiguous()
        self._n_samples = n_samples
        self._m = m
        self._speed = speed_factor * model.mean_speed_
        self._template = template

    def update(self, y: Any, direction: Any = None) -> torch.Tensor:
        """New via values `(*B, M, D)` (and directions `(*B, M, D)`) -> trajectory `(*B, T, D)`."""
        y = as_float_tensor(y, "y", dtype=self.model.train_t.dtype, allow_nan=True)
        if y.shape[-2:] != (self._m, self.model.n_dims):
            raise ValueError(f"y must have shape (*B, {self._m}, {self.model.n_dims}), got {tuple(y.shape)}")
        if self.direction:
            if direction is None:
                raise ValueError("this Adapter constrains directions: pass direction=")
            direction = as_float_tensor(direction, "direction", dtype=y.dtype, allow_nan=True)
            if direction.shape != y.shape:
                raise ValueError(f"direction must have the shape of y {tuple(y.shape)}, got {tuple(direction.shape)}")
            nan = bool(torch.isnan(y).any()) or bool(torch.isnan(direction).any())
        else:
            nan = bool(torch.isnan(y).any())
        if nan:
            vias = ViaPoints(t=self.t_via, y=y, direction=direction if self.direction else None)
            return AdaptedPrimitive(self.model, vias, kernel=self.kernel, extrapolate=self.extrapolate,
                                    speed_factor=self.speed_factor, jitter=self.jitter, n_samples=self._n_samples,
                                    paths=self._paths)(self.t)
        if self.direction:
            norm = direction.norm(dim=-1, keepdim=True)
            if (norm <= torch.finfo(norm.dtype).eps).any():
                raise ValueError("direction has a zero-length row; give a non-zero direction or NaN for none")
            unit = direction / norm
            target = torch.cat([y, unit * self._speed, torch.zeros_like(y)], dim=-2)
        else:
            target = y
        if self._paths is None:
            residual = (target - self._prior_obs_data).transpose(-1, -2)  # (*B, D, K)
            return _apply_correction(self._weights, residual, self._prior_grid, self._blocks)
        batch = target.dim() - 2
        s = self._prior_grid.shape[0]
        prior_obs = self._prior_obs_data.reshape(s, *([1] * batch), *self._prior_obs_data.shape[1:])
        residual = (target - prior_obs).transpose(-1, -2)  # (S, *B, D, K)
        prior = self._prior_grid.reshape(s, *([1] * batch), *self._prior_grid.shape[1:])
        return _apply_correction(self._weights, residual, prior, None)
