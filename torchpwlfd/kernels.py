"""Kernels over time, their derivatives, random-feature prior paths, and kernel selection.

A primitive has one independent GP per output dimension `d`; its kernel is

    k_d(t, t') = s_d * g(|t - t'| / l_d)  [+ v_d * (t - c)(t' - c)]

with ``g`` one of the stationary families ``rbf``, ``matern52``, ``matern32``, ``matern12`` and an
optional linear part (``"<family>+linear"``). :class:`TimeKernel` evaluates it, and its
derivatives ``d^a/dt^a d^b/dt'^b k`` (needed for velocity and acceleration via-points), in closed
form. Why by hand: GPyTorch provides these families (the training model in
:mod:`torchpwlfd.primitive` *is* GPyTorch's, built by :meth:`TimeKernel.to_gpytorch`) but not
mixed derivative orders up to 2 x 2 for Matern 5/2, and its per-call dispatch costs more than the
whole `M = 3` pathwise update; the closed forms are checked against GPyTorch and autograd in the
tests.

Derivatives of a stationary kernel, ``r = t - t'``: ``d^a_t d^b_t' k = (-1)^b k^(a+b)(r)``.
Differentiability: rbf and matern52 allow a + b <= 4 (value, velocity and acceleration
constraints), matern32 a + b <= 2 (values and velocities), matern12 values only.

Kernel selection (:func:`select_kernel`) is an Approximate-Bayesian-Computation rejection over
(kernel family, hyperparameters); see its docstring.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import torch
from torch import nn

__all__ = [
    "FAMILIES",
    "CANDIDATES",
    "TimeKernel",
    "PriorPaths",
    "KernelSelection",
    "initial_hyperparameters",
    "select_kernel",
]

# Highest total derivative order a + b each stationary family supports.
FAMILIES = {"rbf": 4, "matern52": 4, "matern32": 2, "matern12": 0}
CANDIDATES = ("rbf", "matern52", "matern32", "rbf+linear", "matern52+linear")

_SQRT3 = math.sqrt(3.0)
_SQRT5 = math.sqrt(5.0)


def parse_spec(spec: str) -> tuple[str, bool]:
    """``"matern52+linear"`` -> ``("matern52", True)``; raises ``ValueError`` for unknown names."""
    if not isinstance(spec, str):
        raise TypeError(f"kernel must be a string such as 'rbf' or 'matern52+linear', got {type(spec).__name__}")
    parts = [p.strip().lower() for p in spec.split("+")]
    linear = "linear" in parts
    families = [p for p in parts if p != "linear"]
    if len(families) != 1 or families[0] not in FAMILIES or len(parts) != len(families) + int(linear):
        raise ValueError(
            f"kernel {spec!r} is not supported; use one of {sorted(FAMILIES)} optionally with '+linear'"
        )
    return families[0], linear


def _profile(family: str, r: torch.Tensor, lengthscale: torch.Tensor, n: int) -> torch.Tensor:
    """``g^(n)(r)`` for one derivative order ``n`` (unit output scale)."""
    if n == 0 and not (torch.is_grad_enabled() and (r.requires_grad or lengthscale.requires_grad)):
        # the plain covariance is the costly case (N x N per dimension): fewer passes, in place
        if family == "rbf":
            return torch.exp(torch.square(r / lengthscale).mul_(-0.5))
        if family == "matern52":
            u = (_SQRT5 / lengthscale) * r.abs()
            return torch.addcmul(u + 1, u, u, value=1 / 3).mul_(torch.neg(u).exp_())
        if family == "matern32":
            u = (_SQRT3 / lengthscale) * r.abs()
            return (u + 1).mul_(torch.neg(u).exp_())
    if family == "rbf":
        x = r / lengthscale
        x2 = x * x
        e = torch.exp(-0.5 * x2)
        if n == 0:
            return e
        # d^n/dx^n exp(-x^2/2) = (-1)^n He_n(x) exp(-x^2/2), He the probabilists' Hermite polynomials
        he = (None, x, x2 - 1, x * (x2 - 3), x2 * x2 - 6 * x2 + 3)[n]
        return ((-1.0) ** n / lengthscale**n) * he * e
    if family == "matern52":
        scale = _SQRT5 / lengthscale
        u = scale * r.abs()
        e = torch.exp(-u)
        if n == 0:
            return (1 + u + u * u / 3) * e
        # d^n/du^n of (1 + u + u^2/3) e^-u
        poly = (None, lambda: -(u + u * u) / 3, lambda: (u * u - u - 1) / 3, lambda: (3 * u - u * u) / 3,
                lambda: (u * u - 5 * u + 3) / 3)[n]()
    elif family == "matern32":
        scale = _SQRT3 / lengthscale
        u = scale * r.abs()
        e = torch.exp(-u)
        if n == 0:
            return (1 + u) * e
        poly = (None, lambda: -u, lambda: u - 1)[n]()
    else:  # matern12
        return torch.exp(-r.abs() / lengthscale)
    out = poly * e * scale**n
    # odd derivatives of a function of |r| carry sign(r); at r = 0 they vanish for the orders allowed
    return out * torch.sign(r) if n % 2 else out


def _stationary_derivative(family: str, r: torch.Tensor, lengthscale: torch.Tensor, n: torch.Tensor | int) -> torch.Tensor:
    """``g^(n)(r)``: the n-th derivative in ``r`` of the stationary profile (unit output scale).

    ``n`` is an int or an integer tensor broadcasting against ``r`` (mixed orders in one matrix,
    evaluated in one pass: each entry's polynomial is gathered from a table); the caller checks
    the largest order.
    """
    if isinstance(n, int):
        return _profile(family, r, lengthscale, n)
    if family == "matern12":
        return torch.exp(-r.abs() / lengthscale)
    # g^(n) = P_n(z) e^(-q(z)) F^n [sign(r) for odd n]: P_n from a small table gathered by n,
    # F^n e^(-q) as one exponential, so that every order costs the same few passes (the mixed
    # Gram matrices of direction constraints)
    table = _derivative_table(family, r.dtype, r.device)
    degree = table.shape[0]
    coefficients = table.index_select(1, n.reshape(-1)).view(degree, *n.shape).unbind(0)
    n_float = n.to(r.dtype)
    if family == "rbf":
        inv = 1.0 / lengthscale
        z = r * inv
        exponent = torch.addcmul(n_float * inv.log(), z, z, value=-0.5)  # n log(1/l) - x^2 / 2
        sign = None  # (-1)^n is in the table: d^n/dr^n exp(-x^2/2) = (-1/l)^n He_n(x) exp(-x^2/2)
    else:
        factor = (_SQRT5 if family == "matern52" else _SQRT3) / lengthscale
        z = factor * r.abs()
        exponent = torch.sub(n_float * factor.log(), z)  # n log F - u (n broadcasts: it may be per row)
        odd = (n % 2).bool()
        sign = torch.where(odd, torch.sign(r), torch.ones((), dtype=r.dtype, device=r.device))  # d/dr |r| = sign(r)
    poly = coefficients[-1]
    for j in range(degree - 2, -1, -1):  # Horner
        poly = torch.addcmul(coefficients[j], poly, z)
    out = poly * torch.exp(exponent)
    return out if sign is None else out * sign


_TABLES: dict = {}


def _derivative_table(family: str, dtype: torch.dtype, device) -> torch.Tensor:
    """Polynomial coefficients of the derivatives: row j, column n = coefficient of ``z^j`` in
    ``P_n`` (``(-1)^n`` times the probabilists' Hermite polynomial for rbf, ``z = r / l``; for
    Matern ``z = u``, the n-th derivative in ``u`` of ``(1 + u + u^2/3) e^-u`` or ``(1 + u) e^-u``
    over ``e^-u``)."""
    key = (family, dtype, str(device))
    if key not in _TABLES:
        columns = {  # rbf: (-1)^n He_n, the sign of (-1/l)^n
            "rbf": [[1, 0, 0, 0, 0], [0, -1, 0, 0, 0], [-1, 0, 1, 0, 0], [0, 3, 0, -1, 0], [3, 0, -6, 0, 1]],
            "matern52": [[1, 1, 1 / 3], [0, -1 / 3, -1 / 3], [-1 / 3, -1 / 3, 1 / 3], [0, 1, -1 / 3], [1, -5 / 3, 1 / 3]],
            "matern32": [[1, 1], [0, -1], [-1, 1]],
        }[family]
        _TABLES[key] = torch.tensor(columns, dtype=dtype, device=device).T.contiguous()
    return _TABLES[key]


class TimeKernel(nn.Module):
    """One kernel over time per output dimension, with closed-form derivatives.

    Buffers (so ``.to(device, dtype)`` moves everything): ``outputscale (D,)``,
    ``lengthscale (D,)`` seconds, ``linear_variance (D,)`` (zeros without a linear part) and
    ``center ()`` seconds, the time the linear part pivots about.

    Args:
        spec: ``"rbf"``, ``"matern52"``, ``"matern32"``, ``"matern12"``, optionally ``"+linear"``.
        outputscale, lengthscale: `(D,)` positive.
        linear_variance: `(D,)` non-negative, required with ``+linear``.
        center: pivot of the linear part (seconds).
    """

    def __init__(
        self,
        spec: str,
        outputscale: torch.Tensor,
        lengthscale: torch.Tensor,
        linear_variance: torch.Tensor | None = None,
        center: float | torch.Tensor = 0.0,
    ):
        super().__init__()
        self.family, self.linear = parse_spec(spec)
        outputscale = torch.as_tensor(outputscale)
        lengthscale = torch.as_tensor(lengthscale, dtype=outputscale.dtype, device=outputscale.device)
        if outputscale.dim() != 1 or lengthscale.shape != outputscale.shape:
            raise ValueError("outputscale and lengthscale must both have shape (D,)")
        if not (outputscale > 0).all() or not (lengthscale > 0).all():
            raise ValueError("outputscale and lengthscale must be positive")
        if linear_variance is None:
            if self.linear:
                raise ValueError(f"kernel {spec!r} needs linear_variance")
            linear_variance = torch.zeros_like(outputscale)
        self.register_buffer("outputscale", outputscale.clone())
        self.register_buffer("lengthscale", lengthscale.clone())
        self.register_buffer("linear_variance", torch.as_tensor(linear_variance, dtype=outputscale.dtype).clone())
        self.register_buffer("center", torch.as_tensor(center, dtype=outputscale.dtype).clone())

    @property
    def spec(self) -> str:
        return self.family + ("+linear" if self.linear else "")

    @property
    def n_dims(self) -> int:
        return int(self.outputscale.shape[0])

    @property
    def max_order(self) -> int:
        """Highest derivative order of an observation this kernel supports (0, 1 or 2)."""
        return FAMILIES[self.family] // 2

    def extra_repr(self) -> str:
        return f"spec={self.spec!r}, D={self.n_dims}"

    def forward(
        self,
        t1: torch.Tensor,
        t2: torch.Tensor,
        order1: torch.Tensor | int = 0,
        order2: torch.Tensor | int = 0,
    ) -> torch.Tensor:
        """Cross-covariance ``d^a_t1 d^b_t2 k_d(t1_i, t2_j)``.

        Args:
            t1: `(*batch, n1)` times; t2: `(*batch, n2)` times (batches broadcast).
            order1: int or `(*batch, n1)` integer derivative order per ``t1`` entry.
            order2: int or `(*batch, n2)` integer derivative order per ``t2`` entry.

        Returns:
            `(*batch, D, n1, n2)`.
        """
        if type(order1) is int and type(order2) is int and order1 == 0 == order2 and not (torch.is_grad_enabled() and self._needs_grad(t1, t2)):
            return self._values(t1, t2)
        s, ls, lv = self._views()
        r = t1[..., None, :, None] - t2[..., None, None, :]
        if isinstance(order1, int) and isinstance(order2, int) and order1 + order2 <= FAMILIES[self.family]:
            # the common case (values, one order per side): fewest tensor operations
            k = _stationary_derivative(self.family, r, ls, order1 + order2)
            k = k * (s if order2 % 2 == 0 else -s) if k.requires_grad else k.mul_(s if order2 % 2 == 0 else -s)
            if self.linear and order1 < 2 and order2 < 2:
                f1 = t1 - self.center if order1 == 0 else torch.ones_like(t1)
                f2 = t2 - self.center if order2 == 0 else torch.ones_like(t2)
                k = k + lv * (f1[..., None, :, None] * f2[..., None, None, :])
            return k
        o1 = order1 if isinstance(order1, int) else order1.unsqueeze(-2).unsqueeze(-1)
        o2 = order2 if isinstance(order2, int) else order2.unsqueeze(-2).unsqueeze(-2)
        if isinstance(o1, int) and isinstance(o2, int):
            n: torch.Tensor | int = o1 + o2
            if n > FAMILIES[self.family]:
                raise ValueError(self._order_message(n))
            sign2 = -1.0 if o2 % 2 else 1.0
            k = _stationary_derivative(self.family, r, ls, n)
            k = k * (s if o2 % 2 == 0 else -s) if k.requires_grad else k.mul_(s if o2 % 2 == 0 else -s)
            if self.linear:
                k = k + lv * self._linear_factor(t1, o1, -1) * self._linear_factor(t2, o2, -2)
            return k
        n = torch.as_tensor(o1, device=r.device) + torch.as_tensor(o2, device=r.device)
        n_max = int(n.max())
        if n_max > FAMILIES[self.family]:
            raise ValueError(self._order_message(n_max))
        sign2 = 1 - 2 * (torch.as_tensor(o2, device=r.device) % 2).to(r.dtype)
        k = (s * sign2) * _stationary_derivative(self.family, r, ls, n)
        if self.linear:
            k = k + lv * self._linear_factor(t1, o1, -1) * self._linear_factor(t2, o2, -2)
        return k

    def _needs_grad(self, t1: torch.Tensor, t2: torch.Tensor) -> bool:
        return t1.requires_grad or t2.requires_grad or self.outputscale.requires_grad \
            or self.lengthscale.requires_grad or self.linear_variance.requires_grad or self.center.requires_grad

    def _views(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(D, 1, 1)`` views of the hyperparameters, rebuilt when a buffer is replaced (``.to()``)."""
        return self._view_cache()[:3]

    def _view_cache(self) -> tuple:
        """``(s, l, v, c_neg, one, l_max, center, family, linear)``: `(D, 1, 1)` views of
        outputscale, lengthscale, linear variance, the negative inverse-lengthscale factor of
        :func:`_value_kernel`, a 0-dim one, the largest lengthscale as a float, the center and the
        kernel's form, kept until a buffer is replaced (``.to()``, ``load_state_dict``)."""
        b = self._buffers
        cached = self.__dict__.get("_views_cache")
        if cached is None or cached[0] is not b["outputscale"] or cached[1] is not b["lengthscale"] \
                or cached[2] is not b["linear_variance"] or cached[3] is not b["center"]:
            ls = self.lengthscale[:, None, None]
            factor = {"rbf": -0.5 / ls.square(), "matern52": -_SQRT5 / ls, "matern32": -_SQRT3 / ls,
                      "matern12": -1.0 / ls}[self.family]
            views = (self.outputscale[:, None, None], ls, self.linear_variance[:, None, None], factor,
                     torch.ones((), dtype=ls.dtype, device=ls.device), float(self.lengthscale.max()), self.center,
                     self.family, self.linear)
            cached = (b["outputscale"], b["lengthscale"], b["linear_variance"], b["center"], views)
            self.__dict__["_views_cache"] = cached
        return cached[4]

    def _values(self, t1: torch.Tensor, t2: torch.Tensor) -> torch.Tensor:
        """``k_d(t1_i, t2_j)`` `(*batch, D, n1, n2)`, no autograd: see :func:`_value_kernel`."""
        return _value_kernel(self._view_cache(), t1, t2)

    def _linear_factor(self, t: torch.Tensor, order, unsqueeze_at: int) -> torch.Tensor:
        x = (t - self.center).unsqueeze(-2).unsqueeze(unsqueeze_at)
        if isinstance(order, int):
            return x if order == 0 else (torch.ones_like(x) if order == 1 else torch.zeros_like(x))
        order = torch.as_tensor(order, device=t.device)
        return torch.where(order == 0, x, (order == 1).to(x.dtype))

    def _order_message(self, n: int) -> str:
        return (
            f"kernel {self.spec!r} is not differentiable enough for this constraint (total derivative order {n}, "
            f"supported {FAMILIES[self.family]}); velocity and acceleration via-points need 'rbf' or 'matern52'"
        )

    def diag(self, t: torch.Tensor, order: int = 0) -> torch.Tensor:
        """``d^o_t d^o_t' k_d(t, t)`` at equal times: `(*batch, D, n)` for ``t`` `(*batch, n)`."""
        zero = torch.zeros_like(t).unsqueeze(-2)
        k = self.outputscale[:, None] * (-1.0) ** order * _stationary_derivative(
            self.family, zero, self.lengthscale[:, None], 2 * order
        )
        k = k.expand(*t.shape[:-1], self.n_dims, t.shape[-1])
        if self.linear:
            x = (t - self.center).unsqueeze(-2)
            f = x if order == 0 else (torch.ones_like(x) if order == 1 else torch.zeros_like(x))
            k = k + self.linear_variance[:, None] * f * f
        return k

    # --- GPyTorch bridge -------------------------------------------------------------------

    def to_gpytorch(self):
        """The same kernel as a GPyTorch kernel with ``batch_shape = [D]`` (inputs: ``t - center``)."""
        import gpytorch
        from gpytorch.constraints import Positive

        d = torch.Size([self.n_dims])
        positive = dict(transform=torch.exp, inv_transform=torch.log)
        if self.family == "rbf":
            base = gpytorch.kernels.RBFKernel(batch_shape=d, lengthscale_constraint=Positive(**positive))
        else:
            nu = {"matern52": 2.5, "matern32": 1.5, "matern12": 0.5}[self.family]
            base = gpytorch.kernels.MaternKernel(nu=nu, batch_shape=d, lengthscale_constraint=Positive(**positive))
        scaled = gpytorch.kernels.ScaleKernel(base, batch_shape=d, outputscale_constraint=Positive(**positive))
        dtype = self.outputscale.dtype
        scaled = scaled.to(dtype=dtype, device=self.outputscale.device)
        scaled.outputscale = self.outputscale
        scaled.base_kernel.lengthscale = self.lengthscale.reshape(-1, 1, 1)
        if not self.linear:
            return scaled
        lin = gpytorch.kernels.LinearKernel(batch_shape=d, variance_constraint=Positive(**positive))
        lin = lin.to(dtype=dtype, device=self.outputscale.device)
        lin.variance = self.linear_variance.clamp_min(1e-12).reshape(-1, 1, 1)
        return scaled + lin

    @classmethod
    def from_gpytorch(cls, kernel, spec: str, center: float | torch.Tensor = 0.0) -> "TimeKernel":
        """Read the hyperparameters back from a kernel built by :meth:`to_gpytorch`."""
        import gpytorch

        family, linear = parse_spec(spec)
        scaled = kernel.kernels[0] if isinstance(kernel, gpytorch.kernels.AdditiveKernel) else kernel
        outputscale = scaled.outputscale.detach().reshape(-1)
        lengthscale = scaled.base_kernel.lengthscale.detach().reshape(-1)
        linear_variance = kernel.kernels[1].variance.detach().reshape(-1) if linear else None
        return cls(spec, outputscale, lengthscale, linear_variance, center)

    def sample_paths(
        self, n_paths: int, n_features: int = 1024, generator: torch.Generator | None = None
    ) -> "PriorPaths":
        """Draw ``n_paths`` random-feature prior paths per output dimension (see :class:`PriorPaths`)."""
        return PriorPaths.draw(self, n_paths, n_features, generator)


def _value_kernel(views: tuple, t1: torch.Tensor, t2: torch.Tensor) -> torch.Tensor:
    """``k_d(t1_i, t2_j)`` `(*batch, D, n1, n2)` with the fewest tensor passes (no autograd).

    The hot path of adaptation (the Gram matrix, the learned mean at the via times and the
    cross-covariance on the grid are plain values): the profile works on ``|r|``, shared by every
    dimension, and on ``c_d |r|`` in place, 4-7 passes where the derivative code takes 9-11; the
    values agree with :func:`_profile` to rounding (tested). ``views`` is
    :meth:`TimeKernel._view_cache`.
    """
    s, _, lv, factor, one, _, center, family, linear = views
    r = t1.unsqueeze(-1) - t2.unsqueeze(-2)  # (*batch, n1, n2)
    if r.dim() > 2:
        r = r.unsqueeze(-3)  # (*batch, 1, n1, n2): dimensions broadcast in
    if family == "rbf":
        k = torch.mul(r.square_(), factor).exp_()  # exp(-r^2 / 2l^2)
    else:
        nu = torch.mul(r.abs_(), factor)  # -u, u = sqrt(2 nu) |r| / l
        if family == "matern52":
            k = torch.addcmul(one, nu, nu - 3.0, value=1.0 / 3.0).mul_(nu.exp())  # (1 + u + u^2/3) e^-u
        elif family == "matern32":
            k = torch.rsub(nu, 1.0).mul_(nu.exp())  # (1 + u) e^-u
        else:
            k = nu.exp_()
    k = k.mul_(s)
    if linear:
        if t1.dim() == 1 and t2.dim() == 1:
            k = k.addcmul_(lv * (t1 - center).unsqueeze(-1), t2 - center)
        else:
            k = k + lv * ((t1 - center)[..., None, :, None] * (t2 - center)[..., None, None, :])
    return k


@dataclass
class PriorPaths:
    """Random-feature sample paths of a :class:`TimeKernel` prior, as continuous functions.

    ``f(t) = sqrt(2 s / L) sum_l w_l cos(omega_l t + b_l) [+ sqrt(v) w0 (t - c)]`` with
    ``omega_l`` drawn from the kernel's spectral density (Gaussian for rbf, Student-t with ``2 nu``
    degrees of freedom for Matern nu), ``b_l ~ U(0, 2 pi)``, ``w ~ N(0, 1)``. Every path has its own
    features, so the covariance of the paths is exactly ``k`` (not only as ``L -> inf``); the paths
    are Gaussian only in the limit of many features. Derivatives are exact derivatives of the
    paths.

    Shapes: ``omega, phase, weight`` `(S, D, L)`; ``linear_weight`` `(S, D)`.
    """

    kernel: TimeKernel
    omega: torch.Tensor
    phase: torch.Tensor
    weight: torch.Tensor
    linear_weight: torch.Tensor = field(default=None)  # type: ignore[assignment]

    @classmethod
    def draw(cls, kernel: TimeKernel, n_paths: int, n_features: int, generator: torch.Generator | None) -> "PriorPaths":
        kw = dict(dtype=kernel.outputscale.dtype, device=kernel.outputscale.device)
        d = kernel.n_dims
        shape = (n_paths, d, n_features)
        z = torch.randn(shape, generator=generator, **kw)
        if kernel.family == "rbf":
            omega = z / kernel.lengthscale[:, None]
        else:
            nu = {"matern52": 2.5, "matern32": 1.5, "matern12": 0.5}[kernel.family]
            # Student-t with 2 nu dof: z / sqrt(chi2_{2nu} / (2 nu)); chi2_k = 2 * Gamma(k/2, 1)
            gamma = torch._standard_gamma(torch.full(shape, nu, **kw), generator=generator)
            omega = z * torch.rsqrt(gamma / nu) / kernel.lengthscale[:, None]
        phase = 2 * math.pi * torch.rand(shape, generator=generator, **kw)
        weight = torch.randn(shape, generator=generator, **kw)
        linear_weight = torch.randn((n_paths, d), generator=generator, **kw)
        return cls(kernel, omega, phase, weight, linear_weight)

    def __call__(self, t: torch.Tensor, order: int = 0) -> torch.Tensor:
        """Evaluate the paths (or their ``order``-th time derivative) at ``t (T,)``: `(S, D, T)`.

        ``S x D x L x T`` trigonometric evaluations, done in cache-sized chunks of time; on a
        uniform grid (``linspace``, a resampled demonstration's clock) by angle addition instead
        (:meth:`_uniform`), about 8x fewer.
        """
        k = self.kernel
        s, d, n_features = self.omega.shape
        step = _uniform_step(t)
        if step is not None:
            f = self._uniform(t, step, order)
        else:
            # chunk over time so that S x D x L x chunk stays in cache (2**20 elements: on this
            # project's CPU twice as fast as 2**22)
            chunk = max(1, (1 << 20) // max(1, s * d * n_features))
            f = torch.cat([self._features(t[i:i + chunk], order) for i in range(0, t.numel(), chunk)], dim=-1) \
                if t.numel() > chunk else self._features(t, order)
        f = f * torch.sqrt(2 * k.outputscale / n_features)[:, None]
        if k.linear:
            lin = torch.sqrt(k.linear_variance)[:, None] * self.linear_weight.unsqueeze(-1)
            if order == 0:
                f = f + lin * (t - k.center)
            elif order == 1:
                f = f + lin
        return f

    def _amplitude(self, order: int) -> torch.Tensor:
        return self.weight * self.omega**order * (-1.0 if order else 1.0)  # d/dt cos = -w sin, d2 = -w^2 cos

    def _features(self, t: torch.Tensor, order: int) -> torch.Tensor:
        """``sum_l a_l trig(omega_l t + b_l)`` `(S, D, T)`, directly."""
        s, d, n_features = self.omega.shape
        # arg = omega t + phase, one fused op; then the feature sum as a batched matrix product
        omega = self.omega.reshape(s * d, n_features, 1)
        arg = torch.baddbmm(self.phase.reshape(s * d, n_features, 1), omega, t.reshape(1, 1, -1).expand(s * d, 1, -1))
        trig = arg.cos_() if order != 1 else arg.sin_()
        return torch.bmm(self._amplitude(order).reshape(s * d, 1, n_features), trig).reshape(s, d, -1)

    def _uniform(self, t: torch.Tensor, step: float, order: int) -> torch.Tensor:
        """The feature sum on ``t_i = t_0 + i h`` by angle addition, `(S, D, T)`.

        With ``i = j B + k``: ``cos(w t_i + b) = cos(a_j) cos(c_k) - sin(a_j) sin(c_k)``,
        ``a_j = w (t_0 + j B h) + b``, ``c_k = w k h`` (and ``sin(a + c)`` likewise for odd
        orders), so the sum over features is one product of `(J, 2L)` by `(2L, B)` per path:
        ``2 L (J + B)`` trigonometric evaluations instead of ``L T``. Why by hand: no library
        evaluates random-feature sums this way; it agrees with :meth:`_features` to rounding
        (tested), as accurate as the direct form (each factor is a directly evaluated angle).
        """
        s, d, n_features = self.omega.shape
        n = t.shape[0]
        block = max(8, int(math.sqrt(n)))
        blocks = -(-n // block)
        kw = dict(dtype=t.dtype, device=t.device)
        omega = self.omega.reshape(s * d, n_features, 1)
        starts = float(t[0]) + step * block * torch.arange(blocks, **kw)
        a = torch.baddbmm(self.phase.reshape(s * d, n_features, 1), omega, starts.reshape(1, 1, -1).expand(s * d, 1, -1))
        c = omega * (step * torch.arange(block, **kw))  # (S D, L, B)
        amp = self._amplitude(order).reshape(s * d, n_features, 1)
        # written in place into the two factors (fresh large tensors cost page faults here)
        left = torch.empty((s * d, 2 * n_features, blocks), **kw)
        right = torch.empty((s * d, 2 * n_features, block), **kw)
        first, second = left[:, :n_features], left[:, n_features:]
        if order == 1:  # sin(a + c) = sin a cos c + cos a sin c
            torch.sin(a, out=first).mul_(amp)
            torch.cos(a, out=second).mul_(amp)
        else:  # cos(a + c) = cos a cos c - sin a sin c
            torch.cos(a, out=first).mul_(amp)
            torch.sin(a, out=second).mul_(amp).neg_()
        torch.cos(c, out=right[:, :n_features])
        torch.sin(c, out=right[:, n_features:])
        f = torch.bmm(left.transpose(1, 2), right)  # (S D, J, B)
        return f.reshape(s, d, blocks * block)[..., :n]


def _uniform_step(t: torch.Tensor, min_length: int = 256) -> float | None:
    """``h`` when ``t`` is ``t_0 + i h`` to rounding (``linspace``), else None."""
    if t.dim() != 1 or t.shape[0] < min_length or t.requires_grad:
        return None
    n = t.shape[0]
    first, last = t[0].item(), t[-1].item()
    step = (last - first) / (n - 1)
    if not step > 0:
        return None
    ideal = torch.arange(n, dtype=t.dtype, device=t.device).mul_(step).add_(first)
    scale = max(abs(first), abs(last))
    return step if float((t - ideal).abs().max()) <= 8 * torch.finfo(t.dtype).eps * scale else None


# --- initialisation and selection -----------------------------------------------------------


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
    n = t.shape[0]
    stride = max(1, n // (2 * n_points))
    idx = torch.arange(0, n, stride, device=t.device)[: 2 * n_points]
    cond, held = idx[0::2], idx[1::2]
    if held.numel() == 0:
        cond = held = idx
    tc, th = t[cond], t[held]
    yc, yh = y[:, cond], y[:, held]
    nc, nh = noise[:, cond], noise[:, held]
    d = y.shape[0]
    kw = dict(dtype=t.dtype, device=t.device)
    distances: dict[str, torch.Tensor] = {}
    particles: dict[str, dict[str, torch.Tensor]] = {}
    eye = torch.eye(cond.numel(), **kw)
    for spec in candidates:
        family, linear = parse_spec(spec)
        init = initial_hyperparameters(t, y, spec)
        p = n_particles
        draw = {
            "lengthscale": init["lengthscale"] * torch.exp(0.75 * torch.randn((p, d), generator=generator, **kw)),
            "outputscale": init["outputscale"] * torch.exp(0.5 * torch.randn((p, d), generator=generator, **kw)),
        }
        if linear:
            draw["linear_variance"] = init["linear_variance"] * torch.exp(0.5 * torch.randn((p, d), generator=generator, **kw))
        kernel = TimeKernel(
            spec,
            draw["outputscale"].reshape(-1),
            draw["lengthscale"].reshape(-1),
            draw["linear_variance"].reshape(-1) if linear else None,
            init["center"],
        )
        # all particles x dims as one batch of P * D kernels
        kcc = kernel(tc, tc).reshape(p, d, cond.numel(), cond.numel()) + torch.diag_embed(nc).unsqueeze(0)
        khc = kernel(th, tc).reshape(p, d, held.numel(), cond.numel())
        khh = kernel.diag(th).reshape(p, d, held.numel())
        chol, info = torch.linalg.cholesky_ex(kcc + 1e-8 * eye)
        alpha = torch.cholesky_solve(yc.unsqueeze(0).unsqueeze(-1), chol).squeeze(-1)
        mean = (khc @ alpha.unsqueeze(-1)).squeeze(-1)
        v = torch.linalg.solve_triangular(chol, khc.transpose(-1, -2), upper=False)
        var = (khh - v.pow(2).sum(-2)).clamp_min(0) + nh.unsqueeze(0)
        sim = mean + var.sqrt() * torch.randn(mean.shape, generator=generator, **kw)
        rho = (sim - yh.unsqueeze(0)).pow(2).mean(dim=(-1, -2)).sqrt()
        rho = torch.where(info.reshape(p, d).any(-1), torch.full_like(rho, float("inf")), rho)
        distances[spec] = rho
        particles[spec] = {**draw, "center": init["center"]}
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
