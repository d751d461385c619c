"""Bad input to ViaPoints."""

from __future__ import annotations

import torch

import torchpwlfd as tp

from .battery import bad, bad_input_test, F64, INF, mutation, mutation_test, NAN, TE, VE


# --- ViaPoints -------------------------------------------------------------------------------
bad("vias-nothing", VE, "ViaPoints needs at least one", lambda c: tp.ViaPoints(t=[0.5]))
bad("vias-inf-y", VE, "y contains Inf", lambda c: tp.ViaPoints(t=[0.5], y=[[INF, 0.0]]))
bad("vias-nan-t", VE, "t contains NaN", lambda c: tp.ViaPoints(t=[NAN], y=[[0.0, 0.0]]))
bad("vias-inf-t", VE, "t contains NaN or Inf", lambda c: tp.ViaPoints(t=[INF], y=[[0.0, 0.0]]))
bad("vias-t-length", VE, "t has 2 via-point times but", lambda c: tp.ViaPoints(t=[0.2, 0.5], y=[[0.0, 0.0]]))
bad("vias-y-1d", VE, r"y must have shape \(\*B, M, D\)", lambda c: tp.ViaPoints(t=[0.5], y=[0.0, 0.0]))
bad("vias-field-shapes", VE, "direction has shape", lambda c: tp.ViaPoints(t=[0.5], y=[[0.0, 0.0]], direction=[[1.0, 0.0, 0.0]]))
bad("vias-zero-direction", VE, "direction has a zero-length row", lambda c: tp.ViaPoints(t=[0.5], direction=[[0.0, 0.0]]))
bad("vias-partly-nan-direction", VE, "direction rows must be all finite or all NaN",
    lambda c: tp.ViaPoints(t=[0.5], direction=[[NAN, 1.0]]))
bad("vias-direction-and-velocity", VE, "a direction or a velocity, not both",
    lambda c: tp.ViaPoints(t=[0.5], direction=[[1.0, 0.0]], velocity=[[1.0, 0.0]]))
bad("vias-speed-negative", VE, "speed must be positive", lambda c: tp.ViaPoints(t=[0.5], direction=[[1.0, 0.0]], speed=-1.0))
bad("vias-speed-without-direction", VE, "speed is given but no direction", lambda c: tp.ViaPoints(t=[0.5], y=[[0.0, 0.0]], speed=1.0))
bad("vias-noise-negative", VE, "noise must be non-negative", lambda c: tp.ViaPoints(t=[0.5], y=[[0.0, 0.0]], noise=-1.0))
bad("vias-noise-shape", VE, "noise must broadcast", lambda c: tp.ViaPoints(t=[0.5], y=[[0.0, 0.0]], noise=torch.ones(3)))
bad("vias-noise-nan", VE, "noise contains NaN", lambda c: tp.ViaPoints(t=[0.5], y=[[0.0, 0.0]], noise=NAN))
bad("vias-empty", VE, r"M = 0", lambda c: tp.ViaPoints(t=torch.empty(0), y=torch.empty(0, 2)))
bad("vias-no-dims", VE, r"D >= 1", lambda c: tp.ViaPoints(t=[0.5], y=torch.empty(1, 0)))
bad("vias-t-batch-mismatch", VE, "does not broadcast against the via-point batch",
    lambda c: tp.ViaPoints(t=torch.zeros(3, 1), y=torch.zeros(2, 1, 2)))
bad("vias-complex", TE, "y must be real", lambda c: tp.ViaPoints(t=[0.5], y=torch.zeros(1, 2, dtype=torch.complex64)))
bad("vias-string", TE, "y must be a real numeric array", lambda c: tp.ViaPoints(t=[0.5], y="abc"))
bad("vias-meta-y", VE, "y is on the 'meta' device", lambda c: tp.ViaPoints(t=[0.5], y=torch.zeros(1, 2, device="meta")))
bad("vias-meta-t", VE, "t is on the 'meta' device",
    lambda c: tp.ViaPoints(t=torch.zeros(1, device="meta"), y=torch.zeros(1, 2)))

@mutation("ViaPoints")
def _(c, x):
    tp.ViaPoints(t=x(torch.tensor([0.3, 0.6], dtype=F64)), y=x(torch.ones(2, 2, dtype=F64)),
                 direction=x(torch.tensor([[3.0, 4.0], [NAN, NAN]], dtype=F64)), speed=x(torch.ones(2, dtype=F64)),
                 noise=x(torch.zeros(2, 2, dtype=F64)))


test_bad_input = bad_input_test(__name__)
test_caller_tensors_are_never_mutated = mutation_test(__name__)
