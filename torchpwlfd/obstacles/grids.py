"""The two grids of the clearance iteration and the ladder of attempts, shared by the position
(:mod:`torchpwlfd.obstacles.adaptation`) and the whole-arm (:mod:`torchpwlfd.obstacles.arm`) cases.

The iterations run on a coarse sub-grid of the check grid (every ``stride``-th point, both ends
included): the distance along the path, the kernel columns and the path itself cost a fraction of
the check grid's there. Nothing is judged on it. Every attempt's path is evaluated on the check grid
(the correction is a kernel expansion, defined at any time, :meth:`_ClearanceSolver.expand`) and
judged there by the caller; a set clear at the coarse points and otherwise acceptable, but not
clear between them (a dip between sub-grid points), is solved again on the check grid.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any, Callable, Sequence

import torch

from torchpwlfd.obstacles.constraints import _merge, _Solution
from torchpwlfd.obstacles.solver import _ClearanceSolver

# judge(x (A, T, P) on the check grid, rows (A,)[, phi_min (A,) where exact_check]) -> ok (A,),
# acceptable but for the clearance (A,), the check grid's minimum clearance (A,) and any per-set
# tensors (A, ...) the caller reports
Judge = Callable[..., tuple[torch.Tensor, torch.Tensor, torch.Tensor, tuple]]
# solve(solver, rows (A,)) -> the solver's solution for those flat sets
Solve = Callable[[_ClearanceSolver, torch.Tensor], _Solution]


class _Grids:
    """The check grid ``grid (T,)`` with the obstacle-free paths ``x0 (N, T, P)`` on it, the solver
    on the check grid (``check``) and the one the iterations run on (``iterate``: on about
    ``coarse_points`` points, or ``check`` itself when the check grid is no larger)."""

    def __init__(self, state: Any, grid: torch.Tensor, x0: torch.Tensor, batch: torch.Size, p: int, coarse_points: int):
        self.grid, self.x0 = grid, x0
        # building a solver evaluates nothing: the check grid's computes only what it is asked for
        self.check = _ClearanceSolver(state, grid, x0, batch, p)
        stride = max(1, (grid.shape[0] - 1) // max(coarse_points - 1, 1))
        if stride > 1:
            index = torch.arange(0, grid.shape[0], stride, device=grid.device)
            if int(index[-1]) != grid.shape[0] - 1:
                index = torch.cat([index, index.new_full((1,), grid.shape[0] - 1)])
            self.iterate = _ClearanceSolver(state, grid[index], x0[:, index], batch, p)
            self.iterate.check_index = index
        else:
            self.iterate = self.check

    def path(self, solution: _Solution, rows: torch.Tensor) -> torch.Tensor:
        """The corrected path of the sets ``rows (A,)`` on the check grid: `(A, T, P)`."""
        return self.check.expand(solution, rows)


def attempt(grids: _Grids, solver: _ClearanceSolver, sets: torch.Tensor, solve: Solve, judge: Judge,
            level: float, exact_check: bool = False) -> tuple[_Solution, torch.Tensor, tuple]:
    """One attempt on the sets ``sets (A,)`` with ``solver`` (either grid's), judged on the check grid.

    A set the coarse iteration left clear at its points (its solver-units minimum at least
    ``level``) and acceptable otherwise, but not clear on the check grid, is solved again on the
    check grid; one it left unacceptable (a diverged iteration, a sharp turn) is left to the next
    attempt. Returns the solution (``x`` `(N, T, P)` and ``phi_min`` of ``sets`` the check
    grid's), ``ok (A,)`` and the judge's per-set tensors. ``exact_check``: the solver's distances
    are the true ones (the position case), so a check-grid solution's minimum is handed to the
    judge (``judge(x, rows, phi_min)``) instead of evaluated again."""
    found = solve(solver, sets)
    if solver is grids.check:
        x = found.x.index_select(0, sets)
        ok, tame, phi_min, extras = judge(x, sets, found.phi_min.index_select(0, sets)) if exact_check else judge(x, sets)
    else:
        x = grids.path(found, sets)
        ok, tame, phi_min, extras = judge(x, sets)
    dip = (found.phi_min.index_select(0, sets) >= level) & tame & ~ok
    # a check-grid solution's path is on the check grid already (x0 for the sets not solved)
    path = found.x if solver is grids.check else grids.x0.index_copy(0, sets, x)
    found = replace(found, x=path, phi_min=found.phi_min.index_copy(0, sets, phi_min))
    if solver is not grids.check and bool(dip.any()):
        again = torch.nonzero(dip).reshape(-1)
        rows = sets.index_select(0, again)
        redo = solve(grids.check, rows)
        ok_r, _, phi_r, extras_r = judge(redo.x.index_select(0, rows), rows)
        redo = replace(redo, phi_min=redo.phi_min.index_copy(0, rows, phi_r))
        chosen = torch.zeros(found.x.shape[0], dtype=torch.bool, device=ok.device).index_fill(0, rows, True)
        found = _merge(found, redo, chosen)
        ok = ok.index_copy(0, again, ok_r)
        extras = tuple(e.index_copy(0, again, r) for e, r in zip(extras, extras_r))
    return found, ok, extras


def ladder(grids: _Grids, steps: Sequence[Any], run: Callable[[Any, torch.Tensor], tuple[_Solution, torch.Tensor, tuple]]):
    """The attempts ``run(step, sets)`` (each :func:`attempt`'s result) in the order of ``steps``,
    each on the sets no earlier one solved: the merged solution, the per-set tensors of the attempt
    each set keeps (`(N, ...)`), and which sets no attempt solved `(N,)`."""
    n_set = grids.x0.shape[0]
    solution, extras_all, bad = None, None, None
    for step in steps:
        sets = torch.arange(n_set, device=grids.x0.device) if bad is None else torch.nonzero(bad).reshape(-1)
        found, ok_rows, extras = run(step, sets)
        if solution is None:
            solution, extras_all, bad = found, extras, ~ok_rows
        else:
            ok = torch.zeros_like(bad).index_copy(0, sets, ok_rows)
            take = sets[ok_rows]
            solution = _merge(solution, found, ok)
            extras_all = tuple(e.index_copy(0, take, x[ok_rows]) for e, x in zip(extras_all, extras))
            bad = bad & ~ok
        if not bool(bad.any()):
            break
    return solution, extras_all, bad
