"""Joint-space movement primitives: joint trajectories learned, adapted to joint via-points and to
Cartesian via-poses of the tool, inside the arm's joint limits.

A :class:`JointMovementPrimitive` is a :class:`~torchpwlfd.GPMovementPrimitive` over the `J` joints of
an arm (one exact GP per joint; several demonstrations DTW-aligned as for positions) plus the arm
that gives the joints a meaning. Adaptation, in three steps:

1. **Via-poses to joint via-points** (for :class:`~torchpwlfd.PoseViaPoints`): inverse kinematics
   at each via time, seeded from the learned mean's joints there, so the solution is the one on
   the demonstrated branch; a pose out of reach raises :class:`ValueError` naming it.
2. **Pathwise correction in joint space**: ``q_post(t) = q_prior(t) + k_c(t, t_o) w`` per joint, so
   the joint trajectory passes through the via joints exactly and the forward kinematics through
   the via-poses; the correction is as smooth as the kernel and decays away from the via times.
3. **Joint limits as an active set**: the correction is the minimum-norm function (in the
   correction kernel's RKHS) meeting the via-points; with the limits as inequality constraints
   on a dense grid the minimiser is, by the representer theorem, the same update with extra
   equality observations at the active points, held at the limit. This module grows that
   active set greedily (added, never dropped; bounded): the adapted trajectory is evaluated on
   a dense grid; where a joint leaves its limits, a value observation of that joint alone is
   added at its worst violation, ``limit_margin`` inside the limit, and the update is solved
   again. Nothing is clamped after the fact, so the result is as smooth as the kernel; a set
   that cannot be kept inside raises :class:`ValueError`.

Between grid points a joint can overshoot its grid values by at most ``h^2 max|q''| / 8``
(``h`` the spacing); the grid's own second difference ``|q_{i+1} - 2 q_i + q_{i-1}|`` estimates
``h^2 |q''|``, so each joint is kept that much (over the whole grid) inside its limits.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import torch
from torch import nn

from torchpwlfd._threads import elements, latency_path
from torchpwlfd._validation import as_float_tensor
from torchpwlfd.data.demonstration import Demonstration
from torchpwlfd.orientation import geodesic_distance
from torchpwlfd.primitives import model_files
from torchpwlfd.primitives.pose import PoseViaPoints
from torchpwlfd.primitives.position import GPMovementPrimitive
from torchpwlfd.viapoints import ViaPoints

__all__ = ["JointMovementPrimitive", "AdaptedJointPrimitive"]

# Via-poses are solved 10x tighter than the contract (1e-6 m / 1e-5 rad at the via times), so the
# joint-space update, which meets the via joints to ~cond x eps, leaves the contract intact.
VIA_POSITION_TOLERANCE = 1e-7  # m
VIA_ORIENTATION_TOLERANCE = 1e-6  # rad

_ARM_ATTRIBUTES = ("n_joints", "joint_lower", "joint_upper", "forward_kinematics", "inverse_kinematics")


def _grid_spacing(gp: GPMovementPrimitive) -> float:
    """Spacing (s) of the limit-check grid: 1/32 of the shortest learned lengthscale, so the
    second difference, which bounds the overshoot between grid points, is ~1e-3 of the joint's
    range. The one place this module reads a fitted kernel's hyperparameters."""
    return float(gp.kernel_.lengthscale.min()) / 32.0


def _check_arm(arm: Any) -> None:
    missing = [name for name in _ARM_ATTRIBUTES if not hasattr(arm, name)]
    if missing:
        raise TypeError(f"arm must be a robot arm (tp.robots.Arm / IIWA); {type(arm).__name__} lacks {missing}")


def _joint_name(arm: Any, j: int) -> str:
    names = getattr(arm, "joint_names", None)
    return f"joint {j} ({names[j]})" if names is not None and j < len(names) else f"joint {j}"


class JointMovementPrimitive(nn.Module):
    """A movement primitive over the `J` joints of ``arm``, adaptable to joint via-points and to
    Cartesian via-poses of the arm's tool (see the module docstring).

    Args:
        arm: the robot (``tp.robots.IIWA()``, ``tp.robots.Arm.from_urdf(...)``, a preset): anything
            with ``n_joints``, ``joint_lower``/``joint_upper`` `(J,)` rad, ``forward_kinematics`` and
            ``inverse_kinematics`` as :class:`~torchpwlfd.robots.IIWA` has them. Kept as a child
            module, so ``.to()`` moves it with the GP.
        **gp_options: passed to :class:`~torchpwlfd.GPMovementPrimitive` (``kernel``, ``align``, ...).

    Raises:
        TypeError: ``arm`` is not an arm.
    """

    def __init__(self, arm: Any, **gp_options: Any):
        super().__init__()
        _check_arm(arm)
        self.arm = arm
        self.gp = GPMovementPrimitive(**gp_options)

    # --- public ---------------------------------------------------------------------------
    @property
    def n_joints(self) -> int:
        return int(self.arm.n_joints)

    @property
    def is_fitted(self) -> bool:
        return self.gp.is_fitted

    @property
    def time_range(self) -> tuple[float, float]:
        """The demonstrated time range `(t_min, t_max)` in seconds."""
        self._check_fitted()
        return self.gp.time_range

    def fit(self, demos: Demonstration | Sequence[Demonstration], via_points: ViaPoints | None = None,
            extrapolate: bool = False) -> "JointMovementPrimitive":
        """Learn the joint trajectories. Returns ``self``.

        Args:
            demos: one or several :class:`~torchpwlfd.Demonstration` with ``y (N, J)`` joint
                angles (rad), inside the arm's joint limits; several are DTW-aligned.
            via_points: initial joint via-points (`(M,)` times, `(M, J)` values inside the limits,
                NaN = free), passed exactly.
            extrapolate: allow ``via_points`` outside the demonstrated time range.

        Raises:
            ValueError: a demonstration with another joint count or leaving the joint limits (the
                demonstration, joint and sample are named), bad via-points; the model is unchanged.
            TypeError: non-demonstrations.
        """
        items = [demos] if isinstance(demos, Demonstration) else demos
        if not isinstance(items, (list, tuple)):
            raise TypeError(f"demos must be a Demonstration or a list of them, got {type(demos).__name__}")
        for i, demo in enumerate(items):
            if not isinstance(demo, Demonstration):
                raise TypeError(f"demos[{i}] must be a Demonstration, got {type(demo).__name__}")
            self._check_joints(demo.y, f"demos[{i}].y")
        if via_points is not None:
            self._check_joint_via_points(via_points)
        self.gp.fit(list(items), via_points=via_points, extrapolate=extrapolate)
        return self

    def predict(self, t: Any) -> tuple[torch.Tensor, torch.Tensor]:
        """Learned mean `(T, J)` and variance `(T, J)` of the joints (rad, rad^2) at ``t (T,)``."""
        self._check_fitted()
        return self.gp.predict(t)

    def predict_derivative(self, t: Any, order: int = 1) -> torch.Tensor:
        """Time derivative of the learned mean, `(T, J)` (rad/s^order)."""
        self._check_fitted()
        return self.gp.predict_derivative(t, order)

    def predict_pose(self, t: Any) -> tuple[torch.Tensor, torch.Tensor]:
        """Forward kinematics of the learned mean: tool position `(T, 3)` m, quaternion `(T, 4)` xyzw."""
        return self.arm.forward_kinematics(self.predict_derivative(t, 0))

    def adapt(self, via_points: ViaPoints | PoseViaPoints, *, kernel: Any = "learned", extrapolate: bool = False,
              jitter: float | None = None, limit_margin: float = 1e-3, max_limit_iterations: int = 20,
              ik_options: dict | None = None, obstacles: Any = None, clearance: float | None = None,
              link_geometry: Any = None, **obstacle_options: Any) -> "AdaptedJointPrimitive":
        """Adapt to joint via-points or to Cartesian via-poses, inside the joint limits (and, with
        ``obstacles``, with every link of the arm ``clearance`` away from them).

        Args:
            via_points: :class:`~torchpwlfd.ViaPoints` in joint space (`(M,)` or `(*B, M)` times,
                `(*B, M, J)` rad, NaN = that joint free; values inside the limits), or
                :class:`~torchpwlfd.PoseViaPoints` of the tool (`(*B, M, 3)` m and `(*B, M, 4)`
                xyzw; an all-NaN quaternion row, or no quaternion, keeps the learned mean's tool
                orientation at that time, so every arm gets a full pose to solve).
            kernel: the correction kernel (see :meth:`GPMovementPrimitive.adapt`).
            extrapolate: allow via times outside the demonstrated range.
            jitter: see :meth:`GPMovementPrimitive.adapt`.
            limit_margin: rad; where a joint would leave a limit it is held this far inside it.
            max_limit_iterations: most rounds of added limit observations.
            ik_options: extra keyword arguments for ``arm.inverse_kinematics`` (e.g. ``n_restarts``).
            obstacles: 3-D :mod:`torchpwlfd.obstacles` shapes every link keeps ``clearance`` (m) from
                (:func:`torchpwlfd.obstacles.adapt_joint`, which takes ``obstacle_options`` such as
                ``on_failure``, ``n_grid``, ``max_iterations``).
            clearance: m, required with ``obstacles``.
            link_geometry: the arm's :class:`~torchpwlfd.obstacles.LinkGeometry`; default capsules
                fitted to the URDF's collision shapes.

        Returns:
            :class:`AdaptedJointPrimitive`; ``adapted(t)`` is `(*B, T, J)`. This model is unchanged.
            With obstacles an :class:`~torchpwlfd.obstacles.ObstacleAdaptedJointPrimitive` (``.report``).

        Raises:
            ValueError: wrong joint count, via joints outside the limits, via times outside the range,
                an unreachable via-pose (named), or limits that cannot be kept.
            TypeError: ``via_points`` of another type.
        """
        self._check_fitted()
        if not (isinstance(limit_margin, (int, float)) and math.isfinite(limit_margin) and limit_margin >= 0):
            raise ValueError(f"limit_margin must be a finite non-negative number (rad), got {limit_margin!r}")
        if isinstance(max_limit_iterations, bool) or not isinstance(max_limit_iterations, int) or max_limit_iterations < 0:
            raise ValueError(f"max_limit_iterations must be a non-negative int, got {max_limit_iterations!r}")
        if obstacles is None and (clearance is not None or link_geometry is not None or obstacle_options):
            raise ValueError(f"clearance, link_geometry and {sorted(obstacle_options) or 'obstacle options'} need obstacles=")
        base = AdaptedJointPrimitive(self, via_points, kernel=kernel, extrapolate=extrapolate, jitter=jitter,
                                     limit_margin=float(limit_margin), max_limit_iterations=max_limit_iterations,
                                     ik_options=dict(ik_options or {}))
        if obstacles is None:
            return base
        if clearance is None:
            raise ValueError("obstacles need clearance= (the distance every link keeps, in metres)")
        from torchpwlfd.obstacles.arm import adapt_joint

        return adapt_joint(self, via_points, obstacles, clearance, link_geometry=link_geometry, base=base,
                           limit_margin=float(limit_margin), **obstacle_options)

    def save(self, path: Any) -> None:
        """Save the fitted model to ``path`` (a file name or a binary buffer): its GP and the arm's
        joint names and limits, tensors and plain data only (see :mod:`torchpwlfd.primitives.model_files`)."""
        self._check_fitted()
        model_files.write(model_files.joint_state(self), path)

    @classmethod
    def load(cls, path: Any, arm: Any, map_location: Any = None) -> "JointMovementPrimitive":
        """Load a model saved by :meth:`save` onto ``arm``, the arm it was learned on
        (``weights_only=True``: no code is unpickled).

        Raises:
            ValueError: ``arm``'s joints (names, count or limits) differ from the file's (both are
                named), a file of another primitive (named, with the call that loads it), a damaged state.
            TypeError: ``arm`` is not an arm.
        """
        return model_files.load_joint(cls, path, arm, map_location)

    # --- checks ----------------------------------------------------------------------------
    def _check_fitted(self) -> None:
        if not self.gp.is_fitted:
            raise ValueError("this JointMovementPrimitive is not fitted yet: call fit(demos) first")

    def _limits(self, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.arm.joint_lower.to(like), self.arm.joint_upper.to(like)

    def _check_joints(self, q: torch.Tensor, name: str) -> None:
        """``q (..., J)``: the arm's joint count and (NaN aside) inside its limits."""
        if q.shape[-1] != self.n_joints:
            raise ValueError(f"{name} has {q.shape[-1]} joints but the arm has J = {self.n_joints}")
        lower, upper = self._limits(q)
        outside = (q < lower) | (q > upper)  # NaN compares False: free joints pass
        if bool(outside.any()):
            index = tuple(int(i) for i in torch.nonzero(outside)[0])
            j = index[-1]
            raise ValueError(
                f"{name}{list(index[:-1])} {_joint_name(self.arm, j)} = {float(q[index]):.6g} rad lies outside the "
                f"joint limits [{float(lower[j]):.6g}, {float(upper[j]):.6g}]"
            )

    def _check_joint_via_points(self, vias: Any) -> None:
        if not isinstance(vias, ViaPoints):
            raise TypeError(f"via_points must be ViaPoints (joints) or PoseViaPoints (tool), got {type(vias).__name__}")
        if vias.dim != self.n_joints:
            raise ValueError(f"via_points have D = {vias.dim} but the arm has J = {self.n_joints} joints")
        if vias.y is not None:
            self._check_joints(vias.y, "via_points.y")


class AdaptedJointPrimitive(nn.Module):
    """A joint-space primitive adapted to via-points; ``adapted(t)`` -> joints `(*B, T, J)`.

    Built by :meth:`JointMovementPrimitive.adapt`; the fitted model is shared, never changed.

    Attributes:
        via_joints: `(*B, M, J)` the joint via-points met (the IK solutions for via-poses).
        via_position_error: `(*B, M)` m, forward kinematics of ``via_joints`` against the via-poses
            (None for joint via-points).
        via_orientation_error: `(*B, M)` rad, likewise.
        n_limit_points: `(*B,)` limit observations added to keep that set inside the joint limits.
        joint_via_points: the :class:`~torchpwlfd.ViaPoints` of the final update (via joints plus
            limit observations).
        adapted: the underlying :class:`~torchpwlfd.AdaptedPrimitive`.
    """

    @latency_path(lambda self, model, via_points, **_: elements(via_points.batch_shape, via_points.n_points,
                                                                 model.n_joints))
    def __init__(self, model: JointMovementPrimitive, via_points: Any, *, kernel: Any, extrapolate: bool,
                 jitter: float | None, limit_margin: float, max_limit_iterations: int, ik_options: dict):
        super().__init__()
        object.__setattr__(self, "model", model)  # shared, not a child
        self.via_position_error = self.via_orientation_error = None
        if isinstance(via_points, PoseViaPoints):
            joint_vias = self._solve_via_poses(via_points, extrapolate, ik_options)
        else:
            model._check_joint_via_points(via_points)
            joint_vias = via_points
        self.via_joints = joint_vias.y
        self._adapt_options = dict(kernel=kernel, extrapolate=extrapolate, jitter=jitter)
        self.adapted, self.joint_via_points, self.n_limit_points = self._adapt_inside_limits(
            joint_vias, limit_margin, max_limit_iterations)

    # --- evaluation ------------------------------------------------------------------------
    def forward(self, t: Any) -> torch.Tensor:
        """Adapted joints `(*B, T, J)` (rad) at ``t (T,)``."""
        return self.adapted(t)

    def derivative(self, t: Any, order: int = 1) -> torch.Tensor:
        """``d^order/dt^order`` of the adapted joints, `(*B, T, J)`."""
        return self.adapted.derivative(t, order)

    def variance(self, t: Any) -> torch.Tensor:
        """Variance of the correction kernel given the via joints, `(*B, T, J)` (see AdaptedPrimitive)."""
        return self.adapted.variance(t)

    @latency_path(lambda self, t: elements(self.adapted.weights.shape[:-1], t))
    def pose(self, t: Any) -> tuple[torch.Tensor, torch.Tensor]:
        """Forward kinematics of the adapted joints: `(*B, T, 3)` m and `(*B, T, 4)` xyzw."""
        return self.model.arm.forward_kinematics(self(t))

    # --- step 1: via-poses -> via joints ----------------------------------------------------
    def _solve_via_poses(self, vias: PoseViaPoints, extrapolate: bool, ik_options: dict) -> ViaPoints:
        """IK at each via time, seeded from the learned mean there; `(*B, M, J)` via joints."""
        model, arm = self.model, self.model.arm
        if vias.direction is not None or vias.position_noise is not None or vias.orientation_noise is not None:
            raise ValueError("a joint-space primitive takes via-poses as positions and quaternions only; "
                             "direction, position_noise and orientation_noise are not supported")
        if vias.position is None or bool(torch.isnan(vias.position).any()):
            raise ValueError("PoseViaPoints.position must be given in full (no NaN) for a joint-space primitive: "
                             "inverse kinematics needs a tool position at every via time")
        position = vias.position.to(model.gp.dtype)
        batch, m = vias.batch_shape, vias.n_points
        t = vias.t.to(position).expand(*batch, m)
        if not extrapolate:
            lo, hi = model.time_range
            outside = (t < lo) | (t > hi)
            if bool(outside.any()):
                index = tuple(int(i) for i in torch.nonzero(outside)[0])
                raise ValueError(f"via_points.t{list(index)} = {float(t[index]):.6g} s lies outside the demonstrated "
                                 f"range [{lo:.6g}, {hi:.6g}] s; pass extrapolate=True to allow it")
        seed = model.predict_derivative(t.reshape(-1), 0)  # (n M, J) mean: the demonstrated branch there
        target_q = self._target_orientation(vias.quaternion, seed, position)
        flat_p, flat_q = position.reshape(-1, 1, 3), target_q.reshape(-1, 1, 4)
        options = dict(ik_options)
        first = arm.inverse_kinematics(flat_p, flat_q, q0=seed, **options)
        # Polish from the chosen solution alone: no restarts, so it stays on that branch.
        options.update(n_restarts=0, position_tolerance=VIA_POSITION_TOLERANCE,
                       orientation_tolerance=VIA_ORIENTATION_TOLERANCE)
        q = arm.inverse_kinematics(flat_p, flat_q, q0=first.q[:, 0], **options).q[:, 0]
        reached_p, reached_q = arm.forward_kinematics(q)
        position_error = (reached_p - flat_p[:, 0]).norm(dim=-1).reshape(*batch, m)
        orientation_error = geodesic_distance(reached_q, flat_q[:, 0]).reshape(*batch, m)
        bad = (position_error > VIA_POSITION_TOLERANCE) | (orientation_error > VIA_ORIENTATION_TOLERANCE)
        if bool(bad.any()):
            index = tuple(int(i) for i in torch.nonzero(bad)[0])
            raise ValueError(
                f"via-pose {index[-1]}{_of_set(index)} (t = {float(t[index]):.6g} s, position "
                f"{[round(float(v), 4) for v in position[index]]} m) is out of reach for the arm: the closest "
                f"configuration inside the joint limits misses it by {float(position_error[index]):.3g} m / "
                f"{float(orientation_error[index]):.3g} rad"
            )
        self.via_position_error, self.via_orientation_error = position_error, orientation_error
        return ViaPoints(t=vias.t.to(position), y=q.reshape(*batch, m, -1))

    def _target_orientation(self, quaternion: torch.Tensor | None, seed: torch.Tensor,
                            position: torch.Tensor) -> torch.Tensor:
        """`(*B, M, 4)` xyzw targets: the given ones; where free, the learned mean's tool orientation."""
        mean_q = self.model.arm.forward_kinematics(seed)[1].reshape(*position.shape[:-1], 4)
        if quaternion is None:
            return mean_q
        quaternion = quaternion.to(position)
        free = torch.isnan(quaternion).all(-1, keepdim=True)
        return torch.where(free, mean_q, quaternion)

    # --- steps 2 and 3: pathwise update with the joint limits as an active set ---------------
    def _limit_grid(self, vias: ViaPoints) -> torch.Tensor:
        gp = self.model.gp
        lo, hi = gp.time_range
        lo, hi = min(lo, float(vias.t.min())), max(hi, float(vias.t.max()))
        n = min(max(math.ceil((hi - lo) / _grid_spacing(gp)) + 1, 256), 8192)
        return torch.linspace(lo, hi, n, dtype=gp.dtype, device=vias.device)

    def _adapt_inside_limits(self, vias: ViaPoints, margin: float, max_iterations: int):
        """The pathwise update, with limit observations added (bounded) where a joint leaves its limits."""
        gp, model = self.model.gp, self.model
        grid = self._limit_grid(vias)
        lower, upper = model._limits(grid)
        batch = vias.batch_shape
        added = torch.zeros(batch, dtype=torch.long, device=grid.device)
        current = vias
        for iteration in range(max_iterations + 1):
            try:
                adapted = gp.adapt(current, **self._adapt_options)
            except ValueError as error:
                if iteration == 0:
                    raise
                raise ValueError(f"keeping the joints inside their limits conflicts with the via-points: {error}") from None
            q = adapted(grid)  # (*B, T, J)
            excess, below, slack = _limit_excess(q, lower, upper)
            worst, where = excess.max(dim=-2)  # (*B, J)
            violated = worst > 0
            if not bool(violated.any()):
                return adapted, current, added
            if iteration == max_iterations:
                break
            joints = torch.nonzero(violated.reshape(-1, violated.shape[-1]).any(0)).reshape(-1)
            t_new = grid[where[..., joints]]  # (*B, K) one new observation per violated joint
            on_lower = torch.gather(below, -2, where.unsqueeze(-2)).squeeze(-2)[..., joints]
            held = torch.where(on_lower, lower[joints] + margin + slack[..., joints],
                               upper[joints] - margin - slack[..., joints])
            y_new = torch.full((*batch, joints.numel(), q.shape[-1]), math.nan, dtype=q.dtype, device=q.device)
            index = torch.arange(joints.numel(), device=q.device)
            y_new[..., index, joints] = torch.where(violated[..., joints], held, torch.full_like(held, math.nan))
            current = _append_value_observations(current, t_new, y_new)
            added = added + violated.sum(-1)
        index = tuple(int(i) for i in torch.nonzero(worst == worst.max())[0])
        j = index[-1]
        raise ValueError(
            f"the adapted trajectory{_of_set(index)} leaves the limits of {_joint_name(model.arm, j)} "
            f"[{float(lower[j]):.6g}, {float(upper[j]):.6g}] rad by {float(worst[index]):.3g} rad even after "
            f"{max_iterations} rounds of limit constraints: move the via-points away from the limits "
            "or raise max_limit_iterations"
        )


def _of_set(index: tuple[int, ...]) -> str:
    """`` of set [b, ...]`` for a batched index ``(*b, last)``; nothing for an unbatched one."""
    return f" of set {list(index[:-1])}" if len(index) > 1 else ""


def _limit_excess(q: torch.Tensor, lower: torch.Tensor, upper: torch.Tensor):
    """How far ``q (*B, T, J)`` (plus the between-samples overshoot) is beyond its limits.

    Returns ``excess (*B, T, J)`` (> 0: violated), ``below (*B, T, J)`` (the lower limit is the
    nearer one) and ``slack (*B, J)``: ``max |q_{i+1} - 2 q_i + q_{i-1}| / 8``, the largest
    overshoot of a smooth path between two grid points (``h^2 max|q''| / 8``).
    """
    if q.shape[-2] >= 3:
        slack = (q[..., 2:, :] - 2 * q[..., 1:-1, :] + q[..., :-2, :]).abs().amax(-2) / 8
    else:
        slack = torch.zeros_like(q[..., 0, :])
    over = q + slack.unsqueeze(-2) - upper
    under = lower - (q - slack.unsqueeze(-2))
    return torch.maximum(over, under), under > over, slack


def _append_value_observations(vias: ViaPoints, t_new: torch.Tensor, y_new: torch.Tensor) -> ViaPoints:
    """``vias`` plus value observations ``t_new (*B, K)``, ``y_new (*B, K, J)`` (NaN = free)."""
    batch, m, d = vias.batch_shape, vias.n_points, vias.dim
    k = t_new.shape[-1]
    t = torch.cat([vias.t.to(t_new).expand(*batch, m), t_new], -1)

    def pad(field: torch.Tensor | None, fill: float) -> torch.Tensor | None:
        if field is None:
            return None
        return torch.cat([field, torch.full((*batch, k, field.shape[-1]), fill, dtype=field.dtype, device=field.device)], -2)

    y = vias.y if vias.y is not None else torch.full((*batch, m, d), math.nan, dtype=y_new.dtype, device=y_new.device)
    speed = None if vias.speed is None else torch.cat(
        [vias.speed, torch.ones((*batch, k), dtype=vias.speed.dtype, device=vias.speed.device)], -1)
    return ViaPoints(t=t, y=torch.cat([y, y_new], -2), direction=pad(vias.direction, math.nan),
                     velocity=pad(vias.velocity, math.nan), speed=speed, noise=pad(vias.noise, 0.0),
                     zero_acceleration=vias.zero_acceleration)
