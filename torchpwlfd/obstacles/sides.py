"""The side each new constraint of :class:`~torchpwlfd.obstacles.solver._ClearanceSolver` pushes
the path to, and the re-linearised QP of one iteration (see :mod:`torchpwlfd.obstacles.adaptation`
for the method)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from torchpwlfd.obstacles.qp import nonnegative_qp
from torchpwlfd.obstacles.shapes import _norm, _perpendicular


@dataclass(frozen=True)
class _NewConstraints:
    """An iteration's candidate constraints of the active sets: grid indices ``where (A, O k)``, the
    gradients there ``grad (A, O k, P)``, which are ``new (A, O k)``, ``k`` per obstacle."""

    where: torch.Tensor
    grad: torch.Tensor
    new: torch.Tensor
    k: int


@dataclass(frozen=True)
class _Sides:
    """Each obstacle's reference side ``ref (A, O, P)``, whether it has one ``has_ref (A, O)``, the
    clusters of overlapping obstacles ``overlap (A, O, O)``, and ``flip``: a new cluster starts on
    the other side than its deepest point suggests."""

    ref: torch.Tensor
    has_ref: torch.Tensor
    overlap: torch.Tensor
    flip: bool = False


def _sideways(x: torch.Tensor, cons: _NewConstraints, sides: _Sides):
    """Unit normals `(A, O k, P)` of the new constraints ``cons`` on the paths ``x (A, T, P)``: sideways
    (perpendicular to the direction of travel, so the path goes around, not back), on one side
    per obstacle (its reference direction ``ref``, set at its first constraint) and one side
    per cluster of overlapping obstacles (a path between two overlapping obstacles would have
    to be on both sides of them at once); and the new ``ref``, ``has_ref``."""
    where, grad, new, k = cons.where, cons.grad, cons.new, cons.k
    ref, has_ref = sides.ref, sides.has_ref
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
        ref, has_ref = _first_sides(cand, sides, new_o, first, k)
    ref_slots = ref.repeat_interleave(k, dim=1)  # (N, O K, P)
    if p == 2:
        n = side * torch.where((side * ref_slots).sum(-1, keepdim=True) < 0, -1.0, 1.0).to(x.dtype)
    else:
        n = cand * torch.where((cand * ref_slots).sum(-1, keepdim=True) < 0, -1.0, 1.0).to(x.dtype)
    return n, ref, has_ref


def _first_sides(cand: torch.Tensor, sides: _Sides, new_o: torch.Tensor, first: torch.Tensor, k: int):
    """Sides `(N, O, P)` for the obstacles constrained ``first`` now, and the new ``has_ref``."""
    ref, has_ref, overlap = sides.ref, sides.has_ref, sides.overlap
    n_set, o_count = first.shape
    p = cand.shape[-1]
    # an obstacle's first side: the candidate of its deepest new constraint (slot 0 of its k)
    deepest = cand.reshape(n_set, o_count, k, p)[:, :, 0]
    if sides.flip:
        deepest = -deepest
    own = torch.where(has_ref.unsqueeze(-1), ref, deepest)
    # each cluster (``overlap``: see :func:`_clusters`) takes the side of its leader, the
    # lowest-index member that has a side already, else the lowest-index member new now
    index = torch.arange(o_count, device=cand.device, dtype=cand.dtype)
    score = torch.where(has_ref, 2 * o_count - index, torch.where(new_o, o_count - index, torch.full_like(index, -1.0)))
    leader = torch.where(overlap, score.unsqueeze(1), torch.full_like(overlap, -math.inf, dtype=cand.dtype)).argmax(-1)
    inherited = own.gather(1, leader.unsqueeze(-1).expand(n_set, o_count, p))
    return torch.where(first.unsqueeze(-1), inherited, ref), has_ref | new_o


@dataclass(frozen=True)
class _QPInputs:
    """One iteration's QP of the active sets: ``kpc (A, P, C, C)`` is ``s^2 kp`` at the constraint
    times ``idx (A, C)`` of the grid; the paths ``x`` and obstacle-free paths ``x0`` `(A, T, P)`;
    each constraint's obstacle's distance ``phi (A, C)`` and gradient ``grad (A, C, P)`` there, its
    sideways ``normals (A, C, P)``; which are ``valid (A, C)``; the warm start ``free``, ``lam0``."""

    kpc: torch.Tensor
    x: torch.Tensor
    x0: torch.Tensor
    idx: torch.Tensor
    phi: torch.Tensor
    grad: torch.Tensor
    normals: torch.Tensor
    valid: torch.Tensor
    free: torch.Tensor
    lam0: torch.Tensor


def _relinearised_qp(qp: _QPInputs, target: float, tol: float):
    """Re-linearise every constraint along its (fixed) normal at the current path and solve the
    dual: the multipliers, the free set and the constraint directions used."""
    rows, grad_c, phi_c, normals, valid = qp.kpc, qp.grad, qp.phi, qp.normals, qp.valid
    n_set, p, c, _ = rows.shape
    gather = (lambda v: v.gather(1, qp.idx.unsqueeze(-1).expand(n_set, c, p)))
    x_c, x0_c = gather(qp.x), gather(qp.x0)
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
    lam, free = nonnegative_qp(q, r, valid, qp.free, tol=tol, lam0=qp.lam0)
    return lam, free, used
