"""GPMovementPrimitive: one exact GP per output dimension, learned from demonstrations.

Learning (``docs/METHOD.md`` section 3), in order:

1. Several demonstrations are aligned by DTW onto one clock (:func:`torchpwlfd.data.align`); the
   envelope rejects outlier samples and gives per-time inlier mean ``mu_in(t)`` and spread
   ``sigma_in(t)`` (:mod:`torchpwlfd.noise`).
2. Training data are the per-time sufficient statistics: the inlier mean with noise variance
   ``R(t) / n_in(t)`` where ``R(t) = sigma_in(t)^2 + floor^2``. For equal-length aligned
   demonstrations this gives exactly the posterior of training on every sample with noise
   ``R(t)``, at ``1 / K`` of the cost. Initial via-points join the training set with noise
   ``via_noise`` (relative to the data variance, default 1e-10), so the mean passes through them.
3. Outputs are standardised per dimension; the kernel (``kernel="auto"``: ABC selection among
   :data:`torchpwlfd.kernels.CANDIDATES`) starts from the demonstration statistics and its
   hyperparameters are refined by maximising GPyTorch's exact marginal likelihood
   (``ExactGP``, ``batch_shape = [D]``, ``FixedNoiseGaussianLikelihood`` with ``R(t)/n_in``) with
   L-BFGS on at most ``max_hyperparameter_points`` evenly spaced training points.
4. One exact Cholesky solve on *all* training points with those hyperparameters gives the
   posterior used everywhere (prediction, adaptation). What is approximate: only the
   hyperparameters, when they are fitted on a subsample; the posterior is exact for them.
"""

from __future__ import annotations

import logging
from typing import Any, Sequence

import torch
from torch import nn

from torchpwlfd._validation import check_num_threads, torch_threads
from torchpwlfd.data.demonstration import Demonstration
from torchpwlfd.kernels import CANDIDATES, KernelSelection, TimeKernel
from torchpwlfd.pathwise import AdaptedPrimitive, Adapter
from torchpwlfd.posterior import PosteriorState, learned_mean_speed
from torchpwlfd.primitives import fitting, model_files
from torchpwlfd.primitives.model_files import GP_DERIVED as _DERIVED, GP_PERSISTENT as _PERSISTENT
from torchpwlfd.viapoints import ViaPoints

logger = logging.getLogger(__name__)

__all__ = ["GPMovementPrimitive"]


def _mean_speed(state: PosteriorState) -> torch.Tensor:
    """Mean speed of ``state``'s learned mean over its time range (data units per second):
    :func:`~torchpwlfd.posterior.learned_mean_speed` of its parts (the fit computes it before the
    state, which holds it)."""
    return learned_mean_speed(state.kernel, state.train_t, state.weights, state.scale, state.time_range)


class GPMovementPrimitive(model_files.GPModelFile, nn.Module):
    """A movement primitive: `D` independent exact GPs over time, learned from demonstrations.

    Args:
        kernel: ``"auto"`` (ABC kernel selection among ``candidates``) or a kernel spec such as
            ``"rbf"``, ``"matern52"``, ``"matern32"``, ``"rbf+linear"``.
        candidates: kernel specs compared when ``kernel="auto"``.
        noise_floor: noise standard deviation floor per dimension (data units), a float or `(D,)`;
            default :func:`torchpwlfd.noise.default_noise_floor` (relative to the data range).
        via_noise: variance of initial via-points relative to each dimension's data variance.
        envelope_k: width of the outlier envelope (``k`` robust standard deviations).
        envelope: ``"mad"`` (median +/- k MAD, robust) or ``"std"``.
        align: DTW-align several demonstrations first (``True``); ``False`` requires them to share
            their time stamps already.
        max_hyperparameter_points: training points used to fit the hyperparameters.
        optimizer_iterations: L-BFGS iterations for the marginal likelihood.
        seed: seed of the kernel selection's random draws (reproducible fits).
        dtype: numerics dtype, float64 by default.
        num_threads: torch intra-op threads while fitting (restored afterwards); ``None`` leaves
            torch's setting alone. Default 1: fitting is many small factorisations, and on a
            2-core machine two threads made ``fit`` 4-13x slower (measured by ``torchpwlfd bench``,
            section ``fit``). The setting is process-wide while ``fit`` runs.
    """

    def __init__(
        self,
        kernel: str = "auto",
        *,
        candidates: Sequence[str] = CANDIDATES,
        noise_floor: float | torch.Tensor | None = None,
        via_noise: float = 1e-10,
        envelope_k: float = 3.0,
        envelope: str = "mad",
        align: bool = True,
        max_hyperparameter_points: int = 100,
        optimizer_iterations: int = 20,
        seed: int = 0,
        dtype: torch.dtype = torch.float64,
        num_threads: int | None = 1,
    ):
        super().__init__()
        self.num_threads = check_num_threads(num_threads)
        fitting.check_options(kernel, candidates, via_noise, envelope_k, dtype, max_hyperparameter_points)
        self.kernel_spec = kernel
        self.candidates = tuple(candidates)
        self.noise_floor = noise_floor
        self.via_noise = float(via_noise)
        self.envelope_k = float(envelope_k)
        self.envelope = envelope
        self.align = align
        self.max_hyperparameter_points = int(max_hyperparameter_points)
        self.optimizer_iterations = int(optimizer_iterations)
        self.seed = int(seed)
        self.dtype = dtype
        self.kernel_: TimeKernel | None = None
        self.selection_: KernelSelection | None = None
        self.selection_summary_: dict[str, Any] = {}
        for name in _PERSISTENT + _DERIVED:
            self.register_buffer(name, torch.empty(0, dtype=dtype, device="cpu"), persistent=name in _PERSISTENT)
        self._reset_state()

    # --- public ---------------------------------------------------------------------------

    @property
    def is_fitted(self) -> bool:
        return self.kernel_ is not None

    @property
    def n_dims(self) -> int:
        self._check_fitted()
        return int(self.train_y.shape[0])

    @property
    def time_range(self) -> tuple[float, float]:
        """The demonstrated time range `(t_min, t_max)` in seconds."""
        return self.posterior_state().time_range

    def posterior_state(self) -> PosteriorState:
        """The fitted posterior as adaptation reads it (:class:`~torchpwlfd.posterior.PosteriorState`):
        kernel, training data, weights, factor, standardisation, time range, the learned mean, and
        every cache. Built once per fitted state; a buffer replaced behind the model's back (``fit``,
        ``load_state_dict``, ``.to()``, or by hand) gives a new one."""
        state = self.__dict__.get("_state")
        b = self._buffers
        if state is not None and state.key[0] is b["alpha"] and state.key[1] is b["train_t"] \
                and state.key[2] is b["y_scale"] and state.key[3] is self._modules.get("kernel_"):
            return state
        self._check_fitted()
        return self._build_state(None)

    def _build_state(self, train_mean: torch.Tensor | None) -> PosteriorState:
        b, kernel = self._buffers, self.kernel_
        kb = kernel._buffers
        # the state holds what its key names, so the ids cannot be reused while it lives
        key = (b["alpha"], b["train_t"], b["y_scale"], kernel, b["y_offset"], b["chol"], kb["outputscale"],
               kb["lengthscale"], kb["linear_variance"], kb["center"])
        lo, hi = self.t_range_.tolist()
        state = PosteriorState(kernel, self.train_t, self.train_y, self.train_noise, self.alpha, self.chol,
                               self.y_offset, self.y_scale, self.mean_speed_, (lo, hi), key=key, train_mean=train_mean)
        self.__dict__["_state"] = state
        return state

    def _reset_state(self) -> None:
        """Drop the posterior state and with it every cache (the one place they are cleared)."""
        self.__dict__["_state"] = None

    def fit(self, demos: Demonstration | Sequence[Demonstration], via_points: ViaPoints | None = None,
            extrapolate: bool = False) -> "GPMovementPrimitive":
        """Learn the primitive. Returns ``self``.

        Args:
            demos: one or several :class:`Demonstration` of equal `D`.
            via_points: initial via-points passed exactly (values only, `(M,)` times, `(M, D)`
                values, NaN = free); they must lie in the demonstrated time range unless
                ``extrapolate=True``.

        Raises:
            ValueError / TypeError: bad demonstrations or via-points (named in the message). The
                model is left as it was before the call.
        """
        with torch_threads(self.num_threads):
            return self._fit(demos, via_points, extrapolate)

    def _fit(self, demos, via_points, extrapolate) -> "GPMovementPrimitive":
        fit = fitting.fit_posterior(self, demos, via_points, extrapolate)
        t, t_all, ys, rs, alpha = fit.t, fit.t_all, fit.ys, fit.rs, fit.alpha
        spec, selection, kernel = fit.spec, fit.selection, fit.kernel
        # commit: nothing above touched the model
        self.kernel_ = kernel
        self.selection_ = selection
        self.selection_summary_ = {
            "kernel": spec,
            "probabilities": dict(selection.probabilities) if selection else {spec: 1.0},
        }
        self.train_t, self.train_y, self.train_noise = t_all, ys, rs
        self.y_offset, self.y_scale = fit.offset, fit.scale
        self.chol, self.alpha = fit.chol, alpha
        self.noise_, self.demo_t = fit.per_sample_noise, t
        self.t_range_ = torch.stack([t[0], t[-1]])
        lo, hi = self.t_range_.tolist()
        self.mean_speed_ = learned_mean_speed(kernel, t_all, alpha, fit.scale, (lo, hi))  # before the state: it holds it
        # the learned mean on the training inputs, the grid adapt() is most often asked for
        # (the demonstration's own clock): there it is free, K alpha = y - R alpha
        self._build_state(ys - rs * alpha)
        logger.info("fitted %s on %d points (D=%d)", spec, t_all.numel(), ys.shape[0])
        return self

    def predict(self, t: Any, *, extrapolate: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        """Posterior mean and variance of each output dimension.

        Args:
            t: `(T,)` times in seconds.
            extrapolate: allow times outside the demonstrated range without a warning (there the
                primitive drifts back to its prior).

        Returns:
            mean `(T, D)` and variance `(T, D)` in data units, dtype/device of ``t``.

        Raises:
            ValueError: before ``fit``, or ``t`` not a finite 1-D tensor.
        """
        state = self.posterior_state()
        t_in = state.as_times(t, "t", extrapolate=extrapolate)
        ts = t_in.to(state.dtype)
        mean = state.to_data(state.mean(ts, 0))
        kxt = state.kernel(state.train_t, ts)  # (D, N, T)
        v = torch.linalg.solve_triangular(state.factor, kxt, upper=False)
        var = (state.kernel.diag(ts) - v.pow(2).sum(-2)).clamp_min(0).T * state.scale.pow(2)
        return mean.to(t_in.dtype), var.to(t_in.dtype)

    def predict_derivative(self, t: Any, order: int = 1, *, extrapolate: bool = False) -> torch.Tensor:
        """Time derivative of the posterior mean, `(T, D)` (units of y per second^order)."""
        state = self.posterior_state()
        if isinstance(order, bool) or order not in (0, 1, 2):
            raise ValueError(f"order must be 0, 1 or 2, got {order}")
        t_in = state.as_times(t, "t", extrapolate=extrapolate)
        return state.to_data(state.mean(t_in.to(state.dtype), order), order).to(t_in.dtype)

    def adapt(self, via_points: ViaPoints, n_samples: int | None = None, generator: torch.Generator | None = None,
              kernel: Any = "learned", *, extrapolate: bool = False, speed_factor: float = 2.0,
              jitter: float | None = None, n_features: int = 1024, obstacles: Any = None,
              clearance: float | None = None, **obstacle_options: Any) -> AdaptedPrimitive:
        """Zero-shot adaptation to new via-points by pathwise (Matheron) conditioning.

        ``h_post(t) = h_prior(t) + k_c(t, t_o) [k_c(t_o, t_o) + Sigma]^-1 (y_o - h_prior(t_o))``
        per output dimension (see :mod:`torchpwlfd.pathwise`). This model is not changed, and
        several threads may adapt it at once.

        Args:
            via_points: :class:`ViaPoints`: times `(M,)` or `(*B, M)`, values `(*B, M, D)` (NaN:
                free), optional directions / velocities `(*B, M, D)`, noise variances.
            n_samples: ``S``: correct ``S`` posterior sample paths of the learned GP instead of its
                mean; the result then returns `(S, *B, T, D)`.
            generator: a ``torch.Generator`` for the sample paths (reproducible draws).
            kernel: the correction kernel ``k_c``: ``"learned"`` (the fitted kernel, the paper's
                choice: the correction spreads as far as the demonstrations correlate),
                ``"posterior"`` (the GP's posterior kernel given the demonstrations: with sample
                paths this is Matheron's rule and the corrected paths are exact posterior samples
                given demonstrations and via-points; it corrects little where the demonstrations
                are confident), or any ``gpytorch.kernels.Kernel`` on raw times (RBF / Matern
                kernels get closed-form derivatives, others autograd).
            extrapolate: allow via times (and later evaluation times) outside the demonstrated
                time range; otherwise they raise (via times) or warn (evaluation).
            speed_factor: the speed of a direction via-point, as a multiple of the learned mean
                speed (``ViaPoints(speed=...)`` overrides it).
            jitter: relative diagonal jitter of the via-point Gram matrix; by default none, and a
                factorisation that fails gets adaptive jitter.
            n_features: random features per sample path (with ``n_samples``).
            obstacles: :mod:`torchpwlfd.obstacles` shapes (2-D or 3-D) to keep ``clearance`` from
                along the whole trajectory while every via-point stays exact (see
                :func:`torchpwlfd.obstacles.adapt`, which takes ``obstacle_options`` such as
                ``t=``, ``on_failure="flag"``, ``max_iterations=``); the mean path only.
            clearance: the distance to keep (data units), required with ``obstacles``.

        Returns:
            an :class:`~torchpwlfd.pathwise.AdaptedPrimitive`: ``adapted(t)`` `(*B, T, D)`, also
            ``derivative(t, order)``, ``variance(t)``, ``condition_number()``; with obstacles an
            :class:`~torchpwlfd.obstacles.ObstacleAdaptedPrimitive` (``.report``).

        Raises:
            ValueError / TypeError: bad via-points or options, named in the message.

        Example::

            vias = tp.ViaPoints(t=torch.tensor([0.0, 2.0]), y=torch.tensor([[0.0, 0.0], [10.0, 5.0]]))
            traj = model.adapt(vias)(torch.linspace(0, 2, 100))      # (100, 2)
        """
        if obstacles is None:
            if clearance is not None or obstacle_options:
                raise ValueError(f"clearance and {sorted(obstacle_options) or 'obstacle options'} need obstacles=")
            return AdaptedPrimitive(self, via_points, n_samples=n_samples, generator=generator, kernel=kernel,
                                    extrapolate=extrapolate, speed_factor=speed_factor, jitter=jitter,
                                    n_features=n_features)
        if clearance is None:
            raise ValueError("obstacles need clearance= (the distance to keep, in data units)")
        if n_samples is not None:
            raise ValueError("n_samples: obstacle-aware adaptation corrects the mean path only")
        from torchpwlfd.obstacles import adapt as adapt_around

        base = AdaptedPrimitive(self, via_points, kernel=kernel, extrapolate=extrapolate, speed_factor=speed_factor,
                                jitter=jitter)
        return adapt_around(self, via_points, obstacles, clearance, base=base, **obstacle_options)

    def adapter(self, t_via: Any, t: Any, *, direction: bool = False, kernel: Any = "learned",
                speed_factor: float = 2.0, jitter: float | None = None, extrapolate: bool = False,
                n_samples: int | None = None, generator: torch.Generator | None = None,
                n_features: int = 1024) -> Adapter:
        """A real-time :class:`~torchpwlfd.pathwise.Adapter` for fixed via times on a fixed grid.

        Everything but the via values is computed here, so each ``adapter.update(y)`` is one small
        product (about 0.05 ms for 3 via-points on 1000 points).

        Args:
            t_via: `(M,)` the via-point times.
            t: `(T,)` the grid the trajectory is wanted on.
            direction: also constrain a direction of travel at every via-point; ``update`` then
                takes ``direction=`` `(*B, M, D)`.
            kernel, speed_factor, jitter, extrapolate, n_samples, generator, n_features: as in
                :meth:`adapt`; with ``n_samples`` the paths are drawn once here and every update
                moves the same paths.

        Example::

            adapter = model.adapter(torch.tensor([0.0, 2.0]), torch.linspace(0, 2, 100))
            traj = adapter.update(torch.tensor([[0.0, 0.0], [10.0, 5.0]]))   # (100, 2)
        """
        return Adapter(self, t_via, t, direction=direction, kernel=kernel, speed_factor=speed_factor, jitter=jitter,
                       extrapolate=extrapolate, n_samples=n_samples, generator=generator, n_features=n_features)

    def gpytorch_model(self):
        """The fitted GP as a GPyTorch ``ExactGP`` on all training points (eval mode): for users
        who want GPyTorch's own predictive distributions; the library uses the same numbers."""
        self._check_fitted()
        gp = fitting.make_gpytorch_model(self.kernel_, self.train_t, self.train_y, self.train_noise)
        gp.eval()
        gp.likelihood.eval()
        return gp

    # --- state (save, load and the state_dict hooks: model_files.GPModelFile) ---------------

    def _apply(self, fn, recurse=True):
        self._reset_state()  # .to(float32) rounds the range and every cached factor: rebuilt on use
        result = super()._apply(fn, recurse)
        if self.train_t.numel():
            self.dtype = self.train_t.dtype
        return result

    # --- internals -------------------------------------------------------------------------

    def _check_fitted(self) -> None:
        if self.kernel_ is None:
            raise ValueError("this GPMovementPrimitive is not fitted yet: call fit(demos) first")
