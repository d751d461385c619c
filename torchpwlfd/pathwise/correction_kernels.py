"""Correction kernels ``k_c`` of the pathwise update: the learned kernel, the learned GP's
posterior kernel, or a user's GPyTorch kernel (closed forms where its structure allows)."""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import torch

from torchpwlfd.kernels import TimeKernel
from torchpwlfd.posterior import PosteriorState

__all__ = ["CorrectionKernel", "PosteriorKernel", "GPyTorchCorrectionKernel", "closed_form_kernel", "correction_kernel"]


@runtime_checkable
class CorrectionKernel(Protocol):
    """What the pathwise update needs of a correction kernel ``k_c`` (standardised units).

    Implemented by the learned :class:`~torchpwlfd.kernels.TimeKernel` (structurally),
    :class:`PosteriorKernel` and :class:`GPyTorchCorrectionKernel`.

    Attributes:
        max_order: the highest derivative order per argument the kernel can give (0, 1 or 2).
    """

    max_order: int

    def __call__(self, t1: torch.Tensor, t2: torch.Tensor, order1: torch.Tensor | int = 0,
                 order2: torch.Tensor | int = 0) -> torch.Tensor:
        """``d^order1_t d^order2_t' k_c(t1, t2)``: `(*, D, n1, n2)` for ``t1 (*, n1)``, ``t2 (*, n2)``
        (orders an int or a per-time integer tensor)."""
        ...

    def diag(self, t: torch.Tensor, order: int = 0) -> torch.Tensor:
        """``d^o_t d^o_t' k_c(t, t)`` at equal times: `(*, D, n)` for ``t (*, n)``."""
        ...


class PosteriorKernel(CorrectionKernel):
    """The learned GP's posterior kernel (given the demonstrations), in standardised units.

    ``k_post(a, b) = k(a, b) - k(a, X) (K_XX + R)^-1 k(X, b)``, derivatives included.
    """

    def __init__(self, state: PosteriorState):
        self.state = state
        self.max_order = state.kernel.max_order

    def __call__(self, t1, t2, order1=0, order2=0):
        s = self.state
        k = s.kernel
        a = k(t1, s.train_t, order1, 0)  # (*, D, n1, N)
        b = k(s.train_t, t2, 0, order2)  # (*, D, N, n2)
        chol = s.factor
        while chol.dim() < b.dim():
            chol = chol.unsqueeze(0)
        z = torch.cholesky_solve(b, chol.expand(*b.shape[:-2], *chol.shape[-2:]))
        return k(t1, t2, order1, order2) - a @ z

    def diag(self, t, order=0):
        s = self.state
        kxt = s.kernel(s.train_t, t, 0, order)
        v = torch.linalg.solve_triangular(s.factor, kxt, upper=False)
        return s.kernel.diag(t, order) - v.pow(2).sum(-2)


class GPyTorchCorrectionKernel(CorrectionKernel):
    """A user's GPyTorch kernel used as correction kernel ``k_c``.

    It is evaluated on raw times (seconds) and read in data units (divided by each dimension's
    output scale squared to match the standardised residuals). Derivative cross-covariances come
    from autograd, element by element (each output depends on its own pair of inputs only).
    """

    max_order = 2

    def __init__(self, kernel, state: PosteriorState):
        self.kernel = kernel.to(dtype=state.dtype, device=state.device)
        self.state = state

    def _pairs(self, t1, t2, o1, o2):
        d = self.state.n_dims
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
        o1 = torch.as_tensor(order1, device=t1.device).expand(t1.shape) if not isinstance(order1, int) else None
        o2 = torch.as_tensor(order2, device=t2.device).expand(t2.shape) if not isinstance(order2, int) else None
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
        return out / self.state.scale.pow(2)[:, None, None]

    def diag(self, t, order=0):
        """``d^o_t d^o_t' k_c(t, t)`` at equal times: `(*batch, D, n)` for ``t (*batch, n)``."""
        k = self(t.unsqueeze(-1), t.unsqueeze(-1), order, order)  # (*batch, n, D, 1, 1)
        return k.squeeze(-1).squeeze(-1).movedim(-1, -2)


def closed_form_kernel(kernel, state: PosteriorState) -> TimeKernel | None:
    """A GPyTorch RBF/Matern kernel (scaled, optionally plus a linear kernel) as a TimeKernel in
    standardised units, so its derivatives are exact closed forms; None for other structures."""
    import gpytorch

    d = state.n_dims
    kw = dict(dtype=state.dtype, device=state.device)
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
        out = scale.reshape(-1).expand(d) / state.scale.pow(2)
        lin = None
        if linear:
            lin = linear[0].variance.detach().to(**kw).reshape(-1).expand(d) / state.scale.pow(2)
    except RuntimeError:
        return None  # batch shapes that are not one kernel per output dimension
    return TimeKernel(family + ("+linear" if linear else ""), out.clone(), ls.clone(), None if lin is None else lin.clone(),
                      0.0, **kw)


def correction_kernel(state: PosteriorState, kernel: Any) -> CorrectionKernel:
    """The correction kernel ``k_c`` named by ``kernel`` (see :meth:`GPMovementPrimitive.adapt`):
    a callable ``k_c(t1, t2, order1, order2) -> (*, D, n1, n2)`` with ``diag(t, order)`` and
    ``max_order``, in standardised units."""
    if isinstance(kernel, str):
        if kernel == "learned":
            return state.kernel
        if kernel == "posterior":
            return PosteriorKernel(state)
        raise ValueError(f"kernel must be 'learned', 'posterior' or a GPyTorch kernel, got {kernel!r}")
    import gpytorch

    if isinstance(kernel, gpytorch.kernels.Kernel):
        closed = closed_form_kernel(kernel, state)
        return closed if closed is not None else GPyTorchCorrectionKernel(kernel, state)
    raise TypeError(f"kernel must be 'learned', 'posterior' or a gpytorch.kernels.Kernel, got {type(kernel).__name__}")
