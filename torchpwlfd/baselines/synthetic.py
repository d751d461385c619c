"""TP-GMM trained on synthetic demonstrations made from a single one.

A task-parameterized model learns *which frame matters when* from the variation between
demonstrations; one demonstration has none. The remedy compared in the paper (in the spirit of
Zhu, Gienger, Kober, "Learning task-parameterized skills from few demonstrations", RA-L 2022) is to
create the variation: move the demonstration's frames at random and deform the demonstration so
that it follows them, then train an ordinary TP-GMM (:mod:`torchpwlfd.baselines.tpgmm`) on the
synthetic set.

Deformation used here (:func:`deform_to_frames`): with ``T_s`` and ``T_e`` the rigid motions taking
the original start and end frames to the perturbed ones, and ``s(tau)`` the quintic smoothstep
``10 tau^3 - 15 tau^4 + 6 tau^5`` of the normalised time ``tau`` in [0, 1],

    x_new(t) = (1 - s(tau)) T_s(x(t)) + s(tau) T_e(x(t)).

The beginning moves with the start frame and the end with the end frame (``s`` and its first two
derivatives vanish at the ends, so the endpoints and their directions of travel go exactly with
their frames), and the middle blends the two.
"""

from __future__ import annotations

import math
from typing import Any

import torch

from torchpwlfd._validation import as_float_tensor, check_times
from torchpwlfd.baselines.frames import Frame, TaskParameterizedMethod, as_frames, rotation_matrix_2d
from torchpwlfd.baselines.tpgmm import TaskParameterizedGMM

__all__ = ["deform_to_frames", "smoothstep", "perturb_frame", "SyntheticTaskParameterizedGMM"]


def smoothstep(tau: torch.Tensor) -> torch.Tensor:
    """Quintic smoothstep ``10 tau^3 - 15 tau^4 + 6 tau^5`` of ``tau`` clamped to [0, 1]."""
    tau = tau.clamp(0.0, 1.0)
    return tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)


def deform_to_frames(positions: Any, t: Any, source_frames: Any, target_frames: Any) -> torch.Tensor:
    """Deform a demonstration from its (start, end) frames to new (start, end) frames.

    Args:
        positions: `(N, D)` the demonstration.
        t: `(N,)` its times (seconds), strictly increasing.
        source_frames: ``(start, end)`` frames the demonstration was recorded in.
        target_frames: ``(start, end)`` frames to deform it to.

    Returns:
        `(N, D)` ``(1 - s) T_s(x) + s T_e(x)`` (see the module docstring).

    Raises:
        ValueError: not exactly two frames each, or shapes that disagree.
    """
    y = as_float_tensor(positions, "positions", dtype=torch.float64)
    times = check_times(as_float_tensor(t, "t", dtype=torch.float64), "t", min_length=2)
    source = as_frames(source_frames, "source_frames")
    target = as_frames(target_frames, "target_frames")
    if len(source) != 2 or len(target) != 2:
        raise ValueError("source_frames and target_frames must each be (start, end)")
    if y.dim() != 2 or y.shape[0] != times.shape[0] or y.shape[1] != source[0].dim or target[0].dim != source[0].dim:
        raise ValueError(
            f"positions must have shape (N, D) matching t (N = {times.shape[0]}) and the frames' D, got {tuple(y.shape)}"
        )
    moved_start = target[0].to_global(source[0].to_local(y))
    moved_end = target[1].to_global(source[1].to_local(y))
    s = smoothstep((times - times[0]) / (times[-1] - times[0])).unsqueeze(-1)
    return (1.0 - s) * moved_start + s * moved_end


def perturb_frame(frame: Frame, max_offset: float, max_rotation: float, generator: torch.Generator) -> Frame:
    """A 2-D frame moved uniformly within a disc of radius ``max_offset`` and turned uniformly
    within ``[-max_rotation, max_rotation]`` radians about its origin."""
    u = torch.rand(3, generator=generator, dtype=torch.float64, device=generator.device)
    radius = max_offset * math.sqrt(float(u[0]))
    angle = 2.0 * math.pi * float(u[1])
    offset = frame.origin.new_tensor([radius * math.cos(angle), radius * math.sin(angle)])
    turn = (2.0 * float(u[2]) - 1.0) * max_rotation
    return Frame(frame.origin + offset, rotation_matrix_2d(frame.rotation.new_tensor(turn)) @ frame.rotation)


class SyntheticTaskParameterizedGMM(TaskParameterizedMethod):
    """TP-GMM learned from synthetic demonstrations generated around each given demonstration.

    Args:
        n_synthetic: synthetic demonstrations per given demonstration (the original is kept too).
        max_offset: largest frame displacement, as a fraction of the demonstration's extent
            (bounding-box diagonal).
        max_rotation: largest frame rotation, radians.
        generator: random source of the perturbations; ``None`` makes a fresh
            ``torch.Generator`` with torch's default seed (reproducible).
        **tpgmm: passed to :class:`~torchpwlfd.baselines.tpgmm.TaskParameterizedGMM`
            (``n_components``, ``reg_covar``, ``max_iter``, ``tol``).

    Only 2-D demonstrations with two frames (start, end) are supported (the deformation and the
    rotations are planar). After :meth:`fit`, ``model_`` is the trained TP-GMM and
    ``synthetic_positions_`` `(K (1 + n_synthetic), N, 2)` the training set.
    """

    name = "tp-gmm-synthetic"

    def __init__(
        self,
        n_synthetic: int = 30,
        max_offset: float = 0.6,
        max_rotation: float = math.pi / 2,
        generator: torch.Generator | None = None,
        **tpgmm: Any,
    ):
        super().__init__()
        if isinstance(n_synthetic, bool) or not isinstance(n_synthetic, int) or n_synthetic < 1:
            raise ValueError(f"n_synthetic must be a positive int, got {n_synthetic!r}")
        if not max_offset >= 0:
            raise ValueError(f"max_offset must be non-negative, got {max_offset!r}")
        if not 0 <= max_rotation <= math.pi:
            raise ValueError(f"max_rotation must lie in [0, pi], got {max_rotation!r}")
        if generator is not None and not isinstance(generator, torch.Generator):
            raise TypeError(f"generator must be a torch.Generator or None, got {type(generator).__name__}")
        self.n_synthetic = n_synthetic
        self.max_offset = float(max_offset)
        self.max_rotation = float(max_rotation)
        self.generator = generator if generator is not None else torch.Generator()
        self.model_ = TaskParameterizedGMM(**tpgmm)

    def _fit(self, positions: torch.Tensor, t: torch.Tensor, frames: list[list[Frame]]) -> None:
        if positions.shape[-1] != 2 or len(frames[0]) != 2:
            raise ValueError("SyntheticTaskParameterizedGMM needs 2-D demonstrations with two frames (start, end)")
        demos, demo_frames = [], []
        for y, source in zip(positions, frames):
            extent = float((y.amax(0) - y.amin(0)).norm())
            demos.append(y)
            demo_frames.append(source)
            for _ in range(self.n_synthetic):
                target = [perturb_frame(f, self.max_offset * extent, self.max_rotation, self.generator) for f in source]
                demos.append(deform_to_frames(y, t, source, target))
                demo_frames.append(target)
        self.synthetic_positions_ = torch.stack(demos)
        self.model_.fit(self.synthetic_positions_, t, demo_frames)

    def _adapt(self, frames: list[Frame], t: torch.Tensor) -> torch.Tensor:
        return self.model_.adapt(frames, t)
