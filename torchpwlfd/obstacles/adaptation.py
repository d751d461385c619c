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
dense grid, add the deepest penetration of every violated obstacle as a constraint (its normal
the signed-distance gradient, made perpendicular to the direction of travel so the path moves
sideways, not backwards), re-linearise all constraints at the current path, re-solve; stop when
the grid is clear or the iteration budget is spent. Every shape is convex, so a linearised
constraint that holds implies the true one at that time.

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
from dataclasses import dataclass
from typing import Any, Sequence

import torch
from torch import nn

from torchpwlfd._validation import as_float_tensor, check_times
from torchpwlfd.obstacles.qp import nonnegative_qp
from torchpwlfd.obstacles.shapes import Obstacle, _norm, _perpendicular

__all__ = ["adapt", "adapt_pose", "ObstacleAdaptedPrimitive", "ObstacleAdaptedPosePrimitive", "ObstacleReport",
           "ObstacleAvoidanceError"]


# --------------------------------------------------------------------------- the core's internals
@dataclass
class _CorrectionState:
    """What the clearance correction needs from an obstacle-free adaptation."""

    kernel: Any  # k_c(t1, t2, order1, order2) -> (*batch, D, n1, n2), standardised units
    times: torch.Tensor  # (*Bt, K) via observation times
    orders: Any  # int or (K,) derivative orders
    active: torch.Tensor  # (*B, D, K)
    chol: torch.Tensor  # (*, D, K, K) Cholesky factor of the masked via Gram matrix
    y_scale: torch.Tensor  # (D,)


def _correction_state(adapted) -> _CorrectionState:
    """The one access to :class:`torchpwlfd.pathwise.AdaptedPrimitive` internals (the correction
    kernel, the via observations and their Gram factor), to be re-pointed when pathwise moves."""
    obs = adapted.obs
    return _CorrectionState(adapted.kc, obs.times, obs.order_arg, obs.active, adapted._chol, adapted.model.y_scale)


# --------------------------------------------------------------------------- report and errors
@dataclass
class ObstacleReport:
    """How the obstacle-aware adaptation went, per via-point/obstacle set `(*B,)`.

    Attributes:
        solved: `(*B,)` bool: ``clear`` and ``smooth``.
        clear: `(*B,)` bool, the clearance holds on every point of the check grid.
        smooth: `(*B,)` bool, ``max_acceleration_ratio`` within the bound asked for (a clear path
            that swings far away to get there is no solution either).
        min_clearance: `(*B,)` smallest signed distance to any obstacle on the grid (data units).
        penetration: `(*B,)` ``max(clearance - min_clearance, 0)``: how much clearance is missing.
        iterations: `(*B,)` re-linearisations used (0: the obstacle-free path was clear).
        n_constraints: `(*B,)` clearance constraints in the final QP.
        max_acceleration_ratio: `(*B,)` largest acceleration on the grid over that of the
            obstacle-free adaptation (second differences; 1 where nothing changed).
        term_magnitude: `(*B,)` sum of the absolute terms of the correction's kernel expansion
            (data units): the correction is a sum of terms this large that cancel at the
            via-points, so they are met to ``eps x term_magnitude`` beyond the obstacle-free accuracy.
        clearance: the required clearance.
        time_s: wall time of the whole call (obstacle-free adaptation included), seconds.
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

    @property
    def all_solved(self) -> bool:
        return bool(self.solved.all())

    def summary(self) -> str:
        n = self.solved.numel()
        return (f"{int(self.solved.sum())}/{n} solved ({int(self.clear.sum())} clear, {int(self.smooth.sum())} smooth), min clearance {float(self.min_clearance.min()):.4g} "
                f"(required {self.clearance:.4g}), worst penetration {float(self.penetration.max()):.4g}, "
                f"iterations <= {int(self.iterations.max()) if n else 0}, {1e3 * self.time_s:.2f} ms")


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
        out.append(o.to(dtype=dtype, device=device))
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


# --------------------------------------------------------------------------- obstacle groups
class _Obstacles:
    """The obstacles broadcast to the flat batch `(N,)` and stacked per type, for one signed
    distance evaluation per type: `(N, O, T)` values, `(N, O, T, P)` gradients, in input order."""

    def __init__(self, obstacles: list[Obstacle], batch: torch.Size):
        by_type: dict[type, list[int]] = {}
        for i, o in enumerate(obstacles):
            by_type.setdefault(type(o), []).append(i)
        self.groups = [(cls, idx, cls.stack([obstacles[i].expand_flat(batch) for i in idx])) for cls, idx in by_type.items()]
        order = [i for _, idx, _ in self.groups for i in idx]
        device = obstacles[0].batch_device if obstacles else None
        self.inverse = torch.argsort(torch.tensor(order, dtype=torch.long, device=device)) if order else None
        self.count = len(obstacles)
        self.device = device

    def signed_distance(self, x: torch.Tensor, rows: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``x (A, T, P)`` of sets ``rows (A,)`` (default all) -> `(A, O, T)`, `(A, O, T, P)`."""
        phis, grads = [], []
        for _, _, stacked in self.groups:
            if rows is not None and rows.shape[0] != stacked.batch_shape[0]:
                stacked = type(stacked)._from_fields({k: v.index_select(0, rows) for k, v in stacked._fields().items()})
            phi, grad = stacked.signed_distance(x.unsqueeze(1))  # batch (A, O_t) against (A, 1, T, P)
            phis.append(phi)
            grads.append(grad)
        if len(phis) == 1:
            return phis[0], grads[0]
        inv = self.inverse.to(x.device)
        return torch.cat(phis, 1)[:, inv], torch.cat(grads, 1)[:, inv]

    def overlap(self, gap: float) -> torch.Tensor:
        """`(N, O, O)` bool: bounding spheres closer than ``gap`` (no path fits between them)."""
        parts = [stacked.bounding_sphere() for _, _, stacked in self.groups]
        if not parts:
            return torch.zeros((1, 0, 0), dtype=torch.bool, device=self.device)
        centre = torch.cat([c.expand(-1, -1, c.shape[-1]) if c.dim() == 3 else c for c, _ in parts], 1)
        radius = torch.cat([r for _, r in parts], 1)
        if self.inverse is not None and len(parts) > 1:
            inv = self.inverse.to(centre.device)
            centre, radius = centre[:, inv], radius[:, inv]
        dist = _norm(centre.unsqueeze(2) - centre.unsqueeze(1))
        close = dist < radius.unsqueeze(2) + radius.unsqueeze(1) + gap
        return close & ~torch.eye(self.count, dtype=torch.bool, device=close.device)


# --------------------------------------------------------------------------- the solver
def _flat(x: torch.Tensor, batch: torch.Size, event: int) -> torch.Tensor:
    """``x (*b, *event)`` with ``b`` broadcasting to ``batch`` -> `(1 or N, *event)`."""
    lead = x.shape[:x.dim() - event]
    if len(lead) == 0 or math.prod(lead) == 1:
        return x.reshape(1, *x.shape[x.dim() - event:])
    return x.expand(*batch, *x.shape[x.dim() - event:]).reshape(-1, *x.shape[x.dim() - event:])


@dataclass
class _Solution:
    t_c: torch.Tensor  # (N, C) constraint times
    a: torch.Tensor  # (N, C, P) lam_j n_j (0 for unused slots)
    e: torch.Tensor  # (N, P, K) via weights of the projection
    x: torch.Tensor  # (N, T, P) the final path on the grid
    phi_min: torch.Tensor  # (N,)
    iterations: torch.Tensor  # (N,)
    n_constraints: torch.Tensor  # (N,)


def _clusters(overlap: torch.Tensor) -> torch.Tensor:
    """Clusters of overlapping obstacles `(N, O, O)`: the transitive closure of ``overlap``
    (diagonal included) by log2 O boolean matrix squarings."""
    o_count = overlap.shape[-1]
    reach = overlap | torch.eye(o_count, dtype=torch.bool, device=overlap.device)
    for _ in range(max(1, math.ceil(math.log2(max(o_count, 2))))):
        f = reach.to(torch.float32)  # counts of paths, exact in float32 for O < 2^24
        reach = (f @ f) > 0
    return reach


class _Rows:
    """The sets still iterating (``act``, indices into the flat batch `N`); ``full`` when all are,
    so a single set (the latency case) pays no gathers and scatters."""

    def __init__(self, act: torch.Tensor, n: int):
        self.act, self.full = act, act.shape[0] == n

    def take(self, v: torch.Tensor) -> torch.Tensor:
        """The active rows of ``v (N, ...)`` (``v`` itself when all are active or it is shared)."""
        return v if self.full or v.shape[0] == 1 else v.index_select(0, self.act)

    def put(self, v: torch.Tensor, value: torch.Tensor) -> torch.Tensor:
        """``v`` with its active rows replaced by ``value``."""
        return value if self.full else v.index_copy(0, self.act, value)


class _State:
    """The growing constraint set of :meth:`_ClearanceSolver.solve`, for every set `(N, ...)`:
    grid indices, obstacles, normals, multipliers, the kernel columns `(N, P, T, c)` per
    iteration and ``s^2 kp`` at the constraint times `(N, P, C, C)`."""

    def __init__(self, x0: torch.Tensor, o_count: int):
        n, _, p = x0.shape
        dev = x0.device
        long = dict(dtype=torch.long, device=dev)
        self.x, self.p = x0.clone(), p
        self.idx = torch.zeros((n, 0), **long)
        self.obs = torch.zeros((n, 0), **long)
        self.valid = torch.zeros((n, 0), dtype=torch.bool, device=dev)
        self.free = torch.zeros((n, 0), dtype=torch.bool, device=dev)
        self.normals = x0.new_zeros((n, 0, p))
        self.used = x0.new_zeros((n, 0, p))
        self.lam = x0.new_zeros((n, 0))
        self.kpc = x0.new_zeros((n, p, 0, 0))
        self.blocks: list[tuple[torch.Tensor, torch.Tensor]] = []  # (sets, kernel columns (A, P, T, c))
        self.iterations = torch.zeros(n, **long)
        self.worst = x0.new_full((n, o_count), math.inf)
        self.ref = x0.new_zeros((n, o_count, p))
        self.has_ref = torch.zeros((n, o_count), dtype=torch.bool, device=dev)
        self.slot_ids = None  # set by the solver: obstacle of each of the O k candidate slots

    def grow(self, rows: _Rows, where, ids, new, normals, block):
        """Append constraints ``where (A, c)`` of the active sets (zeros, invalid, for the others)."""
        n = self.x.shape[0]
        c = where.shape[1]

        def pad(v, value):
            if rows.full:
                return torch.cat([v, value], 1)
            out = v.new_zeros((n, c, *v.shape[2:])) if v.dim() > 2 else v.new_zeros((n, c))
            return torch.cat([v, rows.put(out, value)], 1)

        self.idx, self.obs = pad(self.idx, where), pad(self.obs, ids)
        self.valid, self.free = pad(self.valid, new), pad(self.free, torch.zeros_like(new))
        self.normals = pad(self.normals, normals)
        self.used = pad(self.used, torch.zeros_like(normals))
        self.lam = pad(self.lam, torch.zeros_like(where, dtype=self.lam.dtype))
        # kept for the sets that computed it only: the active sets only shrink, so later ones are a subset
        self.blocks.append((rows.act, block))
        # kp between the new and all constraints (symmetric): the new block at every constraint time
        idx = rows.take(self.idx)
        cross = block.gather(2, idx[:, None, :, None].expand(idx.shape[0], self.p, idx.shape[1], c))  # (A, P, C, c)
        n_old = self.kpc.shape[-1]
        grown = torch.cat([torch.cat([rows.take(self.kpc), cross[:, :, :n_old]], -1), cross.transpose(-1, -2)], -2)
        if not rows.full:
            padded = self.kpc.new_zeros((n, self.p, n_old + c, n_old + c))
            padded[:, :, :n_old, :n_old] = self.kpc
            grown = rows.put(padded, grown)
        self.kpc = grown

    def correction(self, rows: _Rows, weights):
        """``sum_j s^2 kp(grid, t_j) w_j`` `(A, T, P)` for the active sets and weights `(A, C, P)`."""
        g, start = 0, 0
        for act, b in self.blocks:
            width = b.shape[-1]
            if act.shape[0] != rows.act.shape[0]:
                b = b.index_select(0, torch.searchsorted(act, rows.act))
            g = g + torch.einsum("nptc,ncp->ntp", b, weights[:, start:start + width])
            start += width
        return g


class _ClearanceSolver:
    """The iterative QP of the module docstring on the flat batch `N` (position dims ``:P``)."""

    def __init__(self, state: _CorrectionState, grid: torch.Tensor, x0: torch.Tensor, batch: torch.Size, p: int):
        kc = state.kernel
        self.kc, self.grid, self.x0, self.p, self.state = kc, grid, x0, p, state
        self.per_obstacle = 2  # violated local minima added per obstacle and iteration
        self.s2 = state.y_scale[:p].pow(2)  # (P,)
        self.times = _flat(state.times, batch, 1)  # (1|N, K)
        active = _flat(state.active, batch, 2)[:, :p]  # (1|N, P, K)
        cross = kc(self.times, grid, state.orders, 0)[:, :p]  # (1|N, P, K, T): k(V, grid)
        self.cross = torch.where(active.unsqueeze(-1), cross, torch.zeros_like(cross))
        chol = _flat(state.chol, batch, 3)[:, :p]  # (1|N, P, K, K)
        self.z = torch.cholesky_solve(self.cross, chol)  # G^-1 k(V, grid)
        self.cross_t = self.cross.transpose(-1, -2)  # (1|N, P, T, K)

    def columns(self, idx: torch.Tensor, rows: _Rows) -> torch.Tensor:
        """``s_d^2 kp_d(grid, grid[idx])`` `(A, P, T, O)` for grid indices ``idx (A, O)`` of the active sets."""
        k = self.kc(self.grid, self.grid[idx], 0, 0)[:, :self.p]  # (A, P, T, O)
        z = self._z_at(idx, rows)  # (A, P, K, O)
        return (k - rows.take(self.cross_t) @ z) * self.s2[:, None, None]

    def _z_at(self, idx: torch.Tensor, rows: _Rows | None = None) -> torch.Tensor:
        n = idx.shape[0]
        z = self.z if rows is None else rows.take(self.z)
        z = z.expand(n, *z.shape[1:]) if z.shape[0] == 1 else z
        return z.gather(-1, idx[:, None, None, :].expand(n, z.shape[1], z.shape[2], idx.shape[1]))

    def _sideways(self, x, where, grad, ref, has_ref, new, overlap, k):  # overlap: the clusters
        """Unit normals `(N, O, P)` of new constraints at grid indices ``where (N, O)``: sideways
        (perpendicular to the direction of travel, so the path goes around, not back), on one side
        per obstacle (its reference direction ``ref``, set at its first constraint) and one side
        per cluster of overlapping obstacles (a path between two overlapping obstacles would have
        to be on both sides of them at once)."""
        n_set, slots, p = grad.shape
        o_count = slots // k
        t_len = x.shape[1]
        gather = (lambda i: x.gather(1, i.unsqueeze(-1).expand(*i.shape, p)))
        v = gather((where + 1).clamp_max(t_len - 1)) - gather((where - 1).clamp_min(0))
        v_norm = _norm(v).unsqueeze(-1)
        unit_v = v / torch.where(v_norm > 0, v_norm, torch.ones_like(v_norm))
        if p == 2:
            side = torch.stack([-unit_v[..., 1], unit_v[..., 0]], -1)
            cand = side * torch.where((grad * side).sum(-1, keepdim=True) < 0, -1.0, 1.0).to(x.dtype)
        else:
            across = grad - (grad * unit_v).sum(-1, keepdim=True) * unit_v
            a_norm = _norm(across).unsqueeze(-1)
            # a gradient (nearly) along the path: the path runs through the centre or the axis
            cand = torch.where(a_norm > 0.1, across / a_norm.clamp_min(1e-300), _perpendicular(unit_v))
        # an obstacle's first side: the candidate of its deepest new constraint (slot 0 of its k)
        deepest = cand.reshape(n_set, o_count, k, p)[:, :, 0]
        new_o = new.reshape(n_set, o_count, k).any(-1)
        own = torch.where(has_ref.unsqueeze(-1), ref, deepest)
        # each cluster (``reach``: see :func:`_clusters`) takes the side of its leader, the
        # lowest-index member that has a side already, else the lowest-index member new now
        reach = overlap
        index = torch.arange(o_count, device=x.device, dtype=x.dtype)
        score = torch.where(has_ref, 2 * o_count - index, torch.where(new_o, o_count - index, torch.full_like(index, -1.0)))
        leader = torch.where(reach, score.unsqueeze(1), torch.full_like(reach, -math.inf, dtype=x.dtype)).argmax(-1)
        inherited = own.gather(1, leader.unsqueeze(-1).expand(n_set, o_count, p))
        first = new_o & ~has_ref
        ref = torch.where(first.unsqueeze(-1), inherited, ref)
        has_ref = has_ref | new_o
        ref_slots = ref.repeat_interleave(k, dim=1)  # (N, O K, P)
        if p == 2:
            n = side * torch.where((side * ref_slots).sum(-1, keepdim=True) < 0, -1.0, 1.0).to(x.dtype)
        else:
            n = cand * torch.where((cand * ref_slots).sum(-1, keepdim=True) < 0, -1.0, 1.0).to(x.dtype)
        return n, ref, has_ref

    def solve(self, groups: "_Obstacles", clearance: float, target: float, max_iterations: int, tol: float) -> _Solution:
        """The iteration of the module docstring. Sets that are clear stop (they keep the solution
        they would have alone) and later iterations work on the others only (``act``)."""
        x0 = self.x0
        n_set, t_len, p = x0.shape
        o_count = groups.count
        dev = x0.device
        st = _State(x0, o_count)
        k = min(self.per_obstacle, t_len)
        st.slot_ids = torch.arange(o_count, device=dev).repeat_interleave(k).unsqueeze(0)  # (1, O k)
        act = torch.arange(n_set, device=dev)
        overlap_all = _clusters(groups.overlap(2 * target))  # (N|1, O, O)
        rows = _Rows(act, n_set)
        for it in range(max_iterations + 1):
            xa = rows.take(st.x)
            phi, grad = groups.signed_distance(xa, None if rows.full else act)  # (A, O, T), (A, O, T, P)
            worst = phi.amin(-1)  # (A, O)
            st.worst = rows.put(st.worst, worst)
            violated = worst < clearance
            going = violated.any(-1)
            if it == max_iterations or not bool(going.any()):
                break
            if not bool(going.all()):
                keep_rows = torch.nonzero(going).reshape(-1)
                act, xa, phi, grad = act[keep_rows], xa[keep_rows], phi[keep_rows], grad[keep_rows]
                rows = _Rows(act, n_set)
            st.iterations.index_add_(0, act, torch.ones_like(act))
            where, new = self._new_constraints(phi, clearance, k, st, rows)
            lin = st.slot_ids[:1].expand(act.shape[0], -1) * t_len + where
            new_grad = grad.reshape(act.shape[0], -1, p).gather(1, lin.unsqueeze(-1).expand(*lin.shape, p))
            new_normals, ref, has_ref = self._sideways(xa, where, new_grad, rows.take(st.ref), rows.take(st.has_ref),
                                                       new, rows.take(overlap_all), k)
            st.ref, st.has_ref = rows.put(st.ref, ref), rows.put(st.has_ref, has_ref)
            # only slots that some set uses (all of them for one set) enter the QP
            keep = torch.nonzero(new.any(0)).reshape(-1)
            where, new, new_normals = where[:, keep], new[:, keep], new_normals[:, keep]
            ids = st.slot_ids[:1, keep].expand(act.shape[0], -1)
            st.grow(rows, where, ids, new, new_normals, self.columns(where, rows))
            take = rows.take
            lam, free, used = self._qp(take(st.kpc), xa, take(x0), take(st.idx), take(st.obs), phi, grad,
                                       take(st.normals), take(st.valid), take(st.free), target, tol)
            st.lam, st.free, st.used = rows.put(st.lam, lam), rows.put(st.free, free), rows.put(st.used, used)
            st.x = rows.put(st.x, take(x0) + st.correction(rows, lam.unsqueeze(-1) * used))
        a = st.lam.unsqueeze(-1) * st.used * st.valid.unsqueeze(-1)
        e = torch.einsum("npkc,ncp->npk", self._z_at(st.idx), a) if st.idx.shape[1] else \
            x0.new_zeros((n_set, p, self.times.shape[-1]))
        phi_min = st.worst.amin(-1) if o_count else x0.new_full((n_set,), math.inf)
        return _Solution(self.grid[st.idx], a, e, st.x, phi_min, st.iterations, st.valid.sum(-1))

    def _new_constraints(self, phi, clearance, k, st, rows):
        """Every violated local minimum of each obstacle's distance along the path (up to ``k``, the
        deepest first) that is not a constraint yet: grid indices `(A, O k)` and which are new."""
        # a push at one minimum leaves the shoulders beside it for the next iteration, so taking
        # them together saves iterations
        left = torch.cat([phi[..., :1], phi[..., :-1]], -1)
        right = torch.cat([phi[..., 1:], phi[..., -1:]], -1)
        minimum = (phi < clearance) & (phi <= left) & (phi <= right)
        depth, where = torch.where(minimum, phi, torch.full_like(phi, math.inf)).topk(k, dim=-1, largest=False)
        n_act = phi.shape[0]
        where, depth = where.reshape(n_act, -1), depth.reshape(n_act, -1)  # (A, O k)
        idx, obs, valid = rows.take(st.idx), rows.take(st.obs), rows.take(st.valid)
        # a deepest point that is a constraint already was not cleared by rounding: not twice
        seen = ((idx.unsqueeze(1) == where.unsqueeze(-1)) & (obs.unsqueeze(1) == st.slot_ids[:1].unsqueeze(-1))
                & valid.unsqueeze(1)).any(-1)
        return where, torch.isfinite(depth) & ~seen

    def _qp(self, rows, x, x0, idx_all, obs_all, phi, grad, normals, valid, free, target, tol):
        """Re-linearise every constraint along its (fixed) normal at the current path and solve the
        dual; ``rows (N, P, C, C)`` is ``s^2 kp`` at the constraint times."""
        n_set, p, c, _ = rows.shape
        t_len = x.shape[1]
        gather = (lambda v: v.gather(1, idx_all.unsqueeze(-1).expand(n_set, c, p)))
        x_c, x0_c = gather(x), gather(x0)
        lin = obs_all * t_len + idx_all
        phi_c = phi.reshape(n_set, -1).gather(1, lin)
        grad_c = grad.reshape(n_set, -1, p).gather(1, lin.unsqueeze(-1).expand(n_set, c, p))
        # Where the path is clear of the constraint's obstacle, or its gradient agrees with the
        # chosen side, the constraint is the signed distance linearised at the current path,
        # grad . (x - x_k) >= target - phi(x_k): a lower bound (convexity), so it holds for the
        # true distance too, whatever the other constraints do to the path. A point still inside
        # on the far side of a centre keeps its sideways normal (the linearisation would push it
        # back through the obstacle) with the slope phi(x + delta n) ~ phi(x) + delta max(grad . n, 1/2),
        # so each iteration moves it at least twice its missing clearance towards the chosen side.
        along = (grad_c * normals).sum(-1, keepdim=True)
        use_grad = (phi_c.unsqueeze(-1) >= target) | (along >= 0.5)
        used = torch.where(use_grad, grad_c, normals)
        slope = torch.where(use_grad.squeeze(-1), torch.ones_like(phi_c), along.squeeze(-1).clamp_min(0.5))
        q = torch.einsum("npij,nip,njp->nij", rows, used, used)
        r = (used * (x_c - x0_c)).sum(-1) + (target - phi_c) / slope
        r = torch.where(valid, r, torch.zeros_like(r))
        lam, free = nonnegative_qp(q, r, valid, free, tol=tol)
        return lam, free, used


def _term_magnitude(solver: _ClearanceSolver, solution: _Solution) -> torch.Tensor:
    """``max_d s_d^2 k_d(0) (sum_j |a_jd| + sum_o |e_od|)``: `(N,)` (see :class:`ObstacleReport`)."""
    k0 = solver.kc.diag(solver.grid[:1], 0)[..., :solver.p, 0]  # (P,) prior variance, standardised
    total = solution.a.abs().sum(1) + solution.e.abs().sum(-1)  # (N, P)
    return (total * k0 * solver.s2).amax(-1)


def _acceleration_ratio(x: torch.Tensor, x0: torch.Tensor) -> torch.Tensor:
    """Largest second difference of ``x (N, T, P)`` over that of ``x0``: `(N,)`."""
    acc = lambda y: _norm(y[:, 2:] - 2 * y[:, 1:-1] + y[:, :-2]).amax(-1)
    base = acc(x0)
    return acc(x) / torch.where(base > 0, base, torch.ones_like(base))


# --------------------------------------------------------------------------- public results
class _Correction(nn.Module):
    """The clearance correction ``g`` on any grid (shared by the position and pose results)."""

    def __init__(self, solver: _ClearanceSolver, solution: _Solution, batch: torch.Size, n_dims: int):
        super().__init__()
        self.__dict__.update(kc=solver.kc, state=solver.state, p=solver.p, s2=solver.s2, vias_t=solver.times,
                             solution=solution, batch_shape=batch, n_dims=n_dims)

    def data(self, t: torch.Tensor, order: int = 0) -> torch.Tensor:
        """``d^order g / dt^order`` in data units on ``t (T,)``: `(*B, T, D)` (zero beyond the position dims)."""
        sol = self.solution
        k_c = self.kc(t, sol.t_c, order, 0)[:, :self.p]  # (N, P, T, C)
        k_v = self.kc(t, self.vias_t, order, self.state.orders)[:, :self.p]  # (1|N, P, T, K)
        g = torch.einsum("nptc,ncp->ntp", k_c, sol.a) - torch.einsum("nptk,npk->ntp", k_v, sol.e)
        g = g * self.s2
        if self.n_dims > self.p:
            g = torch.cat([g, g.new_zeros((*g.shape[:-1], self.n_dims - self.p))], -1)
        return g.reshape(*self.batch_shape, t.shape[0], self.n_dims)


class ObstacleAdaptedPrimitive(nn.Module):
    """A position primitive adapted to via-points and kept ``clearance`` away from obstacles.

    Built by :func:`adapt`. ``adapted(t)`` with ``t (T,)`` returns `(*B, T, D)` (``*B`` the
    broadcast of the via-point and obstacle batches); ``.base`` is the obstacle-free
    :class:`~torchpwlfd.pathwise.AdaptedPrimitive`, ``.report`` an :class:`ObstacleReport`.
    """

    def __init__(self, base: Any, correction: _Correction, report: ObstacleReport):
        super().__init__()
        self.__dict__.update(base=base, report=report, _correction=correction)

    @property
    def batch_shape(self) -> torch.Size:
        return self._correction.batch_shape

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


class ObstacleAdaptedPosePrimitive(nn.Module):
    """A pose primitive whose tool position keeps ``clearance`` from obstacles (orientation as
    the obstacle-free adaptation). ``adapted(t)`` -> position `(*B, T, 3)`, quaternion `(*B, T, 4)`."""

    def __init__(self, base: Any, correction: _Correction, report: ObstacleReport):
        super().__init__()
        self.__dict__.update(base=base, report=report, _correction=correction)

    @property
    def batch_shape(self) -> torch.Size:
        return self._correction.batch_shape

    def forward(self, t: Any) -> tuple[torch.Tensor, torch.Tensor]:
        t_in = as_float_tensor(t, "t")
        ts = t_in.to(self._correction.s2.dtype)
        position, quaternion = self.base(ts)
        g = self._correction.data(ts)[..., :3]
        position = position + g
        quaternion = quaternion.expand(*position.shape[:-1], 4)
        return position.to(t_in.dtype), quaternion.to(t_in.dtype)


# --------------------------------------------------------------------------- entry points
def _run(base_traj, state, n_dims, p, vias_t, via_points, obstacles, clearance, t, n_grid, time_range,
         max_iterations, margin, max_acceleration_ratio, check_vias, dtype, device):
    """Shared steps of :func:`adapt` and :func:`adapt_pose`; returns ``(correction, report)``."""
    clearance = _check_number(clearance, "clearance")
    margin = _check_number(margin, "margin")
    if not (isinstance(max_acceleration_ratio, (int, float)) and not isinstance(max_acceleration_ratio, bool)
            and max_acceleration_ratio > 0):
        raise ValueError(f"max_acceleration_ratio must be a positive number (inf allowed), got {max_acceleration_ratio!r}")
    if isinstance(max_iterations, bool) or not isinstance(max_iterations, int) or max_iterations < 0:
        raise ValueError(f"max_iterations must be a non-negative int, got {max_iterations!r}")
    obstacles = _check_obstacles(obstacles, p, dtype, device)
    grid = _check_grid(t, n_grid, time_range, dtype, device)
    x0 = base_traj(grid)[..., :p]  # (*Bv, T, P)
    batch = torch.broadcast_shapes(x0.shape[:-2], via_points.shape[:-2], *(o.batch_shape for o in obstacles))
    n_set = math.prod(batch)
    groups = _Obstacles(obstacles, batch)
    if check_vias:
        _check_vias_clear(via_points.to(dtype).expand(*batch, *via_points.shape[-2:]).reshape(n_set, *via_points.shape[-2:]),
                          vias_t, groups, clearance, batch)
    x0 = x0.expand(*batch, *x0.shape[-2:]).reshape(n_set, *x0.shape[-2:])
    solver = _ClearanceSolver(state, grid, x0, batch, p)
    # the solver's tolerances: the data's extent on the grid x eps-level, 1e-9 of it is far
    # below any clearance a user asks for and far above float64 rounding of the QP
    extent = float((x0.amax(1) - x0.amin(1)).norm(dim=-1).max()) if n_set else 1.0
    target = clearance * (1.0 + margin)
    solution = solver.solve(groups, clearance, target, max_iterations, tol=1e-9 * max(extent, clearance, 1e-300))
    ratio = _acceleration_ratio(solution.x, x0).reshape(batch)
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
        term_magnitude=_term_magnitude(solver, solution).reshape(batch),
        clearance=clearance,
        time_s=0.0,
    )
    return _Correction(solver, solution, batch, n_dims), report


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
        max_iterations: most re-linearisations (each adds up to one constraint per obstacle).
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
    _check_on_failure(on_failure)
    if adapt_options.get("n_samples") is not None:
        raise ValueError("n_samples: obstacle-aware adaptation corrects the mean path only")
    adapt_options.pop("n_samples", None)
    base = model.adapt(via_points, **adapt_options) if base is None else base
    state = _correction_state(base)
    d = model.n_dims
    if d not in (2, 3):
        raise ValueError(f"obstacle-aware adaptation needs a 2-D or 3-D position primitive, this one has D = {d}")
    dtype, device = model.train_t.dtype, model.train_t.device
    y = via_points.y if via_points.y is not None else \
        torch.full((*via_points.batch_shape, via_points.n_points, d), float("nan"), dtype=dtype, device=device)
    correction, report = _run(base, state, d, d, via_points.t, y, obstacles, clearance, t, n_grid, model.time_range,
                              max_iterations, margin, max_acceleration_ratio, check_vias, dtype, device)
    return _finish(ObstacleAdaptedPrimitive(base, correction, report), start, on_failure)


def adapt_pose(pose_model: Any, via_points: Any, obstacles: Obstacle | Sequence[Obstacle], clearance: float, *,
               t: Any = None, n_grid: int = 1000, max_iterations: int = 20, margin: float = 0.05,
               max_acceleration_ratio: float = 5.0, on_failure: str = "raise", base: Any = None,
               check_vias: bool = True, **adapt_options: Any) -> ObstacleAdaptedPosePrimitive:
    """Adapt a pose primitive so that its tool position keeps ``clearance`` from 3-D obstacles.

    The same method as :func:`adapt` on the three position outputs of the pose GP; the
    orientation is the obstacle-free adaptation's (via orientations met exactly as before).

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
    _check_on_failure(on_failure)
    if adapt_options.get("n_samples") is not None:
        raise ValueError("n_samples: obstacle-aware adaptation corrects the mean path only")
    adapt_options.pop("n_samples", None)
    base = pose_model.adapt(via_points, **adapt_options) if base is None else base
    gp = pose_model.gp
    state = _correction_state(base.adapted)
    dtype, device = gp.train_t.dtype, gp.train_t.device
    y = via_points.position if via_points.position is not None else \
        torch.full((*via_points.batch_shape, via_points.n_points, 3), float("nan"), dtype=dtype, device=device)
    position_of = (lambda grid: base(grid)[0])
    correction, report = _run(position_of, state, gp.n_dims, 3, via_points.t, y, obstacles, clearance, t, n_grid,
                              gp.time_range, max_iterations, margin, max_acceleration_ratio, check_vias, dtype, device)
    return _finish(ObstacleAdaptedPosePrimitive(base, correction, report), start, on_failure)
