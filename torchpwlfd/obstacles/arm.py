"""Whole-arm obstacle avoidance for joint-space primitives: every link keeps the clearance.

The robot's body is a :class:`~torchpwlfd.obstacles.LinkGeometry` (capsules in the link frames,
fitted to the URDF's collision shapes or given); its signed distance to each obstacle and the
gradient in the joints are :mod:`torchpwlfd.obstacles.arm_distance`.

The adaptation (:func:`adapt_joint`, reached through ``JointMovementPrimitive.adapt(...,
obstacles=...)``) is the method of :mod:`torchpwlfd.obstacles.adaptation` on the `J` joint
outputs: the clearance correction of least RKHS norm orthogonal to every via observation (the
joint via-points, the IK solutions of via-poses and the joint-limit observations of the
obstacle-free adaptation), found by the same iterated QP. Three things differ from the position
case and are handled here:

- the distance is not convex in ``q``: every iteration re-linearises at the current path and the
  final path is checked with the true kinematics on the dense grid (``report.clear``);
- the solver's sideways normals and linearisations are built for unit gradients: distances are
  handed to it in units of half the stretched arm's reach (a joint turned by 1 rad moves a link
  in the middle of the arm about that far), gradients shorter than ``GRADIENT_FLOOR`` lengthened (a closest point on a link the joints
  barely move would ask for a huge step), and a set that ends unsolved tries the other side, then
  half and twice that unit (the iteration of a non-convex problem can diverge; another step length
  often does not). Each attempt is judged by the true kinematics.
- the joint limits: the obstacle-free adaptation keeps them by its limit observations (which the
  correction leaves unchanged); the corrected path is checked on the grid and a set that leaves them
  counts as unsolved (``report.within_limits``), never clamped.

The iterations run on a sub-grid of the check grid (``COARSE_POINTS``, both ends included): the
kinematics of every link at every point is most of an iteration's cost. Nothing is judged there:
each attempt's path is evaluated on the check grid by the true kinematics (the correction is a
kernel expansion, defined at any time) and a set clear on the sub-grid but not between its points
is solved again on the check grid (:mod:`torchpwlfd.obstacles.grids`).

The report is in metres.
"""

from __future__ import annotations

import math
import time
from typing import Any, Sequence

import torch

from torchpwlfd.obstacles.adaptation import (
    ObstacleAdaptedPrimitive,
    ObstacleReport,
    _check_grid,
    _check_number,
    _check_obstacles,
    _check_on_failure,
    _correction_state,
    _Correction,
    _finish,
    _unravel,
)
from torchpwlfd.obstacles.arm_distance import ArmKinematics, _default_geometry, _distances, _rows_of
from torchpwlfd.obstacles.link_geometry import LinkGeometry
from torchpwlfd.obstacles.shapes import Obstacle, _norm
from torchpwlfd.obstacles.grids import _Grids, attempt, ladder
from torchpwlfd.obstacles.solver import _acceleration_ratio, _term_magnitude

__all__ = ["adapt_joint", "ObstacleAdaptedJointPrimitive", "ArmObstacleReport"]

GRADIENT_FLOOR = 0.5  # solver units per rad: see the module docstring


# --------------------------------------------------------------------------- the solver's view
class _ArmGroups:
    """The obstacles as the clearance solver sees them: ``signed_distance(q (A, T, J), rows)`` ->
    `(A, O, T)`, `(A, O, T, J)` in units of ``1 / scale`` metres, ``overlap(gap)``, ``count``."""

    def __init__(self, kin: ArmKinematics, obstacles: list[Obstacle], batch: torch.Size, clearance: float):
        self.kin, self.obstacles = kin, [o.expand_flat(batch) for o in obstacles]
        self.n, self.count = math.prod(batch), len(obstacles)
        self.scale = 1.0
        # capsules farther than this (m) need no exact distance: no constraint, no violation
        self.cutoff = 2.0 * clearance + 0.05

    def true_distances(self, q: torch.Tensor, rows: torch.Tensor | None = None, gradient: bool = True):
        """Exact distances (m) where closer than ``cutoff``, lower bounds beyond (see :func:`_near_segments`);
        the gradients only if ``gradient`` (else None)."""
        return _distances(self.kin, [_rows_of(o, rows) for o in self.obstacles], q, self.cutoff, gradient)

    def signed_distance(self, q: torch.Tensor, rows: torch.Tensor | None = None):
        phi, grad, _ = self.true_distances(q, rows)
        grad = self.scale * grad
        # see the module docstring: one iteration moves at most 1 / GRADIENT_FLOOR times the missing distance
        norm = grad.norm(dim=-1, keepdim=True)
        grad = torch.where(norm > 0, grad * (norm.clamp_min(GRADIENT_FLOOR) / norm.clamp_min(1e-300)), grad)
        return self.scale * phi, grad

    def overlap(self, gap: float) -> torch.Tensor:
        """`(N, O, O)`: obstacles whose bounding spheres are closer than ``gap`` (solver units)."""
        out = torch.zeros((self.n, self.count, self.count), dtype=torch.bool, device=self.kin.radius.device)
        if self.count > 1:
            centre, radius = zip(*(o.bounding_sphere() for o in self.obstacles))
            centre, radius = torch.stack(centre, 1), torch.stack(radius, 1)
            dist = _norm(centre.unsqueeze(2) - centre.unsqueeze(1))
            close = dist < radius.unsqueeze(2) + radius.unsqueeze(1) + gap / self.scale
            out = close & ~torch.eye(self.count, dtype=torch.bool, device=close.device)
        return out

    def reach_scale(self, rest: torch.Tensor) -> float:
        """2 / the stretched arm's reach (m): the largest, over capsule ends, of the chain of joint
        origins from the first joint to the end's link (each origin fixed in the frame before it,
        so these lengths are the same at every posture, ``rest (J,)`` included) plus the end's
        distance from its link's joint. Mid-arm, where an obstacle meets the body, a joint turned
        by 1 rad moves a link by about half that: the gradients the solver sees are then about
        unit. A property of the arm, not of the scene or of a posture (the reach at a posture
        differs more than twofold between a stretched and a folded rest posture), so every set of
        a batch is solved as it would be alone."""
        a, b, _, o = self.kin.capsules(rest.reshape(1, -1))
        ends, origins = torch.cat([a, b], 1)[0], o[0]  # (2E, 3), (Jc, 3): the chain joints, mimic ones included
        # chain[i]: the length of the chain of origins from joint 0 to joint i
        chain = torch.cat([origins.new_zeros(1), (origins[1:] - origins[:-1]).norm(dim=-1).cumsum(0)])
        attach = self.kin.attach.repeat(2)  # (2E,) 0: the base, i + 1: joint i
        joint = (attach - 1).clamp_min(0)
        from_joint = (ends - origins[joint]).norm(dim=-1)
        along = torch.where(attach > 0, chain[joint] + from_joint, (ends - origins[0]).norm(dim=-1))
        reach = float(along.max())
        return 2.0 / reach if reach > 0 else 1.0


# --------------------------------------------------------------------------- report and result
class ArmObstacleReport(ObstacleReport):
    """:class:`~torchpwlfd.obstacles.ObstacleReport` of a whole-arm adaptation (distances in m,
    from the true kinematics of the final path on the check grid; ``min_clearance`` is exact below
    ``2 x clearance + 5 cm`` and a lower bound beyond, where no capsule is near), plus:

    Attributes:
        within_limits: `(*B,)` bool, every joint inside its limits on the grid (``solved`` needs it).
        closest_link: `(*B,)` the capsule (index into ``result.link_geometry.links``) that comes
            closest to an obstacle on the final path.
    """

    def __init__(self, *, within_limits: torch.Tensor, closest_link: torch.Tensor, **fields: Any):
        super().__init__(**{"kept_clear": "arm", **fields})
        self.within_limits = within_limits
        self.closest_link = closest_link


class ObstacleAdaptedJointPrimitive(ObstacleAdaptedPrimitive):
    """A joint-space primitive adapted to via-points whose every link keeps ``clearance``: the
    position result's ``f0 + g`` (``adapted(t)``, ``derivative``, ``correction``) on the joints.

    Built by :func:`adapt_joint` (``JointMovementPrimitive.adapt(..., obstacles=...)``).
    ``adapted(t)`` with ``t (T,)`` -> joints `(*B, T, J)`; ``.base`` is the obstacle-free
    :class:`~torchpwlfd.AdaptedJointPrimitive` (its ``via_joints`` are met), ``.report`` an
    :class:`ArmObstacleReport`, ``.link_geometry`` the capsules used.
    """

    arm: Any
    link_geometry: LinkGeometry
    obstacles: list[Obstacle]

    def __init__(self, base: Any, correction: _Correction, report: ArmObstacleReport, arm: Any,
                 geometry: LinkGeometry, obstacles: list[Obstacle]):
        super().__init__(base, correction, report)
        # plain references, not submodules: the arm (an nn.Module) belongs to the caller, so this
        # result's state_dict and .to() stay those of its base and correction
        object.__setattr__(self, "arm", arm)
        object.__setattr__(self, "link_geometry", geometry)
        object.__setattr__(self, "obstacles", obstacles)

    @property
    def via_joints(self) -> torch.Tensor:
        """`(*B, M, J)` the joint via-points met (IK solutions for via-poses)."""
        return self.base.via_joints

    def pose(self, t: Any) -> tuple[torch.Tensor, torch.Tensor]:
        """Forward kinematics of the adapted joints: tool `(*B, T, 3)` m and `(*B, T, 4)` xyzw."""
        return self.arm.forward_kinematics(self(t))


# --------------------------------------------------------------------------- entry point
def _check_vias_clear(kin, groups: _ArmGroups, via_joints, times, clearance, batch) -> None:
    """Raise when the arm at a via-point (rows of ``via_joints (N, M, J)`` without NaN) is inside an
    obstacle or closer than ``clearance``."""
    complete = ~torch.isnan(via_joints).any(-1)
    if via_joints.shape[1] == 0 or not bool(complete.any()) or not groups.count:
        return
    phi, _, link = groups.true_distances(torch.nan_to_num(via_joints), gradient=False)  # (N, O, M)
    bad = (phi < clearance) & complete.unsqueeze(1)
    if not bool(bad.any()):
        return
    n, o, m = (int(v) for v in torch.nonzero(bad)[0])
    flat_t = times.reshape(-1, times.shape[-1])
    where = f"the arm at via-point {m} (t = {float(flat_t[min(n, flat_t.shape[0] - 1), m]):.4g} s)"
    if len(batch):
        where += f" of set {_unravel(n, batch)}"
    name, value = kin.links[int(link[n, o, m])], float(phi[n, o, m])
    if value < 0:
        raise ValueError(f"{where}: link {name} lies inside obstacles[{o}] (signed distance {value:.4g} m); move one of them")
    raise ValueError(f"{where}: link {name} is {value:.4g} m from obstacles[{o}], closer than clearance {clearance:.4g} m; "
                     "no path through it can keep the clearance")


_ATTEMPTS = ((1.0, False), (1.0, True), (0.5, False), (0.5, True), (2.0, False), (2.0, True))  # (unit x, flip)
COARSE_POINTS = 200  # points of the iteration grid (see torchpwlfd.obstacles.grids)


def _judge(groups, x: torch.Tensor, rows: torch.Tensor, x0, clearance, max_ratio, lower, upper):
    """``ok (A,)``, ``tame (A,)`` (smooth and inside the limits), the distances (m) and closest
    links `(A, O, T)` of the paths ``x (A, T, J)`` of the sets ``rows`` on the check grid, by the
    true kinematics."""
    phi, _, link = groups.true_distances(x, rows, gradient=False)
    phi_min = phi.reshape(phi.shape[0], -1).amin(-1) if phi.shape[1] else x.new_full((x.shape[0],), math.inf)
    inside = ((x >= lower) & (x <= upper)).reshape(x.shape[0], -1).all(-1)
    tame = (_acceleration_ratio(x, x0.index_select(0, rows)) <= max_ratio) & inside
    return (phi_min >= clearance) & tame, tame, phi, link


def _attempt(grids: _Grids, solver, groups, clearance, target, max_iterations, tol, sets, multiple, flip, max_ratio,
             lower, upper, unit):
    """One attempt of the module docstring's ladder (:func:`~torchpwlfd.obstacles.grids.attempt`),
    at ``multiple`` times the distance unit: the solution, ``ok (A,)``, distances and links `(A, O, T)`."""
    groups.scale = s = multiple * unit

    def solve(on, rows):
        return on.solve(groups, s * clearance, s * target, max_iterations, tol, sets=rows, flip=flip)

    def judge(x, rows):
        ok, tame, phi, link = _judge(groups, x, rows, grids.x0, clearance, max_ratio, lower, upper)
        phi_min = phi.reshape(phi.shape[0], -1).amin(-1) if phi.shape[1] else x.new_full((x.shape[0],), math.inf)
        return ok, tame, phi_min, (phi, link)

    return attempt(grids, solver, sets, solve, judge, s * clearance)


def _solve(grids: _Grids, groups, clearance, target, max_iterations, tol, max_ratio, lower, upper, unit):
    """The attempts of the module docstring on the coarse grid, then (for the sets still unsolved)
    on the check grid, each on the sets still unsolved and judged in metres on the check grid: the
    solution (``x`` on the check grid) and its distances and links `(N, O, T)`."""
    solvers = [grids.iterate] if grids.iterate is grids.check else [grids.iterate, grids.check]
    steps = [(solver, multiple, flip) for solver in solvers for multiple, flip in _ATTEMPTS]

    def run(step, sets):
        solver, multiple, flip = step
        return _attempt(grids, solver, groups, clearance, target, max_iterations, tol, sets, multiple, flip,
                        max_ratio, lower, upper, unit)

    solution, (phi, link), _ = ladder(grids, steps, run)
    return solution, phi, link


def _report(solver, solution, phi, link, x0, clearance, max_ratio, lower, upper, batch) -> ArmObstacleReport:
    """The report of the final path ``solution.x (N, T, J)`` from its check distances ``phi, link (N, O, T)``."""
    if phi.shape[1]:
        flat = phi.reshape(phi.shape[0], -1)
        min_clearance, where = flat.min(-1)
        closest = link.reshape(link.shape[0], -1).gather(1, where.unsqueeze(-1)).squeeze(-1)
    else:
        min_clearance = x0.new_full((x0.shape[0],), math.inf)
        closest = torch.zeros(x0.shape[0], dtype=torch.long, device=x0.device)
    inside = ((solution.x >= lower) & (solution.x <= upper)).reshape(x0.shape[0], -1).all(-1)
    ratio = _acceleration_ratio(solution.x, x0)
    clear, smooth = min_clearance >= clearance, ratio <= max_ratio
    shape = (lambda v: v.reshape(batch))
    return ArmObstacleReport(
        solved=shape(clear & smooth & inside), clear=shape(clear), smooth=shape(smooth),
        min_clearance=shape(min_clearance), penetration=shape((clearance - min_clearance).clamp_min(0)),
        iterations=shape(solution.iterations), n_constraints=shape(solution.n_constraints),
        max_acceleration_ratio=shape(ratio), term_magnitude=shape(_term_magnitude(solver, solution)),
        clearance=clearance, time_s=0.0, within_limits=shape(inside), closest_link=shape(closest))


def adapt_joint(model: Any, via_points: Any, obstacles: Obstacle | Sequence[Obstacle], clearance: float, *,
                link_geometry: LinkGeometry | None = None, t: Any = None, n_grid: int = 1000,
                max_iterations: int = 20, margin: float = 0.05, max_acceleration_ratio: float = 5.0,
                on_failure: str = "raise", base: Any = None, check_vias: bool = True,
                **adapt_options: Any) -> ObstacleAdaptedJointPrimitive:
    """Adapt a joint-space primitive so that every link of the arm keeps ``clearance`` from obstacles.

    See the module docstring for the method. The via-points (joint via-points, or via-poses solved by
    IK as in :meth:`~torchpwlfd.JointMovementPrimitive.adapt`) are met exactly, the joint limits kept.

    Args:
        model: a fitted :class:`~torchpwlfd.JointMovementPrimitive`.
        via_points: :class:`~torchpwlfd.ViaPoints` (joints) or :class:`~torchpwlfd.PoseViaPoints` (tool).
        obstacles: 3-D obstacles (or a sequence), batch dims broadcasting to the via-point batch `*B`.
        clearance: m, required signed distance between every capsule and every obstacle, >= 0.
        link_geometry: the arm's capsules; default fitted to the URDF (:meth:`LinkGeometry.of_arm`).
        t: `(T,)` the check grid; default ``n_grid`` points over the demonstrated range.
        n_grid, max_iterations, margin, max_acceleration_ratio, on_failure, check_vias: as in
            :func:`torchpwlfd.obstacles.adapt`.
        base: the obstacle-free ``model.adapt(via_points, ...)`` if already computed.
        **adapt_options: passed to ``model.adapt`` (``kernel``, ``extrapolate``, ``jitter``,
            ``limit_margin``, ``max_limit_iterations``,
            ``ik_options``).

    Returns:
        :class:`ObstacleAdaptedJointPrimitive`: ``result(t)`` `(*B, T, J)`, ``result.report``.

    Raises:
        ValueError: the arm at a via-point inside an obstacle or within ``clearance`` (naming the
            via-point, the link and the obstacle); bad numbers; the errors of ``model.adapt``.
        ObstacleAvoidanceError: no clear path within ``max_iterations`` (``on_failure="raise"``).
    """
    start = time.perf_counter()
    _check_on_failure(on_failure)
    clearance, margin = _check_number(clearance, "clearance"), _check_number(margin, "margin")
    if not (isinstance(max_acceleration_ratio, (int, float)) and max_acceleration_ratio > 0):
        raise ValueError(f"max_acceleration_ratio must be a positive number (inf allowed), got {max_acceleration_ratio!r}")
    if isinstance(max_iterations, bool) or not isinstance(max_iterations, int) or max_iterations < 0:
        raise ValueError(f"max_iterations must be a non-negative int, got {max_iterations!r}")
    base = model.adapt(via_points, **adapt_options) if base is None else base
    arm, dtype = model.arm, model.gp.dtype
    device = model.arm.joint_lower.device
    obstacles = _check_obstacles(obstacles, 3, dtype, device)
    geometry = link_geometry if link_geometry is not None else _default_geometry(arm)
    kin = ArmKinematics.of(arm, geometry, dtype, device)
    grid = _check_grid(t, n_grid, model.time_range, dtype, device)
    x0 = base(grid)  # (*Bv, T, J)
    batch = torch.broadcast_shapes(x0.shape[:-2], *(o.batch_shape for o in obstacles))
    n_set = math.prod(batch)
    lower, upper = model._limits(grid)
    groups = _ArmGroups(kin, obstacles, batch, clearance)
    vias = base.via_joints
    if check_vias and vias is not None:
        _check_vias_clear(kin, groups, vias.expand(*batch, *vias.shape[-2:]).reshape(n_set, *vias.shape[-2:]),
                          base.joint_via_points.t, clearance, batch)
    x0 = x0.expand(*batch, *x0.shape[-2:]).reshape(n_set, *x0.shape[-2:])
    unit = groups.reach_scale(arm.rest_posture.to(dtype))
    grids = _Grids(_correction_state(base.adapted), grid, x0, batch, arm.n_joints, COARSE_POINTS)
    extent = float((x0.amax(1) - x0.amin(1)).norm(dim=-1).max()) if n_set else 1.0
    # as in adapt: 1e-9 of the joints' extent (rad) is far below any clearance and above the QP's rounding
    tol = 1e-9 * max(extent, 1e-300)
    solution, phi, link = _solve(grids, groups, clearance, clearance * (1.0 + margin), max_iterations, tol,
                                 max_acceleration_ratio, lower, upper, unit)
    report = _report(grids.iterate, solution, phi, link, x0, clearance, max_acceleration_ratio, lower, upper, batch)
    correction = _Correction(grids.iterate, solution, batch, arm.n_joints, path_grid=(grids.grid, grids.x0))
    return _finish(ObstacleAdaptedJointPrimitive(base, correction, report, arm, geometry, obstacles), start, on_failure)
