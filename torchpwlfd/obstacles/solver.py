"""The clearance solver behind :mod:`torchpwlfd.obstacles.adaptation` (see its docstring for
the method): the iterated QP on a flat batch, its kernel columns and table; its data (obstacle
groups, the active sets, the constraint set, the solution) is :mod:`torchpwlfd.obstacles.constraints`."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch

from torchpwlfd.kernels import TimeKernel, uniform_step
from torchpwlfd.obstacles.constraints import _compact, _Obstacles, _Rows, _Solution, _State
from torchpwlfd.obstacles.shapes import _LARGE
from torchpwlfd.obstacles.sides import _NewConstraints, _QPInputs, _relinearised_qp, _Sides, _sideways


@dataclass
class _CorrectionState:
    """What the clearance correction needs from an obstacle-free adaptation."""

    kernel: Any  # k_c(t1, t2, order1, order2) -> (*batch, D, n1, n2), standardised units
    times: torch.Tensor  # (*Bt, K) via observation times
    orders: Any  # int or (K,) derivative orders
    active: torch.Tensor  # (*B, D, K)
    chol: torch.Tensor  # (*, D, K, K) Cholesky factor of the masked via Gram matrix
    y_scale: torch.Tensor  # (D,)


@dataclass(frozen=True)
class _SolveOptions:
    """What one :meth:`_ClearanceSolver.solve` holds fixed: the obstacle ``groups``, ``clearance``
    (a set stops when clear of it), ``target`` (the QP's distance), the QP's ``tol``, ``k`` violated
    minima per obstacle and iteration, whether kernel columns come from the table, ``flip``."""

    groups: Any
    clearance: float
    target: float
    tol: float
    k: int
    table_mode: bool
    flip: bool


@dataclass(frozen=True)
class _Measured:
    """The active sets ``rows`` of one iteration, their paths ``xa (A, T, P)``, the distances
    ``phi (A, O, T)`` along them, the gradients (or None) and each obstacle's minimum ``worst (A, O)``."""

    rows: _Rows
    xa: torch.Tensor
    phi: torch.Tensor
    grad: torch.Tensor | None
    worst: torch.Tensor


# --------------------------------------------------------------------------- the solver
def _flat(x: torch.Tensor, batch: torch.Size, event: int) -> torch.Tensor:
    """``x (*b, *event)`` with ``b`` broadcasting to ``batch`` -> `(1 or N, *event)`."""
    lead = x.shape[:x.dim() - event]
    if len(lead) == 0 or math.prod(lead) == 1:
        return x.reshape(1, *x.shape[x.dim() - event:])
    return x.expand(*batch, *x.shape[x.dim() - event:]).reshape(-1, *x.shape[x.dim() - event:])


# k(grid, grid) is kept as a table only up to this many grid points (P x 16000^2 float64 = 2 GB is not)
_TABLE_MAX_GRID = 4096


class _ToeplitzCache:
    """The last Toeplitz table of one correction kernel (no solver writes to a table): a control
    loop or a batch re-adapted tick after tick uses one model on one grid. A table is reused only
    when its row of T kernel values, recomputed each time, is equal, so a refitted kernel, another
    output scale or another grid never reads a stale one.

    Its owner is the kernel (:func:`_toeplitz_cache`): it lives and dies with it."""

    def __init__(self) -> None:
        self.row: torch.Tensor | None = None  # (P, T)
        self.table: torch.Tensor | None = None  # (P, T, T)

    def lookup(self, row: torch.Tensor) -> torch.Tensor | None:
        """The table of ``row`` if it is the one kept (same shape, dtype, device, values), else None."""
        kept = self.row
        if kept is not None and kept.shape == row.shape and kept.dtype == row.dtype \
                and kept.device == row.device and torch.equal(kept, row):
            return self.table  # the table is a function of its row alone
        return None

    def store(self, row: torch.Tensor, table: torch.Tensor) -> None:
        """Keep ``table``, built from ``row``, unless it carries an autograd graph (never kept alive)."""
        if not row.requires_grad:
            self.row, self.table = row, table


def _toeplitz_cache(kernel: Any) -> _ToeplitzCache:
    """``kernel``'s :class:`_ToeplitzCache`, made at its first table: an attribute of the kernel
    object, so every solver of that kernel shares it and it goes with the kernel."""
    cache = getattr(kernel, "_obstacle_toeplitz_cache", None)
    if cache is None:
        cache = _ToeplitzCache()
        # a plain attribute (object.__setattr__: never a module, buffer or parameter of an nn.Module
        # kernel, so state_dict, .to() and model files are those of the kernel alone)
        object.__setattr__(kernel, "_obstacle_toeplitz_cache", cache)
    return cache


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
            cache = _toeplitz_cache(self.kc)
            cached = cache.lookup(row)
            if cached is not None:
                return cached, True
            ext = torch.cat([row[:, 1:].flip(-1), row], -1)  # (P, 2T - 1): ext[m] = row[|m - (T - 1)|]
            # [s, j] = ext[s + j] = k(|j - (T - 1 - s)| h); a copy, as rows of the strided view are slow to gather
            table = ext.unfold(-1, t_len, 1).contiguous()
            cache.store(row, table)
            return table, True
        table = self.kc(grid, grid, 0, 0)
        return table[..., :p, :, :].reshape(p, t_len, t_len) * s2, False

    def _z_at(self, idx: torch.Tensor, rows: _Rows | None = None) -> torch.Tensor:
        n = idx.shape[0]
        z = self._via_terms()[0]
        z = z if rows is None else rows.take(z)
        z = z.expand(n, *z.shape[1:]) if z.shape[0] == 1 else z
        return z.gather(-1, idx[:, None, None, :].expand(n, z.shape[1], z.shape[2], idx.shape[1]))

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
        x0 = self.x0
        n_set, t_len, p = x0.shape
        o_count = groups.count
        dev = x0.device
        st = _State(x0, o_count)
        k = min(self.per_obstacle, t_len)
        st.slot_ids = torch.arange(o_count, device=dev).repeat_interleave(k).unsqueeze(0)  # (1, O k)
        act = torch.arange(n_set, device=dev) if sets is None else sets
        rows = _Rows(act, n_set)
        opts = _SolveOptions(groups, clearance, target, tol, k, self._table_mode(act.shape[0] * o_count * k), flip)
        overlap_all = None  # (N|1, O, O) clusters, made when a set first needs a side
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
            phi_p, grad_p = self._add_constraints(opts, st, _Measured(rows, xa, phi, grad, worst), overlap_all)
            xa = self._step(opts, st, rows, xa, phi_p, grad_p)
        st.x = rows.put(st.x, xa)
        return self._solution(st, o_count)

    def _add_constraints(self, opts: _SolveOptions, st: _State, at: _Measured, overlap_all: torch.Tensor):
        """One iteration's new constraints of the active sets (the violated minima of ``at.phi``,
        their sideways normals), appended to ``st``: the distance and gradient `(A, C)`,
        `(A, C, P)` at every constraint of the active sets after it."""
        rows, xa, k = at.rows, at.xa, opts.k
        # phi is the solver's own buffer, needed later only with the gradients (small problems)
        where, new = self._new_constraints(at.phi, opts.clearance, k, st, rows, overwrite=at.grad is None,
                                           worst=at.worst)
        # the distance and its gradient at the constraints so far and the candidates only
        n_old, p = st.idx.shape[1], self.p
        slots = st.slot_ids[:1].expand(rows.act.shape[0], -1)
        phi_p, grad_p = _at_points(opts.groups, xa, torch.cat([rows.take(st.idx), where], 1),
                                   torch.cat([rows.take(st.obs), slots], 1), None if rows.full else rows.act,
                                   at.phi, at.grad)
        sides = _Sides(rows.take(st.ref), rows.take(st.has_ref), rows.take(overlap_all), opts.flip)
        new_normals, ref, has_ref = _sideways(xa, _NewConstraints(where, grad_p[:, n_old:], new, k), sides)
        st.ref, st.has_ref = rows.put(st.ref, ref), rows.put(st.has_ref, has_ref)
        # each set's new constraints first, cut to the busiest set's count: only those enter the QP
        where, new, new_normals, ids, pos = _compact(where, new, new_normals, st.slot_ids, n_old)
        if opts.table_mode:
            cross = self._kp_from_table(torch.cat([rows.take(st.idx), where], 1), where, rows)
            st.grow(rows, where, ids, new, new_normals, None, cross)
        else:
            st.grow(rows, where, ids, new, new_normals, self.columns(where, rows))
        return phi_p.gather(1, pos), grad_p.gather(1, pos.unsqueeze(-1).expand(*pos.shape, p))

    def _step(self, opts: _SolveOptions, st: _State, rows: _Rows, xa, phi_c, grad_c) -> torch.Tensor:
        """The QP on the active sets' constraints and their new paths `(A, T, P)`."""
        take = rows.take
        x0a = take(self.x0)  # once: the QP and the new path both read it
        qp = _QPInputs(st.kpc, xa, x0a, take(st.idx), phi_c, grad_c, take(st.normals), take(st.valid),
                       take(st.free), take(st.lam))
        lam, free, used = _relinearised_qp(qp, opts.target, opts.tol)
        st.lam, st.free, st.used = rows.put(st.lam, lam), rows.put(st.free, free), rows.put(st.used, used)
        weights = lam.unsqueeze(-1) * used
        g = self._correction_from_table(take(st.idx), weights, rows) if opts.table_mode else st.correction(rows, weights)
        return g.add_(x0a)

    def _solution(self, st: _State, o_count: int) -> _Solution:
        """The final constraint set of ``st`` as a :class:`_Solution`."""
        n_set, _, p = st.x.shape
        a = st.lam.unsqueeze(-1) * st.used * st.valid.unsqueeze(-1)
        e = torch.einsum("npkc,ncp->npk", self._z_at(st.idx), a) if st.idx.shape[1] else \
            st.x.new_zeros((n_set, p, self.times.shape[-1]))
        phi_min = st.worst.amin(-1) if o_count else st.x.new_full((n_set,), math.inf)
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
