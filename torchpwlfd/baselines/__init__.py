"""The methods the paper compares against (Table I), each in its standard formulation.

- :class:`TaskParameterizedGMM` — TP-GMM learned by EM in every frame jointly, reproduced by the
  product of the frames' Gaussians and GMR on time (Calinon 2016).
- :class:`TaskParameterizedProMP` — a ProMP weight distribution per frame, product of the frames'
  Gaussians, via-point conditioning (Paraschos et al. 2013).
- :class:`TaskParameterizedGPR` — GPR from the frames to GMM trajectory models, then GMR
  (Calinon 2016, "GPR used for task adaptation").
- :class:`SyntheticTaskParameterizedGMM` — TP-GMM trained on synthetic demonstrations made by
  deforming one demonstration into randomly moved frames.

All share :class:`TaskParameterizedMethod`: ``fit(positions, t, frames)`` then
``adapt(frames, t) -> (T, D)``, with frames as :class:`Frame` ``(origin, rotation)``.
"""

from __future__ import annotations

from torchpwlfd.baselines.frames import (
    Frame,
    TaskParameterizedMethod,
    as_frame,
    as_frames,
    endpoint_frames,
    gaussian_product,
    rotation_matrix_2d,
)
from torchpwlfd.baselines.synthetic import SyntheticTaskParameterizedGMM, deform_to_frames, perturb_frame
from torchpwlfd.baselines.tpgmm import TaskParameterizedGMM, gaussian_mixture_regression
from torchpwlfd.baselines.tpgpr import TaskParameterizedGPR
from torchpwlfd.baselines.tppromp import TaskParameterizedProMP

__all__ = [
    "Frame",
    "TaskParameterizedMethod",
    "as_frame",
    "as_frames",
    "endpoint_frames",
    "gaussian_product",
    "rotation_matrix_2d",
    "TaskParameterizedGMM",
    "gaussian_mixture_regression",
    "TaskParameterizedProMP",
    "TaskParameterizedGPR",
    "SyntheticTaskParameterizedGMM",
    "deform_to_frames",
    "perturb_frame",
]
