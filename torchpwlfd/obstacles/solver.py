"""The clearance solver behind :mod:`torchpwlfd.obstacles.adaptation` (see its docstring for
the method): obstacle groups, the growing constraint set and the iterated QP, on a flat batch."""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass
from typing import Any

import torch

from torchpwlfd.kernels import TimeKernel, uniform_step
from torchpwlfd.obstacles.qp import nonnegative_qp
from torchpwlfd.obstacles.shapes import _LARGE, Obstacle, _norm, _perpendicular


@dataclass
class _CorrectionState:
    """What the clearance correction needs from an obstacle-free adaptation."""

    kernel: Any  # k_c(t1, t2, order1, order2) -> (*batch, D, n1, n2), standardised units
    times: torch.Tensor  # (*Bt, K) via observation times
    orders: Any  # int or (K,) derivative orders
    active: torch.Tensor  # (*B, D, K)
    chol: torch.Tensor  # (*, D, K, K) Cholesky factor of the masked via Gram matrix
    y_scale: torch.Tensor  # (D,)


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

    def _stacked(self, rows: torch.Tensor | None):
        for _, _, stacked in self.groups:
            if rows is not None and rows.shape[0] != stacked.batch_shape[0]:
                stacked = type(stacked)._from_fields({k: v.index_select(0, rows) for k, v in stacked._fields().items()})
            yield stacked

    def signed_distance(self, x: torch.Tensor, rows: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``x (A, T, P)`` of sets ``rows (A,)`` (default all) -> `(A, O, T)`, `(A, O, T, P)`."""
        phis, grads = [], []
        for stacked in self._stacked(rows):
            phi, grad = stacked.signed_distance(x.unsqueeze(1))  # batch (A, O_t) against (A, 1, T, P)
            phis.append(phi)
            grads.append(grad)
        if not phis:  # no obstacles (e.g. a moving set that is empty this tick): nothing to keep clear of
            return x.new_zeros((x.shape[0], 0, x.shape[1])), x.new_zeros((x.shape[0], 0, *x.shape[1:]))
        if len(phis) == 1:
            return phis[0], grads[0]
        inv = self.inverse.to(x.device)
        return torch.cat(phis, 1)[:, inv], torch.cat(grads, 1)[:, inv]

    def distance(self, x: torch.Tensor, rows: torch.Tensor | None = None) -> torch.Tensor:
        """The values of :meth:`signed_distance` alone: `(A, O, T)` (no gradient on the dense grid)."""
        phis = [stacked.distance(x.unsqueeze(1)) for stacked in self._stacked(rows)]
        if not phis:
            return x.new_zeros((x.shape[0], 0, x.shape[1]))
        if len(phis) == 1:
            return phis[0]
        return torch.cat(phis, 1)[:, self.inverse.to(x.device)]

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


# k(grid, grid) is kept as a table only up to this many grid points (P x 16000^2 float64 = 2 GB is not)
_TABLE_MAX_GRID = 4096


# the last Toeplitz table per correction kernel (no solver writes to a table): a control loop or a
# batch re-adapted tick after tick uses one model on one grid. A table is reused only when its
# row of T kernel values, recomputed each time, is equal, so a refitted kernel, another output
# scale or another grid never reads a stale one; it goes with the kernel.
_TOEPLITZ_TABLES: "weakref.WeakKeyDictionary[Any, tuple[torch.Tensor, torch.Tensor]]" = weakref.WeakKeyDictionary()


# kernel-column blocks of the same sets are joined up to this many elements (a copy that saves a product per iteration)
_MERGE_BLOCKS = 1 << 18


def _distance(groups, x: torch.Tensor, rows: torch.Tensor | None):
    """``groups``' signed distances `(A, O, T)` at ``x (A, T, P)`` and their gradients `(A, O, T, P)`,
    or None for the gradients where ``groups`` has a ``distance`` (values only) and ``x`` is large:
    then the gradients are taken at the few points that need them (:func:`_at_points`). A small
    problem (one set) or groups without ``distance`` take both in one call."""
    if hasattr(groups, "distance") and x.numel() >= _LARGE:
        return groups.distance(x, rows), None
    return groups.signed_distance(x, rows)


def _at_points(groups, x: torch.Tensor, idx: torch.Tensor, obs: torch.Tensor, rows: torch.Tensor | None,
               phi: torch.Tensor | None = None, grad: torch.Tensor | None = None):
    """Distance `(A, C)` and gradient `(A, C, P)` of obstacle ``obs (A, C)`` at grid points ``idx (A, C)``
    of ``x (A, T, P)``: gathered from ``phi (A, O, T)``, ``grad (A, O, T, P)`` where given, else evaluated there."""
    a, c = idx.shape
    p = x.shape[-1]
    if grad is not None:
        lin = obs * x.shape[1] + idx
        return phi.reshape(a, -1).gather(1, lin), grad.reshape(a, -1, p).gather(1, lin.unsqueeze(-1).expand(a, c, p))
    phi, grad = groups.signed_distance(x.gather(1, idx.unsqueeze(-1).expand(a, c, p)), rows)  # (A, O, C), (A, O, C, P)
    phi = phi.gather(1, obs.unsqueeze(1)).squeeze(1)
    grad = grad.gather(1, obs[:, None, :, None].expand(a, 1, c, p)).squeeze(1)
    return phi, grad


@dataclass
class _Solution:
    t_c: torch.Tensor  # (N, C) constraint times
    a: torch.Tensor  # (N, C, P) lam_j n_j (0 for unused slots)
    e: torch.Tensor  # (N, P, K) via weights of the projection
    x: torch.Tensor  # (N, T, P) the final path on the grid
    phi_min: torch.Tensor  # (N,)
    iterations: torch.Tensor  # (N,)
    n_constraints: torch.Tensor  # (N,)
    idx: torch.Tensor  # (N, C) long: the constraint times' indices in the check grid (see _ClearanceSolver.check_index)


def _clusters(overlap: torch.Tensor) -> torch.Tensor:
    """Clusters of overlapping obstacles `(N, O, O)`: the transitive closure of ``overlap``
    (diagonal included) by log2 O boolean matrix squarings."""
    o_count = overlap.shape[-1]
    reach = overlap | torch.eye(o_count, dtype=torch.bool, device=overlap.device)
    for _ in range(max(1, math.ceil(math.log2(max(o_count, 2))))):
        f = reach.to(torch.float32)  # counts of paths, exact in float32 for O < 2^24
        reach = (f @ f) > 0
    return reach


def _violated_minima(phi: torch.Tensor, clearance: float, k: int, overwrite: bool):
    """The ``k`` deepest local minima below ``clearance`` along the last dim of ``phi (..., T)``:
    depths (inf where there are fewer) and indices `(..., k)` (``overwrite``: ``phi`` may be overwritten)."""
    # a push at one minimum leaves the shoulders beside it for the next iteration, so taking
    # them together saves iterations
    minimum = phi < clearance
    minimum[..., 1:] &= phi[..., 1:] <= phi[..., :-1]
    minimum[..., :-1] &= phi[..., :-1] <= phi[..., 1:]
    masked = phi.masked_fill_(~minimum, math.inf) if overwrite else \
        torch.where(minimum, phi, torch.full_like(phi, math.inf))
    return masked.topk(k, dim=-1, largest=False)


class _Rows:
    """The sets still iterating (``act``, indices into the flat batch `N`); ``full`` when all are,
    so a single set (the latency case) pays no gathers and scatters."""

    def __init__(self, act: torch.Tensor, n: int):
        self.act, self.full = act, act.shape[0] == n

    def take(self, v: torch.Tensor) -> torch.Tensor:
        """The active rows of ``v (N, ...)`` (``v`` itself when all are active or it is shared)."""
        return v if self.full or v.shape[0] == 1 else v.index_select(0, self.act)

    def put(self, v: torch.Tensor, value: torch.Tensor) -> torch.Tensor:
        """``v`` with its active rows replaced by ``value``: in place (``v`` is the solver's own
        state, never an input or a view of one), so the finished sets' rows are not copied."""
        return value if self.full else v.index_copy_(0, self.act, value)


class _State:
    """The growing constraint set of :meth:`_ClearanceSolver.solve`, for every set `(N, ...)`:
    grid indices, obstacles, normals, multipliers, the kernel columns `(P, A, c, T)` per
    iteration (``A`` its active sets; none in the table mode, where the solver reads them from
    its ``k(grid, grid)`` table) and ``s^2 kp`` at the constraint times `(A, P, C, C)`, kept
    for the sets ``kpc_act`` only (a finished set never needs it again)."""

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
        self.kpc_act = None  # the flat sets of kpc's rows (None: all N)
        self.blocks: list[tuple[torch.Tensor, torch.Tensor]] = []  # (sets, kernel columns (P, A, c, T))
        self.iterations = torch.zeros(n, **long)
        self.worst = x0.new_full((n, o_count), math.inf)
        self.ref = x0.new_zeros((n, o_count, p))
        self.has_ref = torch.zeros((n, o_count), dtype=torch.bool, device=dev)
        self.slot_ids = None  # set by the solver: obstacle of each of the O k candidate slots

    def grow(self, rows: _Rows, where, ids, new, normals, block, cross=None):
        """Append constraints ``where (A, c)`` of the active sets (zeros, invalid, for the others),
        with their kernel columns ``block (P, A, c, T)``, or (the table mode, no columns kept)
        ``cross (A, P, C, c)``, ``s^2 kp`` between every constraint and the new ones."""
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
        if block is not None:
            self._keep(rows, block)
            # kp between the new and all constraints (symmetric): the new block at every constraint time
            idx = rows.take(self.idx)
            cross = block.gather(3, idx[None, :, None, :].expand(self.p, idx.shape[0], c, idx.shape[1]))  # (P, A, c, C)
            cross = cross.permute(1, 0, 3, 2)  # (A, P, C, c)
        n_old = self.kpc.shape[-1]
        if self.kpc_act is None:
            old = rows.take(self.kpc)
        elif self.kpc_act.shape[0] != rows.act.shape[0]:
            old = self.kpc.index_select(0, torch.searchsorted(self.kpc_act, rows.act))
        else:
            old = self.kpc
        self.kpc = torch.cat([torch.cat([old, cross[:, :, :n_old]], -1), cross.transpose(-1, -2)], -2)
        self.kpc_act = rows.act

    def _keep(self, rows: _Rows, block):
        """Keep the kernel columns ``block`` for the sets that computed them only: the active sets
        only shrink, so later ones are a subset."""
        last = self.blocks[-1] if self.blocks else None
        if last is not None and last[0].shape[0] == rows.act.shape[0] and last[1].numel() + block.numel() <= _MERGE_BLOCKS:
            # the same sets as the last block (a subset of the same size): one product instead of two
            self.blocks[-1] = (rows.act, torch.cat([last[1], block], 2))
        else:
            self.blocks.append((rows.act, block))

    def correction(self, rows: _Rows, weights):
        """``sum_j s^2 kp(grid, t_j) w_j`` `(A, T, P)` for the active sets and weights `(A, C, P)`."""
        g, start = None, 0
        for i, (act, b) in enumerate(self.blocks):
            width = b.shape[2]
            w = weights[:, start:start + width].permute(2, 0, 1).unsqueeze(2)  # (P, A, 1, c)
            start += width
            pos = None
            if act.shape[0] != rows.act.shape[0]:
                pos = torch.searchsorted(act, rows.act)
                if 2 * pos.shape[0] <= act.shape[0]:
                    # most sets of this block are done: keep only the others' columns from now on
                    b = b.index_select(1, pos)
                    self.blocks[i] = (rows.act, b)
                    pos = None
                else:  # a product over the finished sets too (zero weights) is cheaper than a copy
                    w = w.new_zeros((w.shape[0], act.shape[0], 1, width)).index_copy_(1, pos, w)
            part = (w @ b).squeeze(2)  # (P, A_b, T)
            part = part if pos is None else part.index_select(1, pos)
            g = part if g is None else g + part
        return g.permute(1, 2, 0)


class _ClearanceSolver:
    """The iterative QP of the module docstring on the flat batch `N` (position dims ``:P``)."""

    def __init__(self, state: _CorrectionState, grid: torch.Tensor, x0: torch.Tensor, batch: torch.Size, p: int):
        kc = state.kernel
        self.kc, self.grid, self.x0, self.p, self.state = kc, grid, x0, p, state
        self.per_obstacle = 2  # violated local minima added per obstacle and iteration
        self.s2 = state.y_scale[:p].pow(2)  # (P,)
        self.times = _flat(state.times, batch, 1)  # (1|N, K)
        self.batch = batch
        self._via = None  # (z, s^2 k(V, grid)), made by the first column: a clear path needs neither
        self.table = None  # s^2 k(grid, grid) (P, T, T), built by columns() once enough columns are asked for
        self._table_flipped = False  # see _build_table
        self.check_index = None  # (T,) where this grid's points are in the check grid (None: it is the check grid)

    def _via_terms(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``z = G^-1 k(V, grid)`` and ``s^2 k(V, grid)``, both `(1|N, P, K, T)` (inactive vias zero)."""
        if self._via is None:
            state, p = self.state, self.p
            active = _flat(state.active, self.batch, 2)[:, :p]  # (1|N, P, K)
            if active.shape[0] > 1 and self.times.shape[0] == 1 and bool((active == active[:1]).all()):
                active = active[:1]  # the same vias for every set: one z shared by all
            cross = self.kc(self.times, self.grid, state.orders, 0)[:, :p]  # (1|N, P, K, T): k(V, grid)
            cross = torch.where(active.unsqueeze(-1), cross, torch.zeros_like(cross))
            chol = _flat(state.chol, self.batch, 3)[:, :p]  # (1|N, P, K, K)
            self._via = (torch.cholesky_solve(cross, chol), cross * self.s2[:, None, None])
        return self._via

    def columns(self, idx: torch.Tensor, rows: _Rows) -> torch.Tensor:
        """``s_d^2 kp_d(grid[idx], grid)`` `(P, A, O, T)` for grid indices ``idx (A, O)`` of the active sets."""
        a, o = idx.shape
        t_len, p = self.grid.shape[0], self.p
        flat = idx.reshape(-1)
        s2 = self.s2[:, None, None]
        if self.table is not None:
            k = self.table.index_select(1, self._table_rows(flat))  # (P, A O, T); symmetric: rows are columns
        else:
            k = self.kc(self.grid[idx], self.grid, 0, 0)[:, :p].transpose(0, 1).reshape(p, a * o, t_len) * s2
        z, cross_s = self._via_terms()
        if z.shape[0] == 1:  # via times shared by every set: one product per dimension
            # in place: k is a fresh copy (table rows or kernel values), a second buffer this large costs page faults
            col = k.baddbmm_(z[0].index_select(-1, flat).transpose(-1, -2), cross_s[0], alpha=-1)
        else:
            zc = self._z_at(idx, rows).transpose(-1, -2) @ rows.take(cross_s)  # (A, P, O, T)
            col = k - zc.transpose(0, 1).reshape(p, a * o, t_len)
        return col.view(p, a, o, t_len)

    def _table_mode(self, n_columns: int) -> bool:
        """Whether a solve that may ask for ``n_columns`` kernel columns at once reads them from the
        ``s^2 k(grid, grid)`` table (built now if needed) instead of keeping its own columns: when
        they outnumber half the grid's points, the table is cheaper than evaluating them."""
        t_len = self.grid.shape[0]
        if self.table is None and n_columns >= t_len // 2 and t_len <= _TABLE_MAX_GRID:
            self.table, self._table_flipped = self._build_table()
        return self.table is not None

    def _table_rows(self, idx: torch.Tensor) -> torch.Tensor:
        """The table's row index of each grid index in ``idx`` (see :meth:`_build_table`)."""
        return (self.grid.shape[0] - 1 - idx) if self._table_flipped else idx

    def _kp_from_table(self, idx_a: torch.Tensor, idx_b: torch.Tensor, rows: _Rows) -> torch.Tensor:
        """``s^2 kp(grid[idx_a], grid[idx_b])`` `(A, P, C, c)` for grid indices ``idx_a (A, C)``,
        ``idx_b (A, c)`` of the active sets, from the table and the via terms."""
        (a, c_a), c_b = idx_a.shape, idx_b.shape[1]
        t_len, p = self.grid.shape[0], self.p
        lin = (self._table_rows(idx_a).unsqueeze(-1) * t_len + idx_b.unsqueeze(-2)).reshape(-1)  # (A C c,)
        k = self.table.reshape(p, t_len * t_len).index_select(1, lin).view(p, a, c_a, c_b).transpose(0, 1)
        cross_s = rows.take(self._via_terms()[1])  # (1|A, P, K, T)
        cross_b = cross_s.expand(a, *cross_s.shape[1:]).gather(-1, idx_b[:, None, None, :].expand(a, p, cross_s.shape[2], c_b))
        return k - torch.einsum("apkC,apkc->apCc", self._z_at(idx_a, rows), cross_b)

    def _correction_from_table(self, idx: torch.Tensor, weights: torch.Tensor, rows: _Rows) -> torch.Tensor:
        """``sum_j s^2 kp(grid, t_j) w_j`` `(A, T, P)` for the active sets' constraints at grid
        indices ``idx (A, C)`` with weights `(A, C, P)`: each dimension's table rows summed with
        their weights by ``embedding_bag`` (no copy of the rows), less the via term."""
        a, c = idx.shape
        t_len, p = self.grid.shape[0], self.p
        if c == 0:
            return weights.new_zeros((a, t_len, p))
        at = self._table_rows(idx)
        g = torch.stack([torch.nn.functional.embedding_bag(at, self.table[d], per_sample_weights=weights[..., d], mode="sum")
                         for d in range(p)], -1)  # (A, T, P)
        e = torch.einsum("apkc,acp->apk", self._z_at(idx, rows), weights)  # (A, P, K)
        cross_s = rows.take(self._via_terms()[1])  # (1|A, P, K, T)
        if cross_s.shape[0] == 1:
            return g.sub_(torch.einsum("apk,pkt->atp", e, cross_s[0]))
        return g.sub_(torch.einsum("apk,apkt->atp", e, cross_s))

    def expand(self, solution: _Solution, rows: torch.Tensor) -> torch.Tensor:
        """The corrected path ``x0 + g`` on this solver's grid of the sets ``rows (A,)`` of a
        ``solution`` found on any sub-grid of it (``solution.idx`` indexes this grid): `(A, T, P)`.

        ``g = s^2 (sum_j a_j k(grid, t_j) - k(grid, V) e)``: the kernel rows of the constraints that
        carry a multiplier only (a batch's sets have different counts; none is padded to the
        largest), from the ``k(grid, grid)`` table where a batch asks for many."""
        t_len, p = self.grid.shape[0], self.p
        a = solution.a.index_select(0, rows)  # (A, C, P)
        n_id, c_id = torch.nonzero((a != 0).any(-1), as_tuple=True)  # (M,), (M,)
        at = solution.idx.index_select(0, rows)[n_id, c_id]  # (M,) grid indices
        if self._table_mode(at.shape[0]):
            k = self.table.index_select(1, self._table_rows(at))  # (P, M, T)
        else:
            k = self.kc(self.grid[at], self.grid, 0, 0)[..., :p, :, :].reshape(p, at.shape[0], t_len) * self.s2[:, None, None]
        k.mul_(a[n_id, c_id].transpose(0, 1).unsqueeze(-1))
        g = k.new_zeros((p, rows.shape[0], t_len)).index_add_(1, n_id, k)  # (P, A, T)
        cross_s = self._via_terms()[1]  # (1|N, P, K, T): s^2 k(V, grid)
        cross_s = cross_s if cross_s.shape[0] == 1 else cross_s.index_select(0, rows)
        g.sub_(torch.einsum("npkt,npk->pnt", cross_s, solution.e.index_select(0, rows)))
        x0 = self.x0 if self.x0.shape[0] == 1 else self.x0.index_select(0, rows)
        return (x0 + g.permute(1, 2, 0)).contiguous()

    def _build_table(self) -> tuple[torch.Tensor, bool]:
        """``s^2 k(grid, grid)`` `(P, T, T)` and whether its rows run backwards (row ``i`` of
        k at row ``T - 1 - i`` of the tensor). A stationary kernel (no linear part) on a uniform
        grid is Toeplitz, ``k(t_i, t_j) = k(t_0, t_0 + |i - j| h)``: one row of ``T`` values and a
        strided view of it (row ``i`` reads ``ext[T - 1 - i:][:T]``, ``ext`` that row
        mirrored), copied, in place of ``T^2`` kernel evaluations; any other kernel or grid takes the direct table."""
        grid, p, t_len = self.grid, self.p, self.grid.shape[0]
        s2 = self.s2[:, None, None]
        if isinstance(self.kc, TimeKernel) and not self.kc.linear and uniform_step(grid, min_length=3) is not None:
            row = self.kc(grid[:1], grid, 0, 0)[..., :p, 0, :].reshape(p, t_len) * s2[:, 0]  # (P, T): k(|i - j| h)
            cached = _TOEPLITZ_TABLES.get(self.kc)
            if cached is not None and cached[0].shape == row.shape and cached[0].dtype == row.dtype \
                    and cached[0].device == row.device and torch.equal(cached[0], row):
                return cached[1], True  # the table is a function of its row alone
            ext = torch.cat([row[:, 1:].flip(-1), row], -1)  # (P, 2T - 1): ext[m] = row[|m - (T - 1)|]
            # [s, j] = ext[s + j] = k(|j - (T - 1 - s)| h); a copy, as rows of the strided view are slow to gather
            table = ext.unfold(-1, t_len, 1).contiguous()
            if not row.requires_grad:  # never keep an autograd graph alive
                _TOEPLITZ_TABLES[self.kc] = (row, table)
            return table, True
        table = self.kc(grid, grid, 0, 0)
        return table[..., :p, :, :].reshape(p, t_len, t_len) * s2, False

    def _z_at(self, idx: torch.Tensor, rows: _Rows | None = None) -> torch.Tensor:
        n = idx.shape[0]
        z = self._via_terms()[0]
        z = z if rows is None else rows.take(z)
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
            cand = None  # the side the gradient points to: made only for an obstacle's first constraint
        else:
            across = grad - (grad * unit_v).sum(-1, keepdim=True) * unit_v
            a_norm = _norm(across).unsqueeze(-1)
            # a gradient (nearly) along the path: the path runs through the centre or the axis
            cand = torch.where(a_norm > 0.1, across / a_norm.clamp_min(1e-300), _perpendicular(unit_v))
        new_o = new.reshape(n_set, o_count, k).any(-1)
        first = new_o & ~has_ref
        if bool(first.any()):  # else every obstacle with a new constraint has its side already
            if cand is None:
                cand = side * torch.where((grad * side).sum(-1, keepdim=True) < 0, -1.0, 1.0).to(x.dtype)
            ref, has_ref = self._first_sides(cand, ref, has_ref, new_o, first, overlap, k)
        ref_slots = ref.repeat_interleave(k, dim=1)  # (N, O K, P)
        if p == 2:
            n = side * torch.where((side * ref_slots).sum(-1, keepdim=True) < 0, -1.0, 1.0).to(x.dtype)
        else:
            n = cand * torch.where((cand * ref_slots).sum(-1, keepdim=True) < 0, -1.0, 1.0).to(x.dtype)
        return n, ref, has_ref

    def _first_sides(self, cand, ref, has_ref, new_o, first, overlap, k):
        """Sides `(N, O, P)` for the obstacles constrained ``first`` now, and the new ``has_ref``."""
        n_set, o_count = first.shape
        p = cand.shape[-1]
        # an obstacle's first side: the candidate of its deepest new constraint (slot 0 of its k)
        deepest = cand.reshape(n_set, o_count, k, p)[:, :, 0]
        if getattr(self, "flip", False):
            deepest = -deepest
        own = torch.where(has_ref.unsqueeze(-1), ref, deepest)
        # each cluster (``overlap``: see :func:`_clusters`) takes the side of its leader, the
        # lowest-index member that has a side already, else the lowest-index member new now
        index = torch.arange(o_count, device=cand.device, dtype=cand.dtype)
        score = torch.where(has_ref, 2 * o_count - index, torch.where(new_o, o_count - index, torch.full_like(index, -1.0)))
        leader = torch.where(overlap, score.unsqueeze(1), torch.full_like(overlap, -math.inf, dtype=cand.dtype)).argmax(-1)
        inherited = own.gather(1, leader.unsqueeze(-1).expand(n_set, o_count, p))
        return torch.where(first.unsqueeze(-1), inherited, ref), has_ref | new_o

    def solve(self, groups: "_Obstacles", clearance: float, target: float, max_iterations: int, tol: float,
              sets: torch.Tensor | None = None, flip: bool = False) -> _Solution:
        """The iteration of the module docstring. Sets that are clear stop (they keep the solution
        they would have alone) and later iterations work on the others only (``act``).

        ``groups``: ``signed_distance(x (A, T, P), rows) -> (A, O, T), (A, O, T, P)`` (also called
        with a few points in place of the grid's ``T``), ``overlap(gap) -> (N|1, O, O)``, ``count``
        (``O``), and optionally ``distance(x, rows) -> (A, O, T)``, the values alone, which a large
        batch then takes on the grid (gradients only where constraints are);
        ``sets``: solve only these flat indices (the others stay the obstacle-free path);
        ``flip``: every obstacle cluster starts on the other side than its deepest point suggests.
        """
        self.flip = flip
        x0 = self.x0
        n_set, t_len, p = x0.shape
        o_count = groups.count
        dev = x0.device
        st = _State(x0, o_count)
        k = min(self.per_obstacle, t_len)
        st.slot_ids = torch.arange(o_count, device=dev).repeat_interleave(k).unsqueeze(0)  # (1, O k)
        act = torch.arange(n_set, device=dev) if sets is None else sets
        overlap_all = None  # (N|1, O, O) clusters, made when a set first needs a side
        rows = _Rows(act, n_set)
        table_mode = self._table_mode(act.shape[0] * o_count * k)
        # the active sets' paths are carried from one iteration to the next; a set's row of st.x
        # is written once, when it stops (no scatter and gather of every active path per iteration)
        xa = rows.take(st.x)
        for it in range(max_iterations + 1):
            phi, grad = _distance(groups, xa, None if rows.full else act)  # (A, O, T), (A, O, T, P) or None
            worst = phi.amin(-1)  # (A, O)
            st.worst = rows.put(st.worst, worst)
            going = (worst < clearance).any(-1)
            n_going = int(going.sum())
            if it == max_iterations or n_going == 0:
                break
            if n_going < going.shape[0]:
                done = torch.nonzero(~going).reshape(-1)
                st.x.index_copy_(0, act[done], xa[done])  # st.x: the solver's own copy of x0
                keep_rows = torch.nonzero(going).reshape(-1)
                act, xa, phi, worst = act[keep_rows], xa[keep_rows], phi[keep_rows], worst[keep_rows]
                grad = None if grad is None else grad[keep_rows]
                rows = _Rows(act, n_set)
            st.iterations.index_add_(0, act, torch.ones_like(act))
            if overlap_all is None:
                overlap_all = _clusters(groups.overlap(2 * target))
            # phi is the solver's own buffer, needed later only with the gradients (small problems)
            where, new = self._new_constraints(phi, clearance, k, st, rows, overwrite=grad is None, worst=worst)
            # the distance and its gradient at the constraints so far and the candidates only
            n_old = st.idx.shape[1]
            slots = st.slot_ids[:1].expand(act.shape[0], -1)
            phi_p, grad_p = _at_points(groups, xa, torch.cat([rows.take(st.idx), where], 1),
                                       torch.cat([rows.take(st.obs), slots], 1), None if rows.full else act, phi, grad)
            new_normals, ref, has_ref = self._sideways(xa, where, grad_p[:, n_old:], rows.take(st.ref),
                                                       rows.take(st.has_ref), new, rows.take(overlap_all), k)
            st.ref, st.has_ref = rows.put(st.ref, ref), rows.put(st.has_ref, has_ref)
            # each set's new constraints first, cut to the busiest set's count: only those enter the QP
            where, new, new_normals, ids, pos = _compact(where, new, new_normals, st.slot_ids, n_old)
            if table_mode:
                cross = self._kp_from_table(torch.cat([rows.take(st.idx), where], 1), where, rows)
                st.grow(rows, where, ids, new, new_normals, None, cross)
            else:
                st.grow(rows, where, ids, new, new_normals, self.columns(where, rows))
            take = rows.take
            x0a = take(x0)  # once: the QP and the new path both read it
            lam, free, used = self._qp(st.kpc, xa, x0a, take(st.idx), phi_p.gather(1, pos),
                                       grad_p.gather(1, pos.unsqueeze(-1).expand(*pos.shape, p)),
                                       take(st.normals), take(st.valid), take(st.free), target, tol, take(st.lam))
            st.lam, st.free, st.used = rows.put(st.lam, lam), rows.put(st.free, free), rows.put(st.used, used)
            weights = lam.unsqueeze(-1) * used
            g = self._correction_from_table(take(st.idx), weights, rows) if table_mode else st.correction(rows, weights)
            xa = g.add_(x0a)
        st.x = rows.put(st.x, xa)
        a = st.lam.unsqueeze(-1) * st.used * st.valid.unsqueeze(-1)
        e = torch.einsum("npkc,ncp->npk", self._z_at(st.idx), a) if st.idx.shape[1] else \
            x0.new_zeros((n_set, p, self.times.shape[-1]))
        phi_min = st.worst.amin(-1) if o_count else x0.new_full((n_set,), math.inf)
        idx = st.idx if self.check_index is None else self.check_index[st.idx]
        return _Solution(self.grid[st.idx], a, e, st.x, phi_min, st.iterations, st.valid.sum(-1), idx)

    def _new_constraints(self, phi, clearance, k, st, rows, overwrite=False, worst=None):
        """Every violated local minimum of each obstacle's distance along the path (up to ``k``, the
        deepest first) that is not a constraint yet: grid indices `(A, O k)` and which are new
        (``overwrite``: ``phi`` may be overwritten, saving a buffer of its size; ``worst (A, O)``:
        ``phi``'s minima, where known)."""
        n_act, o_count, t_len = phi.shape
        violated = None if worst is None or n_act == 1 else worst < clearance  # (A, O)
        if violated is not None and 2 * int(violated.sum()) < violated.numel():
            # most obstacles of most sets are clear: the minima of the violated rows only
            depth = phi.new_full((n_act, o_count, k), math.inf)
            where = torch.zeros((n_act, o_count, k), dtype=torch.long, device=phi.device)
            d_v, w_v = _violated_minima(phi[violated], clearance, k, overwrite=True)  # a copy: overwritable
            depth[violated], where[violated] = d_v, w_v
        else:
            depth, where = _violated_minima(phi, clearance, k, overwrite)
        n_act = phi.shape[0]
        where, depth = where.reshape(n_act, -1), depth.reshape(n_act, -1)  # (A, O k)
        idx, obs, valid = rows.take(st.idx), rows.take(st.obs), rows.take(st.valid)
        # a deepest point that is a constraint already was not cleared by rounding: not twice
        seen = ((idx.unsqueeze(1) == where.unsqueeze(-1)) & (obs.unsqueeze(1) == st.slot_ids[:1].unsqueeze(-1))
                & valid.unsqueeze(1)).any(-1)
        return where, torch.isfinite(depth) & ~seen

    def _qp(self, rows, x, x0, idx_all, phi_c, grad_c, normals, valid, free, target, tol, lam0):
        """Re-linearise every constraint along its (fixed) normal at the current path and solve the
        dual; ``rows (N, P, C, C)`` is ``s^2 kp`` at the constraint times, ``phi_c (N, C)`` and
        ``grad_c (N, C, P)`` the constraint's obstacle's distance and gradient there."""
        n_set, p, c, _ = rows.shape
        gather = (lambda v: v.gather(1, idx_all.unsqueeze(-1).expand(n_set, c, p)))
        x_c, x0_c = gather(x), gather(x0)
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
        lam, free = nonnegative_qp(q, r, valid, free, tol=tol, lam0=lam0)
        return lam, free, used


def _compact(where, new, normals, slot_ids, n_old):
    """The new constraints of each active set moved to the front of its candidate slots `(A, O k)`
    (in slot order) and the slots no set uses cut: ``where``, ``new``, ``normals`` and obstacle
    ``ids`` `(A, c)`, and the positions `(A, C)` of the old and kept constraints among the
    ``n_old + O k`` of the distance gathered at them. A batch whose sets hit different
    obstacles then stores (and multiplies) as many columns as its busiest set needs."""
    a, slots = new.shape
    width = int(new.sum(-1).max()) if a > 1 else int(new.sum())
    if a == 1:  # one set: its new slots in order, no sort
        order = torch.nonzero(new[0]).reshape(1, -1)
    else:
        order = torch.sort((~new).to(torch.int8), dim=-1, stable=True).indices[:, :width]
    take = (lambda v: v.gather(1, order))
    p = normals.shape[-1]
    old = torch.arange(n_old, device=new.device).expand(a, n_old)
    return (take(where), take(new), normals.gather(1, order.unsqueeze(-1).expand(a, width, p)),
            take(slot_ids.expand(a, slots)), torch.cat([old, n_old + order], 1))


def _merge(first: _Solution, second: _Solution, use: torch.Tensor) -> _Solution:
    """``second`` where ``use (N,)``, else ``first`` (constraint slots padded to one width)."""
    width = max(first.t_c.shape[1], second.t_c.shape[1])

    def pad(v, value=0.0):
        extra = width - v.shape[1]
        if extra == 0:
            return v
        return torch.cat([v, v.new_full((v.shape[0], extra, *v.shape[2:]), value)], 1)

    pick = (lambda a, b: torch.where(use.reshape(-1, *([1] * (a.dim() - 1))), b, a))
    return _Solution(pick(pad(first.t_c, float(first.t_c.reshape(-1)[0]) if first.t_c.numel() else 0.0),
                          pad(second.t_c, float(second.t_c.reshape(-1)[0]) if second.t_c.numel() else 0.0)),
                     pick(pad(first.a), pad(second.a)), pick(first.e, second.e), pick(first.x, second.x),
                     pick(first.phi_min, second.phi_min), first.iterations + torch.where(use, second.iterations, 0),
                     pick(first.n_constraints, second.n_constraints), pick(pad(first.idx, 0), pad(second.idx, 0)))


def _term_magnitude(solver: _ClearanceSolver, solution: _Solution) -> torch.Tensor:
    """``max_d s_d^2 k_d(0) (sum_j |a_jd| + sum_o |e_od|)``: `(N,)` (see :class:`ObstacleReport`)."""
    if solution.a.shape[1] == 0:  # no constraint anywhere: no correction
        return solution.phi_min.new_zeros(solution.phi_min.shape)
    k0 = solver.kc.diag(solver.grid[:1], 0)[..., :solver.p, 0]  # (P,) prior variance, standardised
    total = solution.a.abs().sum(1) + solution.e.abs().sum(-1)  # (N, P)
    return (total * k0 * solver.s2).amax(-1)


def _largest_acceleration(x: torch.Tensor) -> torch.Tensor:
    """Largest second difference of ``x (N, T, P)`` on the grid: `(N,)`."""
    # one buffer, updated in place, and the square root of the largest square only (sqrt is monotone)
    d2 = torch.add(x[:, 2:], x[:, :-2]).sub_(x[:, 1:-1], alpha=2)
    sq = d2[..., 0].square()
    for i in range(1, d2.shape[-1]):
        sq.addcmul_(d2[..., i], d2[..., i])
    return sq.amax(-1).sqrt_()


def _acceleration_ratio(x: torch.Tensor, x0: torch.Tensor, base: torch.Tensor | None = None) -> torch.Tensor:
    """Largest second difference of ``x (N, T, P)`` over that of ``x0``, the obstacle-free path:
    `(N,)`; ``base (N,)``: :func:`_largest_acceleration` of ``x0`` if already computed."""
    base = _largest_acceleration(x0) if base is None else base
    return _largest_acceleration(x) / torch.where(base > 0, base, torch.ones_like(base))
