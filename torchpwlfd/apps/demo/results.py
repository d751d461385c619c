"""What one step of the demo hands to the next ones (its figures, its recordings, its checks)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch


@dataclass(frozen=True)
class _LasaAdaptation:
    """The LASA part's adaptation, for its figures and its recording."""

    t: torch.Tensor  # (T,) evaluation grid
    mean: torch.Tensor  # (T, 2) learned mean
    var: torch.Tensor  # (T, 2) its variance
    t_via: torch.Tensor  # (2,) via times: start and end
    y_via: torch.Tensor  # (B, 2, 2) via positions per scenario
    d_via: torch.Tensor  # (B, 2, 2) via headings per scenario
    vias: Any  # tp.ViaPoints of all scenarios
    adapted: torch.Tensor  # (B, T, 2) adapted means
    samples: torch.Tensor  # (S, T, 2) sample paths of scenario sample_set
    sample_set: int  # the scenario sampled


@dataclass
class _RobotSetup:
    """The robot of the robot part and the pose demonstration it learns from."""

    name: str  # one of ROBOTS
    arm: Any  # a tp.robots.Arm
    demo: Any  # a tp.PoseDemonstration (m, xyzw)
    source: str  # where the demonstration comes from, for metrics.json
    scenarios: tuple  # as IIWA_SCENARIOS
    q0: torch.Tensor | None  # IK start configuration (None: the arm's rest posture)
    info: dict[str, Any]  # placement and model notes for metrics.json


@dataclass(frozen=True)
class _ObstacleRun:
    """The obstacle step's result, for metrics.json and the recording."""

    obstacle: Any  # the pillar, a tp.obstacles.Box
    position: torch.Tensor  # (T, 3) tool path around it
    quaternion: torch.Tensor  # (T, 4)
    report: Any  # the PyBullet report of [around, plain], a BatchSimulationReport
    summary: dict[str, Any]
