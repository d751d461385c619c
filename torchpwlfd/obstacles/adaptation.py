"""Obstacle-aware adaptation: exact via-points and a guaranteed clearance on a dense grid.

The obstacle-free adaptation ``f0 = model.adapt(vias)`` is the learned motion plus the
correction of least RKHS norm (of the correction kernel ``k_c``) that meets the via-points. The
obstacle-aware result adds a second correction ``g``, the one of least RKHS norm that

- leaves every via-point observation unchanged: ``L_o g = 0`` (values, velocities, headings), and
- keeps every obstacle at least ``clearance`` away at the constraint times ``t_j``: the signed
  distance linearised at the current path, ``n_j . (f0(t_j) + g(t_j)) >= b_j``.

Because ``g`` is orthogonal (in the RKHS) to the via-point correction, ``f0 + g`` is the path
closest to the learned motion, in the GP's own norm, among those that meet the via-points and
the linearised clearances: "stays close to the learned motion where the obstacles allow" in a
precise sense. By the representer theorem ``g`` lies in the span of the via-conditioned
(posterior) correction kernel at the constraint times,

    g_d(t) = s_d^2 sum_j lam_j n_jd kp_d(t, t_j),   kp_d(a, b) = k_d(a, b) - k_d(a, V) G_d^-1 k_d(V, b),

(``s_d`` the output scale, ``V`` the via observations, ``G_d`` their Gram matrix; the output
dimensions are independent GPs, so a constraint's Gram entry is
``Q_jj' = sum_d n_jd n_j'd s_d^2 kp_d(t_j, t_j')``) and the multipliers solve the dual
``min 1/2 lam^T Q lam - r^T lam, lam >= 0`` (a small QP, :mod:`torchpwlfd.obstacles.qp`). The
constraints are found and re-linearised iteratively, like a sequential QP: evaluate the path on a
dense grid, add the violated local minima of every obstacle's signed distance along it (up to two,
the deepest first) as constraints, re-linearise, re-solve; stop when the grid is clear or the
iteration budget is spent. A new constraint pushes sideways (its normal the gradient made
perpendicular to the direction of travel, so the path goes around, not back), on one side per
cluster of overlapping obstacles (a path cannot pass both sides of two touching obstacles). Where
the path is clear of a constraint's obstacle, or the gradient agrees with the chosen side, the
constraint is the plain linearisation ``grad . (x - x_k) >= target - phi(x_k)``: every shape is
convex, so that is a lower bound and implies the true clearance at that time, whatever the other
constraints do. A set that ends unsolved (not clear, or clear only through a sharp turn) tries
once more with every obstacle cluster's other side.

Why not repulsive via-points (a value via-point pushed out of the deepest penetration,
re-adapt): each one pins the path to a point chosen before knowing the others, so several
obstacles make them fight and the path swings far away; the constraints here are inequalities
that are only as active as they need to be, and the QP weighs them jointly.

Shapes: via-point sets `*B` (batched as :meth:`GPMovementPrimitive.adapt`), obstacles with batch
dims broadcasting to `*B`; the result batch is their broadcast. Everything runs as batched
tensor operations over the flattened batch `N`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import Any, Sequence

import torch
from torch import nn

from torchpwlfd._validation import as_float_tensor, check_times
from torchpwlfd.obstacles.constraints import _Obstacles, _Solution
from torchpwlfd.obstacles.grids import _Grids, attempt, ladder
from torchpwlfd.obstacles.shapes import Obstacle
from torchpwlfd.obstacles.solver import (
    _acceleration_ratio,
    _largest_acceleration,
    _ClearanceSolver,
    _CorrectionState,
    _term_magnitude,
)

__all__ = ["adapt", "adapt_pose", "ObstacleAdaptedPrimitive", "ObstacleAdaptedPosePrimitive", "ObstacleReport",
           "ObstacleAvoidanceError"]


# --------------------------------------------------------------------------- the core's internals
def _correction_state(adapted) -> _CorrectionState:
    """The obstacle-free adaptation's via-point correction (the correction kernel, the via
    observations and their Gram factor), through its documented
    :attr:`~torchpwlfd.pathwise.AdaptedPrimitive.via_correction`."""
    via = adapted.via_correction
    obs = via.obs
    return _CorrectionState(via.kernel, obs.times, obs.order_arg, obs.active, via.chol, via.scale)


# --------------------------------------------------------------------------- report and errors
@dataclass
class ObstacleReport:
    """How the obstacle-aware adaptation went, per via-point/obstacle set `(*B,)`.

    Attributes:
        solved: `(*B,)` bool: ``clear`` and ``smooth``, for what ``kept_clear`` names and nothing
            else: after :func:`adapt_pose` the tool point is clear, the arm's links may still hit
            an obstacle (replay with ``tp.sim.check_in_pybullet(..., obstacles=...)`` to see).
        clear: `(*B,)` bool, the clearance holds on every point of the check grid.
        smooth: `(*B,)` bool, ``max_acceleration_ratio`` within the bound asked for (a clear path
            that swings far away to get there is no solution either).
        min_clearance: `(*B,)` smallest signed distance to any obstacle on the grid (data units).
        penetration: `(*B,)` ``max(clearance - min_clearance, 0)``: how much clearance is missing.
        iterations: `(*B,)` re-linearisations behind the returned path (0: the obstacle-free
            path was clear; both attempts' when the other side was taken).
        n_constraints: `(*B,)` clearance constraints in the final QP.
        max_acceleration_ratio: `(*B,)` largest acceleration on the grid over that of the
            obstacle-free adaptation (second differences; 1 where nothing changed).
        term_magnitude: `(*B,)` sum of the absolute terms of the correction's kernel expansion
            (data units): the correction is a sum of terms this large that cancel at the
            via-points, so they are met to ``eps x term_magnitude`` beyond the obstacle-free accuracy.
        clearance: the required clearance.
        time_s: wall time of the whole call (obstacle-free adaptation included), seconds.
        kept_clear: what the clearance is kept for: ``"path"`` (:func:`adapt`: the adapted
            path's points), ``"tool point"`` (:func:`adapt_pose`: the tool point only, not the
            arm's links; the whole-arm route is :func:`torchpwlfd.obstacles.adapt_joint`, through
            ``JointMovementPrimitive.adapt(..., obstacles=...)``) or ``"arm"`` (every link's capsules).
            :meth:`summary` says it.
    """

    solved: torch.Tensor
    clear: torch.Tensor
    smooth: torch.Tensor
    min_clearance: torch.Tensor
    penetration: torch.Tensor
    iterations: torch.Tensor
    n_constraints: torch.Tensor
    max_acceleration_ratio: torch.Tensor
    term_magnitude: torch.Tensor
    clearance: float
    time_s: float
    kept_clear: str = "path"

    def __post_init__(self) -> None:
        if self.kept_clear not in ("path", "tool point", "arm"):
            raise ValueError(f"kept_clear must be 'path', 'tool point' or 'arm', got {self.kept_clear!r}")

    @property
    def all_solved(self) -> bool:
        return bool(self.solved.all())

    @property
    def kept_clear_note(self) -> str:
        """What ``solved`` covers, in words (the end of :meth:`summary`)."""
        if self.kept_clear == "tool point":
            return ("only the tool point is kept clear, not the arm's links: for every link use the whole-arm "
                    "route, JointMovementPrimitive.adapt(..., obstacles=...) (torchpwlfd.obstacles.adapt_joint)")
        return "every link of the arm is kept clear" if self.kept_clear == "arm" else "the path's points are kept clear"

    def summary(self) -> str:
        n = self.solved.numel()
        return (f"{int(self.solved.sum())}/{n} solved ({int(self.clear.sum())} clear, {int(self.smooth.sum())} smooth), min clearance {float(self.min_clearance.min()):.4g} "
                f"(required {self.clearance:.4g}), worst penetration {float(self.penetration.max()):.4g}, "
                f"iterations <= {int(self.iterations.max()) if n else 0}, {1e3 * self.time_s:.2f} ms; {self.kept_clear_note}")


class ObstacleAvoidanceError(RuntimeError):
    """No clear path within the iteration budget; ``.report`` says by how much, ``.result`` is
    the best path found (it violates the clearance where ``report.solved`` is False)."""

    def __init__(self, message: str, report: ObstacleReport, result: Any):
        super().__init__(message)
        self.report = report
        self.result = result


# --------------------------------------------------------------------------- validation helpers
def _check_obstacles(obstacles: Any, dim: int, dtype: torch.dtype, device: torch.device) -> list[Obstacle]:
    if isinstance(obstacles, Obstacle):
        obstacles = [obstacles]
    if not isinstance(obstacles, (list, tuple)):
        raise TypeError(f"obstacles must be an Obstacle or a sequence of them, got {type(obstacles).__name__}")
    out = []
    for i, o in enumerate(obstacles):
        if not isinstance(o, Obstacle):
            raise TypeError(f"obstacles[{i}] must be a Sphere, Box or Capsule, got {type(o).__name__}")
        if o.dim != dim:
            raise ValueError(f"obstacles[{i}] is {o.dim}-D but the trajectory's positions are {dim}-D")
        same = all(v.dtype == dtype and v.device == torch.device(device) for v in o._fields().values())
        out.append(o if same else o.to(dtype=dtype, device=device))
    return out


def _check_number(value: Any, name: str, *, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or value < 0 or (positive and value == 0):
        raise ValueError(f"{name} must be a finite {'positive' if positive else 'non-negative'} number, got {value!r}")
    return float(value)


def _check_grid(t: Any, n_grid: int, time_range: tuple[float, float], dtype, device) -> torch.Tensor:
    if t is None:
        if isinstance(n_grid, bool) or not isinstance(n_grid, int) or n_grid < 3:
            raise ValueError(f"n_grid must be an int >= 3, got {n_grid!r}")
        return torch.linspace(float(time_range[0]), float(time_range[1]), n_grid, dtype=dtype, device=device)
    grid = check_times(as_float_tensor(t, "t", dtype=dtype, device=device), "t", min_length=3)
    return grid


def _unravel(flat: int, shape: torch.Size) -> tuple[int, ...]:
    out = []
    for size in reversed(shape):
        flat, rest = divmod(flat, size)
        out.append(rest)
    return tuple(reversed(out))


def _check_vias_clear(points: torch.Tensor, times: torch.Tensor, groups: "_Obstacles", clearance: float,
                      batch: torch.Size) -> None:
    """Raise when a via position (complete rows of ``points (N, M, P)``) is inside an obstacle
    or closer than ``clearance``: such a scene has no clear path through its via-points."""
    complete = ~torch.isnan(points).any(-1)  # (N, M)
    if points.shape[1] == 0 or not bool(complete.any()):
        return
    phi, _ = groups.signed_distance(torch.nan_to_num(points))  # (N, O, M)
    bad = (phi < clearance) & complete.unsqueeze(1)
    if not bool(bad.any()):
        return
    n, o, m = (int(v) for v in torch.nonzero(bad)[0])
    where = f"via-point {m} (t = {float(times.reshape(-1, times.shape[-1])[min(n, times.reshape(-1, times.shape[-1]).shape[0] - 1), m]):.4g} s)"
    if len(batch):
        where += f" of set {_unravel(n, batch)}"
    value = float(phi[n, o, m])
    if value < 0:
        raise ValueError(f"{where} lies inside obstacles[{o}] (signed distance {value:.4g}); move one of them")
    raise ValueError(f"{where} is {value:.4g} from obstacles[{o}], closer than clearance {clearance:.4g}; "
                     "no path through it can keep the clearance")


# --------------------------------------------------------------------------- public results
class _Correction:
    """The clearance correction ``g`` on any grid (shared by the position and pose results): the
    second correction path of an obstacle-aware result, added to the via-point adaptation ``base``.
    A plain object, not a module: its kernel and posterior state are the base's, not its own."""

    def __init__(self, solver: _ClearanceSolver, solution: _Solution, batch: torch.Size, n_dims: int,
                 path_grid: tuple[torch.Tensor, torch.Tensor] | None = None):
        super().__init__()
        # the solution's path ``x`` is f0 + g on its grid already (the solver's, or ``path_grid``'s
        # ``(grid (T,), f0 there (N, T, P))`` when the iterations ran on another): kept, so
        # evaluating the result on that grid (the usual next step) costs no kernel evaluation
        grid, x0 = path_grid if path_grid is not None else (solver.grid, solver.x0)
        self.kc, self.state, self.p, self.s2, self.vias_t = solver.kc, solver.state, solver.p, solver.s2, solver.times
        self.solution, self.batch_shape, self.n_dims = solution, batch, n_dims
        self.grid, self.on_grid = grid, solution.x - x0

    def data(self, t: torch.Tensor, order: int = 0) -> torch.Tensor:
        """``d^order g / dt^order`` in data units on ``t (T,)``: `(*B, T, D)` (zero beyond the position dims)."""
        if order == 0 and t.shape == self.grid.shape and t.dtype == self.grid.dtype and torch.equal(t, self.grid):
            g = self.on_grid
        else:
            g = self._expansion(t, order)
        if self.n_dims > self.p:
            g = torch.cat([g, g.new_zeros((*g.shape[:-1], self.n_dims - self.p))], -1)
        return g.reshape(*self.batch_shape, t.shape[0], self.n_dims)

    def _expansion(self, t: torch.Tensor, order: int) -> torch.Tensor:
        """``g``'s kernel expansion on any ``t (T,)``: `(N, T, P)`."""
        sol = self.solution
        k_c = self.kc(t, sol.t_c, order, 0)[:, :self.p]  # (N, P, T, C)
        k_v = self.kc(t, self.vias_t, order, self.state.orders)[:, :self.p]  # (1|N, P, T, K)
        g = torch.einsum("nptc,ncp->ntp", k_c, sol.a) - torch.einsum("nptk,npk->ntp", k_v, sol.e)
        return g * self.s2


class _ObstacleAdapted(nn.Module):
    """The obstacle-free adaptation ``base``, its clearance correction and the report: what the
    position and pose results share."""

    base: Any
    report: ObstacleReport
    _correction: _Correction

    def __init__(self, base: Any, correction: _Correction, report: ObstacleReport):
        super().__init__()
        # plain references, not submodules: ``base`` (an nn.Module) is the via-point adaptation this
        # result adds its clearance correction to; registering it would change this result's
        # state_dict and .to() from what they have always been
        object.__setattr__(self, "base", base)
        object.__setattr__(self, "report", report)
        object.__setattr__(self, "_correction", correction)

    @property
    def batch_shape(self) -> torch.Size:
        return self._correction.batch_shape


class ObstacleAdaptedPrimitive(_ObstacleAdapted):
    """A position primitive adapted to via-points and kept ``clearance`` away from obstacles.

    Built by :func:`adapt`. ``adapted(t)`` with ``t (T,)`` returns `(*B, T, D)` (``*B`` the
    broadcast of the via-point and obstacle batches); ``.base`` is the obstacle-free
    :class:`~torchpwlfd.pathwise.AdaptedPrimitive`, ``.report`` an :class:`ObstacleReport`.
    """

    def correction(self, t: Any) -> torch.Tensor:
        """The clearance correction alone, data units: `(*B, T, D)`."""
        t_in = as_float_tensor(t, "t")
        return self._correction.data(t_in.to(self._correction.s2.dtype)).to(t_in.dtype)

    def forward(self, t: Any) -> torch.Tensor:
        """``f0(t) + g(t)``: `(*B, T, D)` in the dtype of ``t``."""
        return self.derivative(t, 0)

    def derivative(self, t: Any, order: int = 1) -> torch.Tensor:
        """``d^order/dt^order`` of the result (order 0, 1 or 2): `(*B, T, D)`."""
        t_in = as_float_tensor(t, "t")
        ts = t_in.to(self._correction.s2.dtype)
        base = self.base(ts) if order == 0 else self.base.derivative(ts, order)
        out = base + self._correction.data(ts, order)
        return out.to(t_in.dtype)


class ObstacleAdaptedPosePrimitive(_ObstacleAdapted):
    """A pose primitive whose tool position keeps ``clearance`` from obstacles (orientation as
    the obstacle-free adaptation). ``adapted(t)`` -> position `(*B, T, 3)`, quaternion `(*B, T, 4)`."""

    def forward(self, t: Any) -> tuple[torch.Tensor, torch.Tensor]:
        t_in = as_float_tensor(t, "t")
        ts = t_in.to(self._correction.s2.dtype)
        position, quaternion = self.base(ts)
        g = self._correction.data(ts)[..., :3]
        position = position + g
        quaternion = quaternion.expand(*position.shape[:-1], 4)
        return position.to(t_in.dtype), quaternion.to(t_in.dtype)


# --------------------------------------------------------------------------- entry points
@dataclass(frozen=True)
class _Problem:
    """What :func:`_run` adapts: the obstacle-free ``path(grid) -> (*Bv, T, >= P)`` and its
    correction ``state``, the model's ``n_dims`` of which the first ``p`` are the position, the via
    times `(*Bt, K)` and points `(*Bv, M, P)`, the obstacles, and the model's dtype and device."""

    path: Any
    state: _CorrectionState
    n_dims: int
    p: int
    vias_t: torch.Tensor
    via_points: torch.Tensor
    obstacles: Any
    dtype: torch.dtype
    device: torch.device


@dataclass(frozen=True)
class _Options:
    """The user's options of :func:`adapt` that :func:`_run` reads (checked there), and the model's
    ``time_range`` (the default grid's span)."""

    clearance: Any
    t: Any
    n_grid: int
    time_range: tuple[float, float]
    max_iterations: Any
    margin: Any
    max_acceleration_ratio: Any
    check_vias: bool


def _solve(grids: _Grids, groups: _Obstacles, clearance, target, max_iterations, tol, max_ratio):
    """The attempts on the check grid: the deepest points' sides, then, for the sets still
    unsolved, every cluster's other side (a side chosen from the deepest point can box the path in,
    by a sharp turn or no way round). The solution and the acceleration ratios `(N,)`.

    The position case iterates on the check grid itself (``grids.iterate is grids.check``): on a
    sub-grid its constraints sit beside the deepest points, and the iterations that adds cost more
    than the cheaper grid saves (measured: 40 % more iterations at a quarter of the points)."""
    base_acc = _largest_acceleration(grids.x0)

    def judge(x, rows, phi_min=None):
        if phi_min is None:
            phi = groups.distance(x, rows)  # (A, O, T)
            phi_min = phi.amin(-1).amin(-1) if groups.count else x.new_full((x.shape[0],), math.inf)
        ratio = _acceleration_ratio(x, grids.x0.index_select(0, rows), base_acc.index_select(0, rows))
        smooth = ratio <= max_ratio
        return (phi_min >= clearance) & smooth, smooth, phi_min, (ratio,)

    def run(step, sets):
        solver, flip = step

        def solve(on, rows):
            return on.solve(groups, clearance, target, max_iterations, tol, sets=rows, flip=flip)

        return attempt(grids, solver, sets, solve, judge, clearance, exact_check=True)

    solution, (ratio,), _ = ladder(grids, [(grids.check, False), (grids.check, True)], run)
    return solution, ratio


def _run(problem: _Problem, options: _Options):
    """Shared steps of :func:`adapt` and :func:`adapt_pose`; returns ``(correction, report)``."""
    state, n_dims, p, dtype, device = problem.state, problem.n_dims, problem.p, problem.dtype, problem.device
    via_points, clearance = problem.via_points, options.clearance
    max_iterations, max_acceleration_ratio = options.max_iterations, options.max_acceleration_ratio
    clearance = _check_number(clearance, "clearance")
    margin = _check_number(options.margin, "margin")
    if not (isinstance(max_acceleration_ratio, (int, float)) and not isinstance(max_acceleration_ratio, bool)
            and max_acceleration_ratio > 0):
        raise ValueError(f"max_acceleration_ratio must be a positive number (inf allowed), got {max_acceleration_ratio!r}")
    if isinstance(max_iterations, bool) or not isinstance(max_iterations, int) or max_iterations < 0:
        raise ValueError(f"max_iterations must be a non-negative int, got {max_iterations!r}")
    obstacles = _check_obstacles(problem.obstacles, p, dtype, device)
    grid = _check_grid(options.t, options.n_grid, options.time_range, dtype, device)
    x0 = problem.path(grid)[..., :p]  # (*Bv, T, P)
    batch = torch.broadcast_shapes(x0.shape[:-2], via_points.shape[:-2], *(o.batch_shape for o in obstacles))
    n_set = math.prod(batch)
    groups = _Obstacles(obstacles, batch)
    if options.check_vias:
        _check_vias_clear(via_points.to(dtype).expand(*batch, *via_points.shape[-2:]).reshape(n_set, *via_points.shape[-2:]),
                          problem.vias_t, groups, clearance, batch)
    x0 = x0.expand(*batch, *x0.shape[-2:]).reshape(n_set, *x0.shape[-2:])
    grids = _Grids(state, grid, x0, batch, p, coarse_points=grid.shape[0])
    # the solver's tolerances: the data's extent on the grid x eps-level, 1e-9 of it is far
    # below any clearance a user asks for and far above float64 rounding of the QP
    if n_set:
        low, high = torch.aminmax(x0, dim=1)  # one pass over the batch's paths
        extent = float((high - low).norm(dim=-1).max())
    else:
        extent = 1.0
    target = clearance * (1.0 + margin)
    tol = 1e-9 * max(extent, clearance, 1e-300)
    solution, ratio = _solve(grids, groups, clearance, target, max_iterations, tol, max_acceleration_ratio)
    ratio = ratio.reshape(batch)
    clear = (solution.phi_min >= clearance).reshape(batch)
    smooth = ratio <= max_acceleration_ratio
    report = ObstacleReport(
        solved=clear & smooth,
        clear=clear,
        smooth=smooth,
        min_clearance=solution.phi_min.reshape(batch),
        penetration=(clearance - solution.phi_min).clamp_min(0).reshape(batch),
        iterations=solution.iterations.reshape(batch),
        n_constraints=solution.n_constraints.reshape(batch),
        max_acceleration_ratio=ratio,
        term_magnitude=_term_magnitude(grids.iterate, solution).reshape(batch),
        clearance=clearance,
        time_s=0.0,
    )
    return _Correction(grids.iterate, solution, batch, n_dims, path_grid=(grid, x0)), report


def _finish(result, start: float, on_failure: str):
    result.report.time_s = time.perf_counter() - start
    if not result.report.all_solved and on_failure == "raise":
        bad = torch.nonzero(~result.report.solved.reshape(-1)).reshape(-1).tolist()
        raise ObstacleAvoidanceError(
            f"no clear and smooth path within the iteration budget for {len(bad)} set(s) (flat indices {bad[:8]}"
            f"{'...' if len(bad) > 8 else ''}): {result.report.summary()}; pass on_failure='flag' to get the "
            "flagged result, or raise max_iterations", result.report, result)
    return result


def _check_on_failure(on_failure: str) -> None:
    if on_failure not in ("raise", "flag"):
        raise ValueError(f"on_failure must be 'raise' or 'flag', got {on_failure!r}")


def _obstacle_free_base(model: Any, via_points: Any, on_failure: str, base: Any, adapt_options: dict) -> Any:
    """The checks :func:`adapt` and :func:`adapt_pose` share, then ``base`` or, where it is not
    given, the obstacle-free ``model.adapt(via_points, **adapt_options)``."""
    _check_on_failure(on_failure)
    if adapt_options.get("n_samples") is not None:
        raise ValueError("n_samples: obstacle-aware adaptation corrects the mean path only")
    adapt_options.pop("n_samples", None)
    return model.adapt(via_points, **adapt_options) if base is None else base


def adapt(model: Any, via_points: Any, obstacles: Obstacle | Sequence[Obstacle], clearance: float, *,
          t: Any = None, n_grid: int = 1000, max_iterations: int = 20, margin: float = 0.05,
          max_acceleration_ratio: float = 5.0, on_failure: str = "raise", base: Any = None,
          check_vias: bool = True, **adapt_options: Any) -> ObstacleAdaptedPrimitive:
    """Adapt a position primitive to via-points while keeping ``clearance`` from obstacles.

    See the module docstring for the method (least RKHS-norm correction under exact via-point
    equalities and linearised clearance inequalities, an iterated small QP).

    Args:
        model: a fitted :class:`~torchpwlfd.GPMovementPrimitive` with `D` = 2 or 3 outputs.
        via_points: :class:`~torchpwlfd.ViaPoints`, times `(M,)` or `(*B, M)`, values `(*B, M, D)`.
        obstacles: an obstacle or a sequence (:class:`Sphere`, :class:`Box`, :class:`Capsule`)
            of dimension `D`, batch dims broadcasting to `*B`.
        clearance: required signed distance from every obstacle (data units), >= 0.
        t: `(T,)` the check grid (increasing); default ``n_grid`` points over the demonstrated range.
        n_grid: points of the default check grid.
        max_iterations: most re-linearisations per attempt (each adds up to two constraints per obstacle).
        margin: the constraints aim at ``clearance x (1 + margin)`` so the path between grid
            points keeps the clearance too.
        max_acceleration_ratio: a clear path whose largest acceleration on the grid exceeds this
            many times the obstacle-free path's counts as not solved (``report.smooth``).
        on_failure: ``"raise"`` (:class:`ObstacleAvoidanceError` when any set is not clear) or
            ``"flag"`` (return it; ``result.report.solved`` says which).
        base: the obstacle-free ``model.adapt(via_points, ...)`` if already computed.
        check_vias: False lets via-points lie within ``clearance`` (a control loop's anchor at
            the robot's current pose); then ``t`` should leave out their times.
        **adapt_options: passed to ``model.adapt`` (``kernel``, ``extrapolate``, ``speed_factor``,
            ``jitter``); ``n_samples`` is not supported.

    Returns:
        :class:`ObstacleAdaptedPrimitive`: ``result(t)`` `(*B, T, D)`, ``result.report``.

    Raises:
        ValueError: a via-point inside an obstacle or closer than ``clearance`` (naming both),
            obstacles of the wrong dimension, bad numbers, sample-path adaptation.
        ObstacleAvoidanceError: no clear path within ``max_iterations`` (``on_failure="raise"``).
    """
    start = time.perf_counter()
    base = _obstacle_free_base(model, via_points, on_failure, base, adapt_options)
    state = _correction_state(base)
    d = model.n_dims
    if d not in (2, 3):
        raise ValueError(f"obstacle-aware adaptation needs a 2-D or 3-D position primitive, this one has D = {d}")
    dtype, device = model.train_t.dtype, model.train_t.device
    y = via_points.y if via_points.y is not None else \
        torch.full((*via_points.batch_shape, via_points.n_points, d), float("nan"), dtype=dtype, device=device)
    correction, report = _run(_Problem(base, state, d, d, via_points.t, y, obstacles, dtype, device),
                              _Options(clearance, t, n_grid, model.time_range, max_iterations, margin,
                                       max_acceleration_ratio, check_vias))
    return _finish(ObstacleAdaptedPrimitive(base, correction, report), start, on_failure)


def adapt_pose(pose_model: Any, via_points: Any, obstacles: Obstacle | Sequence[Obstacle], clearance: float, *,
               t: Any = None, n_grid: int = 1000, max_iterations: int = 20, margin: float = 0.05,
               max_acceleration_ratio: float = 5.0, on_failure: str = "raise", base: Any = None,
               check_vias: bool = True, **adapt_options: Any) -> ObstacleAdaptedPosePrimitive:
    """Adapt a pose primitive so that its tool position keeps ``clearance`` from 3-D obstacles.

    The same method as :func:`adapt` on the three position outputs of the pose GP; the
    orientation is the obstacle-free adaptation's (via orientations met exactly as before). Only
    the tool point is kept clear: an arm's links reaching past it can still hit an obstacle while
    ``report.solved`` is True (``report.kept_clear == "tool point"``, and the summary says so); the
    whole-arm route is :func:`torchpwlfd.obstacles.adapt_joint`
    (``JointMovementPrimitive.adapt(via_points, obstacles=..., clearance=...)``).

    Args:
        pose_model: a fitted :class:`~torchpwlfd.PoseMovementPrimitive`.
        via_points: :class:`~torchpwlfd.PoseViaPoints` (positions `(*B, M, 3)` m).
        obstacles, clearance (m), t, n_grid, max_iterations, margin, max_acceleration_ratio,
            on_failure, base, check_vias, **adapt_options: as in :func:`adapt` (``base``: ``pose_model.adapt(via_points)``).

    Returns:
        :class:`ObstacleAdaptedPosePrimitive`: ``result(t)`` -> position `(*B, T, 3)`,
        quaternion `(*B, T, 4)`; ``result.report``.

    Raises:
        As :func:`adapt`.
    """
    start = time.perf_counter()
    base = _obstacle_free_base(pose_model, via_points, on_failure, base, adapt_options)
    gp = pose_model.gp
    state = _correction_state(base.adapted)
    dtype, device = gp.train_t.dtype, gp.train_t.device
    y = via_points.position if via_points.position is not None else \
        torch.full((*via_points.batch_shape, via_points.n_points, 3), float("nan"), dtype=dtype, device=device)
    position_of = (lambda grid: base(grid)[0])
    correction, report = _run(_Problem(position_of, state, gp.n_dims, 3, via_points.t, y, obstacles, dtype, device),
                              _Options(clearance, t, n_grid, gp.time_range, max_iterations, margin,
                                       max_acceleration_ratio, check_vias))
    report = replace(report, kept_clear="tool point")
    return _finish(ObstacleAdaptedPosePrimitive(base, correction, report), start, on_failure)
