"""GPMovementPrimitive: one exact GP per output dimension, learned from demonstrations.

Learning (METHOD.md section 2), in order:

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
import math
import warnings
from typing import Any, Sequence

import torch
from torch import nn

from torchpwlfd import model_files
from torchpwlfd._validation import as_float_tensor, check_num_threads, torch_threads
from torchpwlfd.data.demonstration import Demonstration
from torchpwlfd.kernels import CANDIDATES, KernelSelection, TimeKernel, initial_hyperparameters, parse_spec, select_kernel
from torchpwlfd.model_files import GP_DERIVED as _DERIVED, GP_PERSISTENT as _PERSISTENT, factorize as _factorize
from torchpwlfd.pathwise import AdaptedPrimitive, Adapter
from torchpwlfd.posterior import PosteriorState, learned_mean_speed
from torchpwlfd.viapoints import ViaPoints

logger = logging.getLogger(__name__)

__all__ = ["GPMovementPrimitive"]


def _as_demonstrations(demos: Any) -> list[Demonstration]:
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


class GPMovementPrimitive(nn.Module):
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
        demos = self._aligned(demos)
        t, y_mean, noise_of_mean, per_sample_noise = self._statistics(demos)
        t_all, y_all, r_all = self._with_fit_vias(t, y_mean, noise_of_mean, via_points, extrapolate)
        if not torch.isfinite(r_all).all() or (r_all <= 0).any():
            raise ValueError("the noise model produced non-finite or non-positive variances; check noise_floor")
        offset = y_mean.mean(0)
        scale = y_mean.std(0) if y_mean.shape[0] > 1 else torch.ones_like(offset)
        scale = torch.where(scale > 1e-12 * offset.abs().clamp_min(1), scale, torch.ones_like(scale))
        ys = ((y_all - offset) / scale).T.contiguous()  # (D, N) standardised
        rs = (r_all / scale.pow(2)).T.contiguous()
        spec, selection, kernel = self._learn_kernel(t_all, ys, rs)
        chol, alpha = _factorize(kernel, t_all, ys, rs)
        # commit: nothing above touched the model
        self.kernel_ = kernel
        self.selection_ = selection
        self.selection_summary_ = {
            "kernel": spec,
            "probabilities": dict(selection.probabilities) if selection else {spec: 1.0},
        }
        self.train_t, self.train_y, self.train_noise = t_all, ys, rs
        self.y_offset, self.y_scale = offset, scale
        self.chol, self.alpha = chol, alpha
        self.noise_, self.demo_t = per_sample_noise, t
        self.t_range_ = torch.stack([t[0], t[-1]])
        lo, hi = self.t_range_.tolist()
        self.mean_speed_ = learned_mean_speed(kernel, t_all, alpha, scale, (lo, hi))  # before the state: it holds it
        # the learned mean on the training inputs, the grid adapt() is most often asked for
        # (the demonstration's own clock): there it is free, K alpha = y - R alpha
        self._build_state(ys - rs * alpha)
        logger.info("fitted %s on %d points (D=%d)", spec, t_all.numel(), ys.shape[0])
        return self

    def _aligned(self, demos: Any) -> list[Demonstration]:
        """The demonstrations in the model's dtype, on one clock (DTW when ``align``)."""
        demos = [d.to(dtype=self.dtype) for d in _as_demonstrations(demos)]
        if len(demos) > 1:
            same_clock = all(d.t.shape == demos[0].t.shape and torch.equal(d.t, demos[0].t) for d in demos)
            if self.align:
                from torchpwlfd.data.align import align

                demos = align(demos)
            elif not same_clock:
                raise ValueError("demos have different time stamps; pass align=True or align them with tp.data.align")
        for i, d in enumerate(demos):
            if d.n_samples < 2:
                raise ValueError(f"demos[{i}] has {d.n_samples} sample(s); a primitive needs at least 2")
        return demos

    def _statistics(self, demos: list[Demonstration]):
        """Times `(N,)`, the inlier mean `(N, D)`, its noise ``R(t) / n_in`` and ``R(t)`` (METHOD 2)."""
        from torchpwlfd import noise as noise_model

        stats = noise_model.local_statistics(demos, k=self.envelope_k, method=self.envelope)
        floor = self.noise_floor
        if floor is not None:
            floor = as_float_tensor(floor, "noise_floor", dtype=self.dtype, device=demos[0].y.device)
            if (floor <= 0).any():
                raise ValueError("noise_floor must be positive")
        per_sample_noise = noise_model.heteroscedastic_noise(stats, floor)  # R(t) (N, D)
        n_in = stats.n_inliers.to(self.dtype).clamp_min(1)
        return demos[0].t, stats.mean, per_sample_noise / n_in, per_sample_noise

    def _with_fit_vias(self, t, y_mean, noise_of_mean, via_points, extrapolate):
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
        tv = via_points.t.to(device=device, dtype=self.dtype)
        if not extrapolate and ((tv < t_min) | (tv > t_max)).any():
            raise ValueError(
                f"via_points times must lie in the demonstrated range [{t_min:.6g}, {t_max:.6g}] s; pass extrapolate=True"
            )
        yv = via_points.y.to(device=device, dtype=self.dtype)
        free = torch.isnan(yv)
        scale = y_mean.var(0).clamp_min(torch.finfo(self.dtype).tiny)
        rv = (self.via_noise * scale).expand_as(yv).clone()
        if via_points.noise is not None:
            rv = rv + via_points.noise.to(device=device, dtype=self.dtype)
        rv = torch.where(free, torch.full_like(rv, 1e12) * scale, rv)
        yv = torch.where(free, y_mean.mean(0).expand_as(yv), yv)
        order = torch.argsort(torch.cat([t, tv]), stable=True)
        return torch.cat([t, tv])[order], torch.cat([y_mean, yv])[order], torch.cat([noise_of_mean, rv])[order]

    def _learn_kernel(self, t, ys, rs):
        """Kernel selection (``kernel="auto"``) or the given spec, then the marginal-likelihood
        refinement: ``(spec, selection or None, TimeKernel)``."""
        generator = torch.Generator(device="cpu").manual_seed(self.seed)  # ABC draws: reproducible on any device
        selection = None
        if self.kernel_spec == "auto":
            selection = select_kernel(t, ys, rs, candidates=self.candidates, generator=generator)
            spec, start = selection.chosen, selection.best_hyperparameters
        else:
            spec = self.kernel_spec
            start = initial_hyperparameters(t, ys, spec)
        return spec, selection, self._refine(spec, start, t, ys, rs)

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
        gp = _make_gpytorch_model(self.kernel_, self.train_t, self.train_y, self.train_noise)
        gp.eval()
        gp.likelihood.eval()
        return gp

    def save(self, path: Any) -> None:
        """Save the fitted model to ``path`` (a file name or a binary buffer) with ``torch.save``:
        tensors and plain data only (see :mod:`torchpwlfd.model_files`)."""
        self._check_fitted()
        model_files.write(self.state_dict(), path)

    @classmethod
    def load(cls, path: Any, map_location: Any = None) -> "GPMovementPrimitive":
        """Load a model saved by :meth:`save`; never unpickles code (``weights_only=True``).
        ``selection_`` is the saved one (None for files written before it was kept).

        Raises:
            ValueError: a file of another primitive (named, with the call that loads it), a
                newer format (the version that saved it is named), a damaged state.
        """
        return model_files.load_gp(cls, path, map_location)

    # --- state -----------------------------------------------------------------------------

    def get_extra_state(self) -> dict[str, Any]:
        return model_files.gp_extra_state(self)

    def set_extra_state(self, state: Any) -> None:
        pass  # applied in load_state_dict, which must see it before the buffers

    def load_state_dict(self, state_dict: dict[str, Any], strict: bool = True, assign: bool = False):
        """Load a state saved from a fitted :class:`GPMovementPrimitive` (checked before any change)."""
        model_files.load_gp_state(self, state_dict, strict)
        return torch.nn.modules.module._IncompatibleKeys([], [])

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

    def _refine(self, spec: str, start: dict[str, torch.Tensor], t: torch.Tensor, y: torch.Tensor,
                noise: torch.Tensor) -> TimeKernel:
        """Maximise the exact marginal likelihood of the GPyTorch model (:func:`_make_gpytorch_model`)
        from ``start`` with L-BFGS on a subsample; the objective and its gradient are GPyTorch's,
        computed in closed form by :mod:`torchpwlfd._mll` (tested equal to GPyTorch's)."""
        from torchpwlfd._mll import refine_hyperparameters

        family, linear = parse_spec(spec)
        n = t.shape[0]
        if n > self.max_hyperparameter_points:
            idx = torch.linspace(0, n - 1, self.max_hyperparameter_points, device=t.device).round().long().unique()
        else:
            idx = torch.arange(n, device=t.device)
        center = start.get("center", t.mean())
        kernel0 = TimeKernel(spec, start["outputscale"], start["lengthscale"], start.get("linear_variance"), center)
        if self.optimizer_iterations <= 0:
            return kernel0
        outputscale, lengthscale, linear_variance = refine_hyperparameters(
            family, linear, kernel0.outputscale, kernel0.lengthscale, kernel0.linear_variance if linear else None,
            t[idx], y[:, idx], noise[:, idx], kernel0.center, self.optimizer_iterations)
        # keep hyperparameters in a numerically sane range
        duration = float(t[-1] - t[0]) if n > 1 else 1.0
        dt_min = float((t[1:] - t[:-1]).min()) if n > 1 else 1.0
        lengthscale = lengthscale.clamp(min=max(dt_min, 1e-6 * duration), max=100 * duration)
        outputscale = outputscale.clamp(min=1e-6, max=1e6)
        return TimeKernel(spec, outputscale, lengthscale, linear_variance, center)


def _make_gpytorch_model(kernel: TimeKernel, t: torch.Tensor, y: torch.Tensor, noise: torch.Tensor):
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
