"""torchpwlfd.orientation never mutates caller tensors."""

from __future__ import annotations

import torch


from .battery import F64, mutation, mutation_test


@mutation("orientation")
def _(c, x):
    from torchpwlfd import orientation as o

    q = x(c.quaternion)
    o.make_sign_continuous(x(c.quaternion * torch.tensor([1.0, -1.0] * 20 + [1.0], dtype=F64).unsqueeze(-1)))
    o.quaternion_log(q)
    o.relative_rotation_vector(q, x(c.quaternion.flip(0)))
    o.compose_rotation_vector(q, x(torch.full((41, 3), 0.1, dtype=F64)))
    o.geodesic_distance(q, x(c.quaternion.flip(0)))
    o.quaternion_to_matrix(q)


test_caller_tensors_are_never_mutated = mutation_test(__name__)
