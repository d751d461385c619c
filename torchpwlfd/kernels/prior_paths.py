"""Random-feature sample paths of a :class:`~torchpwlfd.kernels.TimeKernel` prior."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch

__all__ = ["PriorPaths", "uniform_step"]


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

    kernel: "TimeKernel"  # torchpwlfd.kernels.TimeKernel (not imported: it imports this module)
    omega: torch.Tensor
    phase: torch.Tensor
    weight: torch.Tensor
    linear_weight: torch.Tensor = field(default=None)  # type: ignore[assignment]

    @classmethod
    def draw(cls, kernel: "TimeKernel", n_paths: int, n_features: int, generator: torch.Generator | None) -> "PriorPaths":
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
        step = uniform_step(t)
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


def uniform_step(t: torch.Tensor, min_length: int = 256) -> float | None:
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
