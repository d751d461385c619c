"""Task-parameterized Gaussian process regression (TP-GPR): GPR from frames to trajectory models.

The formulation implemented is "Gaussian process regression used for task adaptation" of Calinon,
"A tutorial on task-parameterized movement learning and retrieval" (Intelligent Service Robotics,
2016, Eq. 46, the nonparametric task-adaptive baseline of that tutorial):

1. Trajectory models: the `K` demonstrations are encoded at once by one GMM of `C` components over
   the stacked data ``(t, x_1(t), ..., x_K(t))`` (time-based initialisation, EM), so every
   demonstration `k` gets a GMM ``{pi_c, mu_c^k, Sigma_c^k}`` over ``(t, x_k)`` with the same
   priors and time segmentation. Its parameters, flattened, are the *output* vector ``v_k``.
2. Task parameters: the *input* ``theta_k`` stacks, for every frame, its origin divided by the
   demonstrations' extent and its axes ``A_j`` (flattened), so inputs are unit-free.
3. GPR from ``theta`` to ``v`` with a squared-exponential kernel
   ``k(theta, theta') = s^2 exp(-|theta - theta'|^2 / (2 l^2))`` and noise ``sigma_n^2``:
   ``v(theta*) = m + k(theta*, Theta) (K + sigma_n^2 I)^-1 (V - m)``; ``m`` is the demonstrations'
   mean output (``prior_mean="mean"``, default) or zero (``"zero"``, the tutorial's code).
4. The predicted covariances are symmetrised and their eigenvalues floored (in units of the data
   spread), then Gaussian mixture regression on time gives the trajectory.

The tutorial follows step 4 with a spring-damper system tracking the GMR path; the benchmark
measures the GMR path itself (the tracking would only lag behind it).

With one demonstration GPR has one training pair: with ``prior_mean="mean"`` the prediction is
that demonstration's model whatever the frames, with ``"zero"`` it shrinks towards zero away from
it. Neither can adapt: the method needs demonstrations that span the task parameters.
"""

from __future__ import annotations


import torch

from torchpwlfd.baselines.frames import Frame, TaskParameterizedMethod
from torchpwlfd.baselines.tpgmm import (
    fit_task_parameterized_gmm,
    gaussian_mixture_regression,
    time_based_initialization,
)

__all__ = ["TaskParameterizedGPR", "squared_exponential_kernel"]


def squared_exponential_kernel(a: torch.Tensor, b: torch.Tensor, lengthscale: float, variance: float) -> torch.Tensor:
    """``s^2 exp(-|a_i - b_j|^2 / (2 l^2))`` `(I, J)` for inputs `(I, F)` and `(J, F)`."""
    sq = ((a.unsqueeze(1) - b.unsqueeze(0)) ** 2).sum(-1)
    return variance * torch.exp(-0.5 * sq / lengthscale**2)


class TaskParameterizedGPR(TaskParameterizedMethod):
    """GPR from task parameters (frames) to GMM trajectory models, then GMR on time.

    Args:
        n_components: `C`, Gaussians of the trajectory model.
        lengthscale: ``l`` of the kernel over the (unit-free) task parameters.
        signal_variance: ``s^2``.
        noise: ``sigma_n^2``, GPR noise variance (relative to ``s^2``).
        prior_mean: ``"mean"`` (the demonstrations' mean model) or ``"zero"``.
        reg_covar: diagonal regularisation of the GMM covariances in squared data units;
            ``None`` uses ``1e-4`` times each dimension's variance.
        covariance_floor: smallest eigenvalue of a predicted covariance after scaling each
            dimension by its spread in the data.
        max_iter, tol: EM settings of the trajectory model.

    After :meth:`fit`: ``priors_`` `(C,)`, ``inputs_`` `(K, F)`, ``outputs_`` `(K, V)`.
    """

    name = "tp-gpr"

    def __init__(
        self,
        n_components: int = 10,
        lengthscale: float = 1.0,
        signal_variance: float = 1.0,
        noise: float = 1e-3,
        prior_mean: str = "mean",
        reg_covar: float | None = None,
        covariance_floor: float = 1e-6,
        max_iter: int = 300,
        tol: float = 1e-6,
    ):
        super().__init__()
        if isinstance(n_components, bool) or not isinstance(n_components, int) or n_components < 1:
            raise ValueError(f"n_components must be a positive int, got {n_components!r}")
        for name, value in (("lengthscale", lengthscale), ("signal_variance", signal_variance)):
            if not value > 0:
                raise ValueError(f"{name} must be positive, got {value!r}")
        for name, value in (("noise", noise), ("covariance_floor", covariance_floor)):
            if not value >= 0:
                raise ValueError(f"{name} must be non-negative, got {value!r}")
        if prior_mean not in ("mean", "zero"):
            raise ValueError(f"prior_mean must be 'mean' or 'zero', got {prior_mean!r}")
        if reg_covar is not None and not reg_covar >= 0:
            raise ValueError(f"reg_covar must be non-negative or None, got {reg_covar!r}")
        self.n_components = n_components
        self.lengthscale = float(lengthscale)
        self.signal_variance = float(signal_variance)
        self.noise = float(noise)
        self.prior_mean = prior_mean
        self.reg_covar = reg_covar
        self.covariance_floor = float(covariance_floor)
        self.max_iter = max_iter
        self.tol = tol

    def task_parameters(self, frames: list[Frame]) -> torch.Tensor:
        """`(F,)` the GPR input for one set of frames: origins / extent and axes, per frame."""
        return torch.cat([torch.cat([f.origin / self._scale, f.rotation.reshape(-1)]) for f in frames])

    def _fit(self, positions: torch.Tensor, t: torch.Tensor, frames: list[list[Frame]]) -> None:
        k, n, d = positions.shape
        c = self.n_components
        stacked = torch.cat([t.unsqueeze(-1), positions.permute(1, 0, 2).reshape(n, k * d)], dim=-1)
        data = stacked.unsqueeze(0)  # (1, N, 1 + K D)
        variance = data.var(dim=1, unbiased=False)
        if self.reg_covar is not None:
            reg = torch.full_like(variance, float(self.reg_covar))
        else:
            reg = 1e-4 * torch.where(variance > 0, variance, 1.0)
        priors, means, covs = time_based_initialization(data, c, reg)
        result = fit_task_parameterized_gmm(data, priors, means, covs, reg, max_iter=self.max_iter, tol=self.tol)
        means, covs = result["means"][0], result["covariances"][0]
        outputs = []
        for demo in range(k):
            index = torch.cat(
                [torch.zeros(1, dtype=torch.long, device=means.device), 1 + demo * d + torch.arange(d, device=means.device)]
            )
            mu = means[:, index]
            sigma = covs[:, index][:, :, index]
            outputs.append(torch.cat([mu.reshape(-1), sigma.reshape(-1)]))
        self.priors_ = result["priors"]
        self.outputs_ = torch.stack(outputs)  # (K, V)
        flat = positions.reshape(-1, d)
        self._scale = float((flat.amax(0) - flat.amin(0)).norm())
        if self._scale == 0.0:
            raise ValueError("positions must not all be the same point")
        self.inputs_ = torch.stack([self.task_parameters(f) for f in frames])  # (K, F)
        self._spread = torch.cat([t.std().reshape(1), flat.std(0)]).clamp_min(torch.finfo(torch.float64).tiny)
        if self.prior_mean == "mean":
            self._mean = self.outputs_.mean(0)
        else:
            self._mean = torch.zeros_like(self.outputs_[0])
        gram = squared_exponential_kernel(self.inputs_, self.inputs_, self.lengthscale, self.signal_variance)
        gram = gram + self.noise * torch.eye(k, dtype=torch.float64, device=gram.device)
        self._alpha = torch.linalg.solve(gram, self.outputs_ - self._mean)  # (K, V)

    def trajectory_model(self, frames: list[Frame]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The GMM predicted for new frames: ``(priors (C,), means (C, 1 + D), covariances (C, 1 + D, 1 + D))``."""
        c, e = self.n_components, self._dim + 1
        query = self.task_parameters(frames).unsqueeze(0)
        k_star = squared_exponential_kernel(query, self.inputs_, self.lengthscale, self.signal_variance)
        v = (self._mean + k_star @ self._alpha).squeeze(0)
        means = v[: c * e].reshape(c, e)
        covs = v[c * e :].reshape(c, e, e)
        covs = 0.5 * (covs + covs.transpose(-1, -2))
        # Floor the eigenvalues where every dimension has unit spread, so time (s) and position
        # (data units) are floored alike.
        scale = torch.diag(self._spread)
        inv_scale = torch.diag(1.0 / self._spread)
        values, vectors = torch.linalg.eigh(inv_scale @ covs @ inv_scale)
        values = values.clamp_min(self.covariance_floor)
        covs = scale @ (vectors * values.unsqueeze(-2)) @ vectors.transpose(-1, -2) @ scale
        return self.priors_, means, 0.5 * (covs + covs.transpose(-1, -2))

    def _adapt(self, frames: list[Frame], t: torch.Tensor) -> torch.Tensor:
        priors, means, covs = self.trajectory_model(frames)
        mean, _ = gaussian_mixture_regression(priors, means, covs, t.unsqueeze(-1))
        return mean
