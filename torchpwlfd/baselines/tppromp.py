"""Task-parameterized probabilistic movement primitives (TP-ProMP).

ProMP (Paraschos, Daniel, Peters, Neumann, "Probabilistic movement primitives", NeurIPS 2013):
a trajectory is ``y_d(t) = phi(z(t))^T w_d`` per dimension `d`, with `B` Gaussian basis functions
of the phase ``z = (t - t_0) / (t_1 - t_0)``, normalised to sum to one,
``phi_b(z) = exp(-(z - c_b)^2 / (2 h)) / sum_i exp(-(z - c_i)^2 / (2 h))``, centres ``c_b`` evenly
spaced on [0, 1] and width ``h = -1 / (8 B^2 ln(overlap))`` (the common choice, overlap 0.7). Each
demonstration's weights ``w = (w_1, ..., w_D)`` (dimension-major) are a ridge regression; the
weight distribution ``N(mu_w, Sigma_w)`` is their mean and maximum-likelihood covariance plus a
small diagonal regularisation.

Task parameterisation (the TP-GMM recipe of Calinon's tutorial, Intelligent Service Robotics 2016,
applied to ProMP): one weight distribution per frame `j`, learned from the demonstrations in that
frame's local coordinates. For new frames ``(A_j, b_j)`` each is mapped to the world — because the
normalised basis sums to one, ``y = A u + b`` is exactly ``w = (A ⊗ I_B) w_local + b ⊗ 1_B`` — and
the frames' Gaussians are multiplied:
``Sigma = (sum_j Sigma_j^-1)^-1``, ``mu = Sigma sum_j Sigma_j^-1 mu_j``.

Via-point conditioning (Paraschos et al. 2013, Eq. 5-6): observing ``y(t*) = y*`` with noise
``Sigma_y`` gives ``mu' = mu + K (y* - H mu)``, ``Sigma' = Sigma - K H Sigma``,
``K = Sigma H^T (H Sigma H^T + Sigma_y)^-1``, ``H`` the basis at ``t*``.

With one demonstration every frame's weight covariance is the regularisation alone, so the product
is the plain average of the frames' reproductions: the method's known failure without variation.
"""

from __future__ import annotations

import math
from typing import Any

import torch

from torchpwlfd._validation import as_float_tensor
from torchpwlfd.baselines.frames import Frame, TaskParameterizedMethod, gaussian_product

__all__ = ["TaskParameterizedProMP", "condition_weights"]


def condition_weights(
    mean: torch.Tensor,
    covariance: torch.Tensor,
    observation_matrix: torch.Tensor,
    values: torch.Tensor,
    noise: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Condition a Gaussian over weights on linear observations ``H w = y`` with noise.

    ``K = Sigma H^T (H Sigma H^T + R)^-1``; ``mu' = mu + K (y - H mu)``; ``Sigma' = Sigma - K H Sigma``.

    Args:
        mean: `(W,)`.
        covariance: `(W, W)`.
        observation_matrix: `(O, W)` ``H``.
        values: `(O,)` ``y``.
        noise: `(O, O)` ``R`` (may be zero when ``H Sigma H^T`` is positive definite).

    Returns:
        ``(mean (W,), covariance (W, W))``.
    """
    sh = covariance @ observation_matrix.T  # (W, O)
    innovation = observation_matrix @ sh + noise
    gain = torch.linalg.solve(innovation, sh.T).T  # (W, O)
    new_mean = mean + gain @ (values - observation_matrix @ mean)
    new_cov = covariance - gain @ sh.T
    return new_mean, 0.5 * (new_cov + new_cov.T)


class TaskParameterizedProMP(TaskParameterizedMethod):
    """One ProMP weight distribution per frame; product of the frames' Gaussians; via-points.

    Args:
        n_basis: `B`, basis functions per dimension.
        overlap: overlap of neighbouring basis functions, in (0, 1); sets the width ``h``.
        ridge: ridge coefficient ``lambda`` of the per-demonstration weight regression
            ``w_d = (Phi^T Phi + lambda I)^-1 Phi^T y_d``.
        reg_covar: diagonal added to each frame's weight covariance (squared data units);
            ``None`` (default) uses ``1e-6`` times the mean variance of that frame's local data.

    After :meth:`fit`: ``weight_means_`` `(P, D * B)` and ``weight_covariances_``
    `(P, D * B, D * B)`, dimension-major, in each frame's local coordinates.
    """

    name = "tp-promp"

    def __init__(self, n_basis: int = 20, overlap: float = 0.7, ridge: float = 1e-12, reg_covar: float | None = None):
        super().__init__()
        if isinstance(n_basis, bool) or not isinstance(n_basis, int) or n_basis < 2:
            raise ValueError(f"n_basis must be an int >= 2, got {n_basis!r}")
        if not 0.0 < overlap < 1.0:
            raise ValueError(f"overlap must lie in (0, 1), got {overlap!r}")
        if not ridge >= 0:
            raise ValueError(f"ridge must be non-negative, got {ridge!r}")
        if reg_covar is not None and not reg_covar >= 0:
            raise ValueError(f"reg_covar must be non-negative or None, got {reg_covar!r}")
        self.n_basis = n_basis
        self.overlap = overlap
        self.ridge = ridge
        self.reg_covar = reg_covar
        # No data yet to take a device from: made on the CPU, moved to the data's device by fit.
        self.centers = torch.linspace(0.0, 1.0, n_basis, dtype=torch.float64, device="cpu")
        self.width = -1.0 / (8.0 * n_basis**2 * math.log(overlap))

    def basis(self, t: Any) -> torch.Tensor:
        """Normalised basis functions `(T, B)` at times ``t`` `(T,)` (seconds), after :meth:`fit`."""
        if not self._fitted:
            raise ValueError("TaskParameterizedProMP must be fitted before basis")
        return self._basis(as_float_tensor(t, "t", dtype=torch.float64))

    def _basis(self, t: torch.Tensor) -> torch.Tensor:
        z = self._phase(t)
        log_phi = -((z.unsqueeze(-1) - self.centers) ** 2) / (2.0 * self.width)
        return torch.softmax(log_phi, dim=-1)

    def _fit(self, positions: torch.Tensor, t: torch.Tensor, frames: list[list[Frame]]) -> None:
        self.centers = self.centers.to(t.device)
        phi = self._basis(t)  # (N, B)
        local = self._local_data(positions, frames)  # (P, K, N, D)
        gram = phi.T @ phi + self.ridge * torch.eye(self.n_basis, dtype=torch.float64, device=phi.device)
        weights = torch.linalg.solve(gram, phi.T @ local)  # (P, K, B, D)
        weights = weights.transpose(-1, -2).reshape(*weights.shape[:2], -1)  # (P, K, D*B), dimension-major
        mean = weights.mean(1)
        diff = weights - mean.unsqueeze(1)
        cov = diff.transpose(-1, -2) @ diff / weights.shape[1]
        if self.reg_covar is not None:
            reg = local.new_full((local.shape[0],), float(self.reg_covar))
        else:
            scale = local.reshape(local.shape[0], -1, local.shape[-1]).var(dim=1, unbiased=False).mean(-1)
            reg = 1e-6 * torch.where(scale > 0, scale, 1.0)
        eye = torch.eye(cov.shape[-1], dtype=torch.float64, device=cov.device)
        self.weight_means_ = mean
        self.weight_covariances_ = cov + reg[:, None, None] * eye

    def _observation_matrix(self, t: torch.Tensor, free: torch.Tensor) -> torch.Tensor:
        """`(O, D * B)` rows ``phi(t_m)`` in block `d` for every observed (m, d)."""
        phi = self._basis(t)  # (M, B)
        d, b = self._dim, self.n_basis
        blocks = phi.new_zeros(t.shape[0], d, d * b)
        for i in range(d):
            blocks[:, i, i * b : (i + 1) * b] = phi
        return blocks[~free]

    def weight_distribution(
        self, frames: Any, via_t: Any = None, via_y: Any = None, via_noise: Any = 0.0
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The world-frame weight distribution for new frames, optionally through via-points.

        Args:
            frames: `P` frames in training order.
            via_t: `(M,)` via-point times (seconds), or ``None``.
            via_y: `(M, D)` via-point positions; NaN entries are free.
            via_noise: observation noise variance of the via-points, a float or `(M, D)`
                (0 = pass exactly).

        Returns:
            ``(mean (D * B,), covariance (D * B, D * B))``, dimension-major.
        """
        new_frames, _ = self._check_adapt(frames, [0.0])  # times unused; plain data makes no tensor before the fitted check
        means, covs = [], []
        eye_b = torch.eye(self.n_basis, dtype=torch.float64, device=self.weight_means_.device)
        ones_b = self.weight_means_.new_ones(self.n_basis)
        for j, frame in enumerate(new_frames):
            lift = torch.kron(frame.rotation, eye_b)
            means.append(lift @ self.weight_means_[j] + torch.kron(frame.origin, ones_b))
            covs.append(lift @ self.weight_covariances_[j] @ lift.T)
        mean, cov = gaussian_product(torch.stack(means), torch.stack(covs))
        if via_t is None and via_y is None:
            return mean, cov
        if via_t is None or via_y is None:
            raise ValueError("via_t and via_y must be given together")
        t_v = as_float_tensor(via_t, "via_t", dtype=torch.float64).reshape(-1)
        y_v = as_float_tensor(via_y, "via_y", dtype=torch.float64, allow_nan=True)
        if y_v.shape != (t_v.shape[0], self._dim):
            raise ValueError(f"via_y must have shape (M, D) = ({t_v.shape[0]}, {self._dim}), got {tuple(y_v.shape)}")
        noise = as_float_tensor(via_noise, "via_noise", dtype=torch.float64)
        if (noise < 0).any():
            raise ValueError("via_noise must be non-negative (a variance)")
        try:
            noise = torch.broadcast_to(noise, y_v.shape)
        except RuntimeError:
            raise ValueError(f"via_noise must broadcast to (M, D) = {tuple(y_v.shape)}, got {tuple(noise.shape)}") from None
        free = torch.isnan(y_v)
        if free.all():
            return mean, cov
        h = self._observation_matrix(t_v, free)
        return condition_weights(mean, cov, h, y_v[~free], torch.diag(noise[~free]))

    def adapt(self, frames: Any, t: Any, via_t: Any = None, via_y: Any = None, via_noise: Any = 0.0) -> torch.Tensor:
        """The mean trajectory `(T, D)` for new frames (optionally through via-points), see
        :meth:`weight_distribution` for the arguments."""
        new_frames, times = self._check_adapt(frames, t)
        mean, _ = self.weight_distribution(new_frames, via_t, via_y, via_noise)
        return self._basis(times) @ mean.reshape(self._dim, self.n_basis).T

    def _adapt(self, frames: list[Frame], t: torch.Tensor) -> torch.Tensor:
        return self.adapt(frames, t)
