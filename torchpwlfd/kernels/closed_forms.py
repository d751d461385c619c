"""Stationary kernel profiles over time and their derivatives, in closed form.

A primitive has one GP per output dimension; its stationary part is ``s_d g(|t - t'| / l_d)``
with ``g`` one of the families ``rbf``, ``matern52``, ``matern32``, ``matern12``. This module
evaluates ``g`` and its derivatives ``g^(n)(r)``, ``r = t - t'``; the kernel's mixed derivatives
follow as ``d^a_t d^b_t' k = (-1)^b s g^(a+b)(r)``.

Why by hand: GPyTorch provides these families but not mixed derivative orders up to 2 x 2 for
Matern 5/2, and its per-call dispatch costs more than a whole `M = 3` pathwise update. The
closed forms are checked against GPyTorch and autograd in the tests.

Every derivative is ``P_n(z) e^(-q(z)) F^n`` (times ``sign(r)`` for odd ``n`` of a function of
``|r|``) with the polynomial ``P_n`` read from one table, :data:`COEFFICIENTS`, for integer
orders and for per-entry orders alike.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import torch

__all__ = ["FAMILIES", "COEFFICIENTS", "KernelViews", "parse_spec", "stationary_derivative", "value_kernel"]

# Highest total derivative order a + b each stationary family supports.
FAMILIES = {"rbf": 4, "matern52": 4, "matern32": 2, "matern12": 0}

# COEFFICIENTS[family][n][j]: coefficient of z^j in P_n. rbf (z = r / l): (-1)^n He_n(z), He the
# probabilists' Hermite polynomials, since d^n/dr^n exp(-z^2/2) = (-1/l)^n He_n(z) exp(-z^2/2).
# Matern (z = u = sqrt(2 nu) |r| / l): the n-th u-derivative of (1 + u + u^2/3) e^-u (5/2) or
# (1 + u) e^-u (3/2), divided by e^-u.
COEFFICIENTS = {
    "rbf": ((1.0,), (0.0, -1.0), (-1.0, 0.0, 1.0), (0.0, 3.0, 0.0, -1.0), (3.0, 0.0, -6.0, 0.0, 1.0)),
    "matern52": ((1.0, 1.0, 1 / 3), (0.0, -1 / 3, -1 / 3), (-1 / 3, -1 / 3, 1 / 3), (0.0, 1.0, -1 / 3),
                 (1.0, -5 / 3, 1 / 3)),
    "matern32": ((1.0, 1.0), (0.0, -1.0), (-1.0, 1.0)),
}

_SQRT3 = math.sqrt(3.0)
_SQRT5 = math.sqrt(5.0)


class KernelViews(NamedTuple):
    """What :func:`value_kernel` reads of a :class:`~torchpwlfd.kernels.TimeKernel`, prepared once
    per set of hyperparameters (:meth:`TimeKernel.views`): `(D, 1, 1)` views that broadcast over
    `(*batch, D, n1, n2)` kernel matrices."""

    outputscale: torch.Tensor  # (D, 1, 1)
    lengthscale: torch.Tensor  # (D, 1, 1) seconds
    linear_variance: torch.Tensor  # (D, 1, 1), zeros without a linear part
    factor: torch.Tensor  # (D, 1, 1): -1/(2 l^2) (rbf) or -sqrt(2 nu)/l (Matern), times |r| or r^2
    one: torch.Tensor  # () a one on the kernel's device, for in-place polynomial evaluation
    max_lengthscale: float  # the largest lengthscale (the resolution of close via times)
    center: torch.Tensor  # () the pivot of the linear part
    family: str
    linear: bool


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


def _value_profile(family: str, r: torch.Tensor, lengthscale: torch.Tensor) -> torch.Tensor:
    """``g(r)``; without autograd in fewer passes, in place (the costly N x N case)."""
    fast = not (torch.is_grad_enabled() and (r.requires_grad or lengthscale.requires_grad))
    if family == "rbf":
        x = r / lengthscale
        return torch.exp(x.square_().mul_(-0.5)) if fast else torch.exp(-0.5 * x * x)
    if family == "matern12":
        return torch.exp(-r.abs() / lengthscale)
    u = ((_SQRT5 if family == "matern52" else _SQRT3) / lengthscale) * r.abs()
    if family == "matern52":
        poly = torch.addcmul(u + 1, u, u, value=1 / 3)
    else:
        poly = u + 1
    return poly.mul_(torch.neg(u).exp_()) if fast else poly * torch.exp(-u)


def _horner(coefficients: tuple[float, ...], z: torch.Tensor) -> torch.Tensor:
    poly = z * coefficients[-1] + coefficients[-2]
    for c in coefficients[-3::-1]:
        poly = poly * z + c
    return poly


def _int_order(family: str, r: torch.Tensor, lengthscale: torch.Tensor, n: int) -> torch.Tensor:
    """``g^(n)(r)`` for one integer order ``n >= 1``."""
    if family == "rbf":
        z = r / lengthscale
        return _horner(COEFFICIENTS["rbf"][n], z) * torch.exp(-0.5 * z * z) / lengthscale**n
    factor = (_SQRT5 if family == "matern52" else _SQRT3) / lengthscale
    u = factor * r.abs()
    out = _horner(COEFFICIENTS[family][n], u) * torch.exp(-u) * factor**n
    # odd derivatives of a function of |r| carry sign(r); at r = 0 they vanish for the orders allowed
    return out * torch.sign(r) if n % 2 else out


def _table(family: str, dtype: torch.dtype, device) -> torch.Tensor:
    """:data:`COEFFICIENTS` of ``family`` as a tensor: row j, column n (zero-padded)."""
    return _coefficient_table(family, dtype, str(device))


@functools.lru_cache(maxsize=None)  # the cache's one owner: a constant table per (family, dtype, device)
def _coefficient_table(family: str, dtype: torch.dtype, device: str) -> torch.Tensor:
    columns = COEFFICIENTS[family]
    degree = max(len(c) for c in columns)
    padded = [list(c) + [0.0] * (degree - len(c)) for c in columns]
    return torch.tensor(padded, dtype=dtype, device=device).T.contiguous()


def _per_entry_order(family: str, r: torch.Tensor, lengthscale: torch.Tensor, n: torch.Tensor) -> torch.Tensor:
    """``g^(n)(r)`` for an integer tensor ``n`` broadcasting against ``r`` (mixed orders in one
    matrix, one pass: each entry's polynomial is gathered from the table, ``F^n e^(-q)`` is one
    exponential, so every order costs the same few passes)."""
    table = _table(family, r.dtype, r.device)
    degree = table.shape[0]
    coefficients = table.index_select(1, n.reshape(-1)).view(degree, *n.shape).unbind(0)
    n_float = n.to(r.dtype)
    if family == "rbf":
        inv = 1.0 / lengthscale
        z = r * inv
        exponent = torch.addcmul(n_float * inv.log(), z, z, value=-0.5)  # n log(1/l) - z^2 / 2
        sign = None  # (-1)^n is in the table
    else:
        factor = (_SQRT5 if family == "matern52" else _SQRT3) / lengthscale
        z = factor * r.abs()
        exponent = torch.sub(n_float * factor.log(), z)  # n log F - u
        odd = (n % 2).bool()
        sign = torch.where(odd, torch.sign(r), torch.ones((), dtype=r.dtype, device=r.device))  # d/dr |r| = sign(r)
    poly = coefficients[-1]
    for j in range(degree - 2, -1, -1):  # Horner
        poly = torch.addcmul(coefficients[j], poly, z)
    out = poly * torch.exp(exponent)
    return out if sign is None else out * sign


def stationary_derivative(family: str, r: torch.Tensor, lengthscale: torch.Tensor, n: torch.Tensor | int) -> torch.Tensor:
    """``g^(n)(r)``: the n-th derivative in ``r`` of the stationary profile (unit output scale).

    ``n`` is an int or an integer tensor broadcasting against ``r``; the caller checks that it
    does not exceed :data:`FAMILIES` ``[family]``.
    """
    if isinstance(n, int):
        if n == 0 or family == "matern12":
            return _value_profile(family, r, lengthscale)
        return _int_order(family, r, lengthscale, n)
    if family == "matern12":
        return torch.exp(-r.abs() / lengthscale)
    return _per_entry_order(family, r, lengthscale, n)


def value_kernel(views: KernelViews, t1: torch.Tensor, t2: torch.Tensor) -> torch.Tensor:
    """``k_d(t1_i, t2_j)`` `(*batch, D, n1, n2)` with the fewest tensor passes (no autograd).

    The hot path of adaptation (the Gram matrix, the learned mean at the via times and the
    cross-covariance on the grid are plain values): the profile works on ``|r|``, shared by every
    dimension, and on ``c_d |r|`` in place, 4-7 passes where the derivative code takes 9-11; the
    values agree with :func:`stationary_derivative` to rounding (tested). ``views`` is
    :meth:`TimeKernel.views`.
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
