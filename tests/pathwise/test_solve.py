"""The via-point solve (torchpwlfd.pathwise.solve): the reported condition number."""

from __future__ import annotations

import torch

import torchpwlfd as tp

from conftest import solve_tol

from .common import T_VIA, Y_VIA


def test_condition_number_is_reported(model):
    adapted = model.adapt(tp.ViaPoints(t=T_VIA, y=Y_VIA.expand(4, 3, 2)))
    cond = adapted.condition_number()
    assert cond.shape == (4, 2)
    k = model.kernel_(T_VIA, T_VIA)
    # the smallest singular value, computed two ways, is relatively accurate to ~ eps * cond
    torch.testing.assert_close(cond[0], torch.linalg.cond(k), rtol=solve_tol(cond, n=3, paths=2), atol=0)
