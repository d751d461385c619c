"""The kernel over time of a movement primitive, one per output dimension, with closed-form
derivatives; the bridge to GPyTorch's kernels (the training model *is* GPyTorch's).

    k_d(t, t') = s_d * g(|t - t'| / l_d)  [+ v_d * (t - c)(t' - c)]

``g`` and its derivatives come from :mod:`torchpwlfd.kernels.closed_forms`. Differentiability:
rbf and matern52 allow a + b <= 4 (value, velocity and acceleration constraints), matern32
a + b <= 2 (values and velocities), matern12 values only.
"""

from __future__ import annotations

import torch
from torch import nn

from torchpwlfd.kernels.closed_forms import (_SQRT3, _SQRT5, FAMILIES, KernelViews, parse_spec,
                                             stationary_derivative, value_kernel)
from torchpwlfd.kernels.prior_paths import PriorPaths

__all__ = ["TimeKernel"]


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
        dtype, device: where the buffers live when the hyperparameters are plain numbers (default
            float64 on the CPU) or are to be converted; otherwise those of ``outputscale``.
    """

    def __init__(
        self,
        spec: str,
        outputscale: torch.Tensor,
        lengthscale: torch.Tensor,
        linear_variance: torch.Tensor | None = None,
        center: float | torch.Tensor = 0.0,
        *,
        dtype: torch.dtype | None = None,
        device: torch.device | str | None = None,
    ):
        super().__init__()
        self.family, self.linear = parse_spec(spec)
        if not isinstance(outputscale, torch.Tensor):  # plain numbers: float64 on the given device
            outputscale = torch.as_tensor(outputscale, dtype=dtype or torch.float64, device=device or "cpu")
        elif dtype is not None or device is not None:
            outputscale = outputscale.to(dtype=dtype, device=device)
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
        kw = dict(dtype=outputscale.dtype, device=outputscale.device)
        self.register_buffer("linear_variance", torch.as_tensor(linear_variance, **kw).clone())
        self.register_buffer("center", torch.as_tensor(center, **kw).clone())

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
        if type(order1) is int and type(order2) is int and order1 == 0 == order2 \
                and not (torch.is_grad_enabled() and self._needs_grad(t1, t2)):
            return value_kernel(self.views(), t1, t2)
        views = self.views()
        s, ls, lv = views.outputscale, views.lengthscale, views.linear_variance
        r = t1[..., None, :, None] - t2[..., None, None, :]
        if isinstance(order1, int) and isinstance(order2, int):
            n = order1 + order2
            if n > FAMILIES[self.family]:
                raise ValueError(self._order_message(n))
            k = stationary_derivative(self.family, r, ls, n)
            # d^b/dt'^b = (-1)^b d^b/dr^b
            k = k * (s if order2 % 2 == 0 else -s) if k.requires_grad else k.mul_(s if order2 % 2 == 0 else -s)
            if self.linear and order1 < 2 and order2 < 2:
                k = k + lv * self._linear_factor(t1, order1, -1) * self._linear_factor(t2, order2, -2)
            return k
        o1 = order1 if isinstance(order1, int) else order1.unsqueeze(-2).unsqueeze(-1)
        o2 = order2 if isinstance(order2, int) else order2.unsqueeze(-2).unsqueeze(-2)
        o1 = torch.as_tensor(o1, device=r.device)
        o2 = torch.as_tensor(o2, device=r.device)
        n = o1 + o2
        n_max = int(n.max())
        if n_max > FAMILIES[self.family]:
            raise ValueError(self._order_message(n_max))
        sign2 = 1 - 2 * (o2 % 2).to(r.dtype)
        k = (s * sign2) * stationary_derivative(self.family, r, ls, n)
        if self.linear:
            k = k + lv * self._linear_factor(t1, o1, -1) * self._linear_factor(t2, o2, -2)
        return k

    def _needs_grad(self, t1: torch.Tensor, t2: torch.Tensor) -> bool:
        return t1.requires_grad or t2.requires_grad or self.outputscale.requires_grad \
            or self.lengthscale.requires_grad or self.linear_variance.requires_grad or self.center.requires_grad

    def views(self) -> KernelViews:
        """The :class:`~torchpwlfd.kernels.closed_forms.KernelViews` of the hyperparameters,
        kept until a buffer is replaced (``.to()``, ``load_state_dict``)."""
        b = self._buffers
        cached = self.__dict__.get("_views_cache")
        if cached is None or cached[0] is not b["outputscale"] or cached[1] is not b["lengthscale"] \
                or cached[2] is not b["linear_variance"] or cached[3] is not b["center"]:
            ls = self.lengthscale[:, None, None]
            factor = {"rbf": -0.5 / ls.square(), "matern52": -_SQRT5 / ls, "matern32": -_SQRT3 / ls,
                      "matern12": -1.0 / ls}[self.family]
            views = KernelViews(self.outputscale[:, None, None], ls, self.linear_variance[:, None, None], factor,
                                torch.ones((), dtype=ls.dtype, device=ls.device), float(self.lengthscale.max()),
                                self.center, self.family, self.linear)
            cached = (b["outputscale"], b["lengthscale"], b["linear_variance"], b["center"], views)
            self.__dict__["_views_cache"] = cached
        return cached[4]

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
        k = self.outputscale[:, None] * (-1.0) ** order * stationary_derivative(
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
