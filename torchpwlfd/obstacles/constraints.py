"""The clearance solver's data (:mod:`torchpwlfd.obstacles.solver`): the obstacles grouped for
one distance evaluation per type, the sets still iterating, the growing constraint set and the
solution, on a flat batch `N`."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from torchpwlfd.obstacles.shapes import Obstacle, _norm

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


# kernel-column blocks of the same sets are joined up to this many elements (a copy that saves a product per iteration)
_MERGE_BLOCKS = 1 << 18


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
