"""Full-pose primitives: position and orientation, corrected on the rotation manifold.

Orientation (quaternions **xyzw**, see :mod:`torchpwlfd.orientation`) is learned in the tangent
space of a reference orientation ``q_ref`` (the chordal mean of the demonstrations):
``r(t) = log(q_ref^-1 q(t))`` are three more GP outputs beside the three positions. To adapt, the
residual rotations at the via times ``e_m = log(q_prior(t_m)^-1 q_m)`` are corrected pathwise
with zero prior, and composed back:

    q_post(t) = q_prior(t) exp(delta(t)),   delta(t) = k_c(t, t_o) [k_c(t_o, t_o) + Sigma]^-1 e

so every output is a unit quaternion, via orientations are met exactly (``delta(t_m) = e_m``),
and the result is sign-continuous. ``orientation="quaternion"`` is the paper's variant instead:
the four quaternion components are GP outputs, corrected like positions and renormalised; its
unit-norm violation before renormalisation is reported by
:meth:`AdaptedPosePrimitive.norm_violation`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import torch
from torch import nn

from torchpwlfd._threads import elements, latency_path
from torchpwlfd._validation import as_float_tensor, warn_at_caller
from torchpwlfd.data.demonstration import Demonstration, PoseDemonstration
from torchpwlfd.orientation import (
    compose_rotation_vector,
    make_sign_continuous,
    relative_rotation_vector,
)
from torchpwlfd.pathwise import AdaptedPrimitive
from torchpwlfd.primitives import model_files
from torchpwlfd.primitives.position import GPMovementPrimitive
from torchpwlfd.viapoints import ViaPoints

__all__ = ["PoseViaPoints", "PoseMovementPrimitive", "AdaptedPosePrimitive", "chordal_mean"]


def chordal_mean(q: torch.Tensor) -> torch.Tensor:
    """The chordal L2 mean rotation of unit quaternions `(N, 4)` xyzw (sign-blind): `(4,)`.

    The eigenvector of ``sum q q^T`` with the largest eigenvalue (Markley et al., 2007).
    """
    _, vectors = torch.linalg.eigh(q.T @ q)
    mean = vectors[:, -1]
    return mean if mean[3] >= 0 else -mean


def _checked_fields(position: Any, quaternion: Any, direction: Any) -> tuple[dict[str, torch.Tensor | None], torch.Tensor]:
    """The given fields as tensors of the first one's dtype and device, shapes checked, and that
    first tensor (the reference for the rest)."""
    tensors = {}
    ref = None
    for name, value, last in (("position", position, 3), ("quaternion", quaternion, 4), ("direction", direction, 3)):
        if value is None:
            tensors[name] = None
            continue
        kw = {} if ref is None else dict(dtype=ref.dtype, device=ref.device)
        x = as_float_tensor(value, name, allow_nan=True, **kw)
        if x.dim() < 2 or x.shape[-1] != last:
            raise ValueError(f"{name} must have shape (*B, M, {last}), got {tuple(x.shape)}")
        if ref is not None and x.shape[:-1] != ref.shape[:-1]:
            raise ValueError(
                f"{name} has batch/points {tuple(x.shape[:-1])} but the other fields have {tuple(ref.shape[:-1])}"
            )
        ref = x if ref is None else ref
        tensors[name] = x.detach().clone()
    return tensors, ref


def _unit_quaternions(q: torch.Tensor) -> torch.Tensor:
    """``q`` `(*B, M, 4)` checked (rows all finite or all NaN, unit norm to 1e-3) and normalised."""
    nan_rows = torch.isnan(q).all(-1)
    if (torch.isnan(q).any(-1) & ~nan_rows).any():
        raise ValueError("quaternion rows must be all finite or all NaN (free orientation)")
    norm = q.norm(dim=-1)
    bad = ((norm - 1).abs() > 1e-3) & ~nan_rows
    if bad.any():
        index = tuple(int(i) for i in torch.nonzero(bad)[0])
        raise ValueError(f"quaternion must hold unit quaternions (xyzw); entry {index} has norm {float(norm[index]):.6g}")
    return q / torch.where(nan_rows, torch.ones_like(norm), norm).unsqueeze(-1)


def _check_direction(direction: torch.Tensor) -> None:
    """Rows all finite (non-zero) or all NaN."""
    free = torch.isnan(direction).all(-1)
    if (torch.isnan(direction).any(-1) & ~free).any():
        raise ValueError("direction rows must be all finite or all NaN (no constraint); got a partly NaN row")
    if ((direction.norm(dim=-1) <= torch.finfo(direction.dtype).eps) & ~free).any():
        raise ValueError("direction has a zero-length row; give a non-zero direction or NaN for none")


def _check_speed_and_noise(ref: torch.Tensor, speed: Any, position_noise: Any, orientation_noise: Any) -> None:
    """``speed`` positive, the noises non-negative, each broadcasting to its field's shape."""
    for name, value, shape in (("speed", speed, ref.shape[:-1]), ("position_noise", position_noise, (*ref.shape[:-1], 3)),
                               ("orientation_noise", orientation_noise, ref.shape[:-1])):
        if value is None:
            continue
        value = as_float_tensor(value, name, dtype=ref.dtype, device=ref.device)
        if (value < 0).any() or (name == "speed" and (value == 0).any()):
            raise ValueError(f"{name} must be {'positive' if name == 'speed' else 'non-negative (a variance)'}")
        try:
            torch.broadcast_to(value, shape)
        except RuntimeError:
            raise ValueError(f"{name} must broadcast to {tuple(shape)}, got shape {tuple(value.shape)}") from None


@dataclass(frozen=True, eq=False)
class PoseViaPoints:
    """`B` sets of `M` via-poses.

    Args:
        t: `(M,)` or `(*B, M)` times (seconds).
        position: `(*B, M, 3)` metres; NaN = that coordinate is free.
        quaternion: `(*B, M, 4)` unit xyzw; an all-NaN row = orientation free at that via-point.
        direction: `(*B, M, 3)` direction of travel of the position (NaN rows: none).
        speed: speed along ``direction`` (m/s), float or `(*B, M)`; default ``speed_factor`` times
            the primitive's mean speed.
        position_noise: variance (m^2), float or `(*B, M, 3)`; default 0 (exact).
        orientation_noise: variance (rad^2) of each rotation-vector component, float or `(*B, M)`.

    Raises:
        ValueError: non-unit or zero quaternions, partly NaN quaternion rows, shapes that disagree,
            Inf anywhere, nothing given.
    """

    t: torch.Tensor
    position: torch.Tensor | None = None
    quaternion: torch.Tensor | None = None
    direction: torch.Tensor | None = None
    speed: Any = None
    position_noise: Any = None
    orientation_noise: Any = None

    def __init__(self, t: Any, position: Any = None, quaternion: Any = None, direction: Any = None,
                 speed: Any = None, position_noise: Any = None, orientation_noise: Any = None):
        if position is None and quaternion is None and direction is None:
            raise ValueError("PoseViaPoints needs a position, a quaternion or a direction")
        tensors, ref = _checked_fields(position, quaternion, direction)
        if tensors["quaternion"] is not None:
            tensors["quaternion"] = _unit_quaternions(tensors["quaternion"])
        direction = tensors["direction"]
        if direction is not None:
            _check_direction(direction)
        if speed is not None and direction is None:
            raise ValueError("speed is given but no direction is")
        _check_speed_and_noise(ref, speed, position_noise, orientation_noise)
        t = as_float_tensor(t, "t", dtype=ref.dtype, device=ref.device)
        if t.dim() == 0:
            t = t.reshape(1)
        if t.shape[-1] != ref.shape[-2]:
            raise ValueError(f"t has {t.shape[-1]} times but the via-poses have M = {ref.shape[-2]}")
        object.__setattr__(self, "t", t.detach().clone())
        object.__setattr__(self, "position", tensors["position"])
        object.__setattr__(self, "quaternion", tensors["quaternion"])
        object.__setattr__(self, "direction", tensors["direction"])
        object.__setattr__(self, "speed", speed)
        object.__setattr__(self, "position_noise", position_noise)
        object.__setattr__(self, "orientation_noise", orientation_noise)

    @property
    def batch_shape(self) -> torch.Size:
        ref = next(x for x in (self.position, self.quaternion, self.direction) if x is not None)
        return ref.shape[:-2]

    @property
    def n_points(self) -> int:
        ref = next(x for x in (self.position, self.quaternion, self.direction) if x is not None)
        return int(ref.shape[-2])

    @property
    def dtype(self) -> torch.dtype:
        ref = next(x for x in (self.position, self.quaternion, self.direction) if x is not None)
        return ref.dtype

    def __repr__(self) -> str:
        given = [n for n in ("position", "quaternion", "direction") if getattr(self, n) is not None]
        return f"PoseViaPoints(B={tuple(self.batch_shape)}, M={self.n_points}, {', '.join(given)})"


def _as_pose_demonstrations(demos: Any) -> list[PoseDemonstration]:
    if isinstance(demos, PoseDemonstration):
        return [demos]
    if not isinstance(demos, (list, tuple)) or len(demos) == 0:
        raise ValueError("demos must be a PoseDemonstration or a non-empty list of them")
    for i, d in enumerate(demos):
        if not isinstance(d, PoseDemonstration):
            raise TypeError(f"demos[{i}] must be a PoseDemonstration, got {type(d).__name__}")
    return list(demos)


class PoseMovementPrimitive(nn.Module):
    """A movement primitive over end-effector poses (position + unit quaternion, xyzw).

    Args:
        orientation: ``"tangent"`` (rotation vectors about a reference, corrected on the manifold;
            default) or ``"quaternion"`` (the paper's four components, renormalised).
        **gp_options: passed to :class:`GPMovementPrimitive` (``kernel``, ``noise_floor``, ...).
    """

    def __init__(self, orientation: str = "tangent", **gp_options: Any):
        super().__init__()
        if orientation not in ("tangent", "quaternion"):
            raise ValueError(f"orientation must be 'tangent' or 'quaternion', got {orientation!r}")
        self.orientation = orientation
        self.gp = GPMovementPrimitive(**gp_options)
        self.register_buffer("q_ref", torch.empty(0, dtype=self.gp.dtype, device="cpu"))
        self.register_buffer("position_speed_", torch.empty(0, dtype=self.gp.dtype, device="cpu"))

    @property
    def is_fitted(self) -> bool:
        return self.gp.is_fitted

    @property
    def position_extent_(self) -> float:
        """Diagonal of the learned positions' bounding box (metres), the scale implausibility is
        judged by; read once per fitted GP."""
        gp = self.gp
        cached = self.__dict__.get("_extent")
        if cached is None or cached[0] is not gp.posterior_state():
            state = gp.posterior_state()
            pos = state.train_y[:3] * state.scale[:3, None] + state.offset[:3, None]
            extent = float((pos.amax(-1) - pos.amin(-1)).norm().clamp_min(1e-9))
            cached = self.__dict__["_extent"] = (state, extent)
        return cached[1]

    @property
    def time_range(self) -> tuple[float, float]:
        """The demonstrated time range `(t_min, t_max)` in seconds."""
        self._check_fitted()
        return self.gp.time_range

    def _check_fitted(self) -> None:
        if not self.gp.is_fitted:
            raise ValueError("this PoseMovementPrimitive is not fitted yet: call fit(demos) first")

    def _encode(self, quaternion: torch.Tensor) -> torch.Tensor:
        """Unit quaternions `(..., 4)` -> the GP's orientation outputs."""
        if self.orientation == "tangent":
            return relative_rotation_vector(self.q_ref.expand_as(quaternion), quaternion)
        sign = torch.where((quaternion * self.q_ref).sum(-1, keepdim=True) < 0, -1.0, 1.0).to(quaternion.dtype)
        return quaternion * sign

    def _decode(self, values: torch.Tensor) -> torch.Tensor:
        if self.orientation == "tangent":
            return compose_rotation_vector(self.q_ref.expand(*values.shape[:-1], 4), values)
        return values / values.norm(dim=-1, keepdim=True)

    def fit(self, demos: PoseDemonstration | Sequence[PoseDemonstration], via_points: PoseViaPoints | None = None,
            extrapolate: bool = False) -> "PoseMovementPrimitive":
        """Learn position and orientation; ``via_points`` (one set, `(M,)` times) are passed exactly."""
        demos = [d.to(dtype=self.gp.dtype) for d in _as_pose_demonstrations(demos)]
        q_all = torch.cat([d.quaternion for d in demos])
        previous = self.q_ref
        self.q_ref = chordal_mean(q_all)
        try:
            converted = [Demonstration(d.t, torch.cat([d.position, self._encode(d.quaternion)], -1)) for d in demos]
            vias = None
            if via_points is not None:
                vias = self._to_fit_vias(via_points)
            self.gp.fit(converted, via_points=vias, extrapolate=extrapolate)
        except Exception:
            self.q_ref = previous
            raise
        grid = torch.linspace(*self.gp.time_range, 512, dtype=self.gp.dtype, device=self.q_ref.device)
        self.position_speed_ = self.gp.predict_derivative(grid, 1)[:, :3].norm(dim=-1).mean()
        return self

    def _to_fit_vias(self, vias: PoseViaPoints) -> ViaPoints:
        if not isinstance(vias, PoseViaPoints):
            raise TypeError(f"via_points must be PoseViaPoints, got {type(vias).__name__}")
        if len(vias.batch_shape):
            raise ValueError("via_points in fit must be one set (M,)")
        if vias.direction is not None:
            raise ValueError("via_points in fit give poses only; directions belong in adapt()")
        m = vias.n_points
        kw = dict(dtype=self.gp.dtype, device=vias.t.device)
        nan3 = torch.full((m, 3), float("nan"), **kw)
        pos = nan3 if vias.position is None else vias.position.to(self.gp.dtype)
        if vias.quaternion is None:
            rot = torch.full((m, 3 if self.orientation == "tangent" else 4), float("nan"), **kw)
        else:
            q = vias.quaternion.to(self.gp.dtype)
            free = torch.isnan(q).all(-1, keepdim=True)
            rot = self._encode(torch.nan_to_num(q, nan=0.0) + free * q.new_tensor([0.0, 0, 0, 1]))
            rot = torch.where(free, torch.full_like(rot, float("nan")), rot)
        return ViaPoints(t=vias.t, y=torch.cat([pos, rot], -1))

    def predict(self, t: Any) -> tuple[torch.Tensor, torch.Tensor]:
        """Learned mean pose: position `(T, 3)` and unit quaternion `(T, 4)` xyzw."""
        self._check_fitted()
        t_in = as_float_tensor(t, "t")
        mean, _ = self.gp.predict(t_in.to(self.gp.dtype))
        return mean[:, :3].to(t_in.dtype), self._decode(mean[:, 3:]).to(t_in.dtype)

    def predict_variance(self, t: Any) -> tuple[torch.Tensor, torch.Tensor]:
        """Posterior variance of the position `(T, 3)` and of the orientation outputs `(T, 3 or 4)`."""
        self._check_fitted()
        _, var = self.gp.predict(t)
        return var[:, :3], var[:, 3:]

    def adapt(self, via_points: PoseViaPoints, n_samples: int | None = None, generator: torch.Generator | None = None,
              kernel: Any = "learned", *, extrapolate: bool = False, speed_factor: float = 2.0,
              jitter: float | None = None, obstacles: Any = None, clearance: float | None = None,
              **obstacle_options: Any) -> "AdaptedPosePrimitive":
        """Adapt to new via-poses by pathwise conditioning in the tangent space; returns a new module.

        Args:
            via_points: :class:`PoseViaPoints`: times `(M,)` or `(*B, M)`, positions `(*B, M, 3)`
                (m), unit quaternions `(*B, M, 4)` xyzw (NaN rows or None: free), directions.
            n_samples, generator, kernel, extrapolate, speed_factor, jitter: as in
                :meth:`GPMovementPrimitive.adapt` (sample paths of position and orientation).
            obstacles, clearance: 3-D :mod:`torchpwlfd.obstacles` shapes the tool point keeps
                ``clearance`` (m) from along the whole trajectory, via-poses exact
                (:func:`torchpwlfd.obstacles.adapt_pose`, which takes ``obstacle_options``).

        Returns:
            ``adapted(t)`` -> position `(*B, T, 3)`, quaternion `(*B, T, 4)` (`(S, *B, ...)` with
            sample paths). Via-poses implausibly far from the learned motion warn.

        Example::

            pos, quat = pose_model.adapt(tp.PoseViaPoints(t=t_v, position=p_v, quaternion=q_v))(t)
        """
        self._check_fitted()
        if obstacles is None and (clearance is not None or obstacle_options):
            raise ValueError(f"clearance and {sorted(obstacle_options) or 'obstacle options'} need obstacles=")
        adapted = AdaptedPosePrimitive(self, via_points, n_samples=n_samples, generator=generator, kernel=kernel,
                                       extrapolate=extrapolate, speed_factor=speed_factor, jitter=jitter)
        if obstacles is None:
            return adapted
        if clearance is None:
            raise ValueError("obstacles need clearance= (the distance to keep, in metres)")
        if n_samples is not None:
            raise ValueError("n_samples: obstacle-aware adaptation corrects the mean path only")
        from torchpwlfd.obstacles import adapt_pose

        return adapt_pose(self, via_points, obstacles, clearance, base=adapted, **obstacle_options)

    def save(self, path: Any) -> None:
        """Save the fitted pose model to ``path`` (a file name or a binary buffer) with
        ``torch.save``: tensors and plain data only (the GP's training data, noise and
        hyperparameters; its factor is recomputed on :meth:`load`; see :mod:`torchpwlfd.primitives.model_files`)."""
        self._check_fitted()
        model_files.write(self.state_dict(), path)

    @classmethod
    def load(cls, path: Any, map_location: Any = None) -> "PoseMovementPrimitive":
        """Load a model saved by :meth:`save` (``weights_only=True``: no code is unpickled).

        Raises:
            ValueError: a file of another primitive (named, with the call that loads it), a damaged state.
        """
        return model_files.load_pose(cls, path, map_location)

    def get_extra_state(self) -> dict[str, Any]:
        return {"class": "PoseMovementPrimitive", "orientation": self.orientation}

    def set_extra_state(self, state: Any) -> None:
        if not isinstance(state, dict) or state.get("class") != "PoseMovementPrimitive":
            raise ValueError("state_dict is not from a PoseMovementPrimitive")
        self.orientation = state["orientation"]

    def load_state_dict(self, state_dict: dict[str, Any], strict: bool = True, assign: bool = False):
        """Load a state saved from a fitted :class:`PoseMovementPrimitive` (checked before any change)."""
        model_files.load_pose_state(self, state_dict)
        return torch.nn.modules.module._IncompatibleKeys([], [])


# via-poses further than this from the learned positions (in units of the demonstrated extent)
# or whose every orientation is further than this from the learned one look like a mistake
_IMPLAUSIBLE_DISTANCE = 100.0
_IMPLAUSIBLE_ANGLE = math.radians(150.0)


def _angle(q_prior: torch.Tensor, q_target: torch.Tensor, q_free: torch.Tensor) -> torch.Tensor:
    """Rotation angle `(*B, M)` between prior and target orientations (NaN where free)."""
    dot = (q_prior * q_target).sum(-1).abs().clamp(max=1.0)
    return torch.where(q_free.squeeze(-1), torch.nan, 2 * torch.acos(dot))


def _warn_if_implausible(pose_model: "PoseMovementPrimitive", position_residual: torch.Tensor,
                         angle: torch.Tensor | None) -> None:
    """Warn (once per call, at the user's line) where via-poses look like a unit or convention
    mistake: positions ``> 100x`` the demonstrated extent from the learned motion (millimetres for
    a model in metres), or every orientation ``> 150 deg`` from the learned one (a wxyz quaternion
    given as xyzw). One host transfer."""
    gp = pose_model.gp
    extent = pose_model.position_extent_
    distance = (position_residual * gp.y_scale[:3, None]).nan_to_num().norm(dim=-2)  # (*B, M) metres
    checks = [distance.amax()]
    if angle is not None:
        checks.append(angle.nan_to_num(-1.0).amin() if bool(torch.isfinite(angle).any()) else angle.new_tensor(-1.0))
    worst = torch.stack(checks).tolist()
    if worst[0] > _IMPLAUSIBLE_DISTANCE * extent:
        warn_at_caller(
            f"a via-pose lies {worst[0]:.3g} m from the learned motion, {worst[0] / extent:.0f}x the demonstrated "
            f"extent ({extent:.3g} m): are the via-point positions in the model's units (metres, not millimetres)?")
    if len(worst) > 1 and worst[1] > _IMPLAUSIBLE_ANGLE:
        warn_at_caller(
            f"every via orientation is more than {math.degrees(worst[1]):.0f} deg from the learned one: are the "
            "quaternions in xyzw order (a wxyz quaternion given as xyzw turns them this far)?")


def _via_values(via_points: PoseViaPoints, n_rot: int, kw: dict):
    """The GP's value targets `(*B, M, 3 + n_rot)` (orientation rows zero, filled in by the
    residual; NaN where free), the via quaternions (or None) and where they are free `(*B, M, 1)`."""
    dt, batch, m = kw["dtype"], via_points.batch_shape, via_points.n_points
    pos = via_points.position.to(dt) if via_points.position is not None else torch.full((*batch, m, 3), float("nan"), **kw)
    q = via_points.quaternion.to(dt) if via_points.quaternion is not None else None
    q_free = torch.isnan(q).all(-1, keepdim=True) if q is not None else torch.ones((*batch, m, 1), dtype=torch.bool, device=kw["device"])
    rot = torch.where(q_free, torch.full((*batch, m, n_rot), float("nan"), **kw), torch.zeros((*batch, m, n_rot), **kw))
    return torch.cat([pos, rot], -1), q, q_free


def _via_velocity(pose_model: "PoseMovementPrimitive", via_points: PoseViaPoints, speed_factor: float, n_rot: int,
                  kw: dict) -> torch.Tensor | None:
    """Velocity targets `(*B, M, 3 + n_rot)` from the directions (None without): ``speed`` or
    ``speed_factor`` times the learned position speed along each; NaN elsewhere."""
    dt, batch, m = kw["dtype"], via_points.batch_shape, via_points.n_points
    velocity = None
    if via_points.direction is not None:
        direction = via_points.direction.to(dt)
        rows = ~torch.isnan(direction).all(-1, keepdim=True)
        if (direction.norm(dim=-1) <= 0).any():
            raise ValueError("direction has a zero-length row")
        speed = speed_factor * pose_model.position_speed_ if via_points.speed is None else \
            as_float_tensor(via_points.speed, "speed", dtype=dt, device=kw["device"]).expand(*batch, m).unsqueeze(-1)
        v = direction / direction.norm(dim=-1, keepdim=True) * speed
        velocity = torch.cat([torch.where(rows, v, torch.full_like(v, float("nan"))),
                              torch.full((*batch, m, n_rot), float("nan"), **kw)], -1)
    return velocity


def _via_noise(via_points: PoseViaPoints, n_rot: int, kw: dict) -> torch.Tensor | None:
    """Noise variances `(*B, M, 3 + n_rot)` of the value targets (None: all exact)."""
    dt, batch, m = kw["dtype"], via_points.batch_shape, via_points.n_points
    noise = None
    if via_points.position_noise is not None or via_points.orientation_noise is not None:
        pn = torch.zeros((*batch, m, 3), **kw) if via_points.position_noise is None else \
            as_float_tensor(via_points.position_noise, "position_noise", dtype=dt).expand(*batch, m, 3)
        on = torch.zeros((*batch, m, n_rot), **kw) if via_points.orientation_noise is None else \
            as_float_tensor(via_points.orientation_noise, "orientation_noise", dtype=dt).expand(*batch, m).unsqueeze(-1).expand(*batch, m, n_rot)
        noise = torch.cat([pn, on], -1)
    return noise


def _residual_fn(adapted: "AdaptedPosePrimitive", pose_model: "PoseMovementPrimitive", q_target: torch.Tensor | None,
                 q_free: torch.Tensor):
    """The residual the pathwise update corrects: target - prior for positions (and the quaternion
    variant), ``e = log(q_prior^-1 q_v)`` for tangent orientations; warns on implausible via-poses."""
    gp, dt = pose_model.gp, pose_model.gp.train_t.dtype

    def residual_fn(obs, prior_obs):
        # positions (and the quaternion variant): target - prior; tangent orientation: e = log(q_prior^-1 q_v)
        residual = obs.targets - prior_obs
        if q_target is None:
            _warn_if_implausible(pose_model, residual[..., :3, obs.orders == 0], None)
            return residual
        values = obs.orders == 0
        k_idx = torch.nonzero(values).reshape(-1)  # the M value observations, in via order
        prior_rot = prior_obs[..., 3:, :][..., k_idx] * gp.y_scale[3:, None] + gp.y_offset[3:, None]  # (..., n_rot, M)
        q_prior = pose_model._decode(prior_rot.transpose(-1, -2))  # (..., M, 4)
        if adapted.tangent:
            e = relative_rotation_vector(*torch.broadcast_tensors(q_prior, q_target))
        else:
            q_prior, q_t = torch.broadcast_tensors(q_prior, q_target)
            sign = torch.where((q_t * q_prior).sum(-1, keepdim=True) < 0, -1.0, 1.0).to(dt)
            e = q_t * sign - prior_rot.transpose(-1, -2)
        e = (e / gp.y_scale[3:]).transpose(-1, -2)  # (..., n_rot, M) standardised
        shape = torch.broadcast_shapes(residual.shape[:-2], e.shape[:-2])
        residual = residual.expand(*shape, *residual.shape[-2:]).clone()
        residual[..., 3:, k_idx] = e.expand(*shape, *e.shape[-2:])
        _warn_if_implausible(pose_model, residual[..., :3, k_idx], _angle(q_prior, q_target, q_free))
        return residual

    return residual_fn


class AdaptedPosePrimitive(nn.Module):
    """A pose primitive adapted to via-poses; ``adapted(t)`` -> position `(*B, T, 3)`, quaternion
    `(*B, T, 4)` (with ``n_samples``: `(S, *B, T, 3)`, `(S, *B, T, 4)`)."""

    @latency_path(lambda self, pose_model, via_points, *, n_samples=None, **_:
                  7 * elements(via_points.batch_shape, via_points.n_points, n_samples))
    def __init__(self, pose_model: PoseMovementPrimitive, via_points: PoseViaPoints, *, n_samples=None,
                 generator=None, kernel="learned", extrapolate=False, speed_factor=2.0, jitter=None):
        super().__init__()
        if not isinstance(via_points, PoseViaPoints):
            raise TypeError(f"via_points must be PoseViaPoints, got {type(via_points).__name__}")
        object.__setattr__(self, "pose_model", pose_model)
        gp = pose_model.gp
        dt = gp.train_t.dtype
        self.tangent = pose_model.orientation == "tangent"
        kw = dict(dtype=dt, device=gp.train_t.device)
        n_rot = 3 if self.tangent else 4
        y, q, q_free = _via_values(via_points, n_rot, kw)
        velocity = _via_velocity(pose_model, via_points, speed_factor, n_rot, kw)
        noise = _via_noise(via_points, n_rot, kw)
        vias = ViaPoints(t=via_points.t, y=y, velocity=velocity, noise=noise,
                         zero_acceleration=True if velocity is not None else None)

        q_target = None if q is None else torch.where(q_free, torch.zeros_like(q), q)
        residual_fn = _residual_fn(self, pose_model, q_target, q_free)
        self.adapted = AdaptedPrimitive(gp, vias, n_samples=n_samples, generator=generator, kernel=kernel,
                                        extrapolate=extrapolate, speed_factor=speed_factor, jitter=jitter,
                                        residual_fn=residual_fn)

    @latency_path(lambda self, t: elements(self.adapted.weights.shape[:-1], t))
    def forward(self, t: Any) -> tuple[torch.Tensor, torch.Tensor]:
        t_in = as_float_tensor(t, "t")
        t = t_in.to(self.pose_model.gp.dtype)
        prior = self.adapted.prior(t)
        corr = self.adapted.correction_data(t)
        position = prior[..., :3] + corr[..., :3]
        if self.tangent:
            q_prior = self.pose_model._decode(prior[..., 3:])
            quaternion = compose_rotation_vector(q_prior.expand(*corr.shape[:-1], 4), corr[..., 3:])
        else:
            quaternion = self.pose_model._decode(prior[..., 3:] + corr[..., 3:])
        return position.to(t_in.dtype), make_sign_continuous(quaternion, dim=-2).to(t_in.dtype)

    def norm_violation(self, t: Any) -> torch.Tensor:
        """``| |q| - 1 |`` before renormalisation, `(*B, T)` (0 for the tangent-space variant)."""
        if self.tangent:
            prior = self.adapted.prior(t)
            return prior.new_zeros(self.adapted.correction_data(t).shape[:-1])
        raw = self.adapted.prior(t)[..., 3:] + self.adapted.correction_data(t)[..., 3:]
        return (raw.norm(dim=-1) - 1).abs()
