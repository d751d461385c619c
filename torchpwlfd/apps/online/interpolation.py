"""Joint targets between the knots of a plan."""

from __future__ import annotations

from typing import Any

import torch

from torchpwlfd._validation import as_float_tensor

__all__ = ["interpolate_joints"]


def interpolate_joints(knots_t: torch.Tensor, knots_q: torch.Tensor, t: Any) -> torch.Tensor:
    """Piecewise-linear interpolation of ``knots_q (K, J)`` at ``knots_t (K,)``, held at both ends.

    Args:
        knots_t: `(K,)` increasing times, s.
        knots_q: `(K, J)` values at the knots.
        t: `(...)` query times, s.

    Returns:
        `(..., J)` interpolated values (a new tensor).
    """
    t = as_float_tensor(t, "t", dtype=knots_q.dtype)
    if knots_t.numel() == 1:
        return knots_q[0].expand(*t.shape, knots_q.shape[-1]).clone()
    tc = t.clamp(float(knots_t[0]), float(knots_t[-1]))
    upper = torch.searchsorted(knots_t, tc.reshape(-1).contiguous(), right=False).clamp(1, knots_t.numel() - 1)
    lower = upper - 1
    t0, t1 = knots_t[lower], knots_t[upper]
    weight = ((tc.reshape(-1) - t0) / (t1 - t0)).unsqueeze(-1)
    values = knots_q[lower] + weight * (knots_q[upper] - knots_q[lower])
    return values.reshape(*t.shape, knots_q.shape[-1])
