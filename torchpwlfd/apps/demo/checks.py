"""The demo's checks: every number of metrics.json that has a target, with its verdict."""

from __future__ import annotations

import math
from typing import Any

import torch

from torchpwlfd.apps.demo.config import _OBSTACLE_UNCHECKED, OBSTACLE_CLEARANCE_M, ROBOTS, TARGETS

__all__ = ["robot_targets"]


def robot_targets(robot: str = "iiwa") -> dict[str, float]:
    """The targets checked for ``robot`` (``metrics["checks"]``): the LASA ones and those of
    :data:`TARGETS` for the iiwa, under the robot's prefix (``panda_tracking_position_error_m``, ...).

    Raises:
        ValueError: ``robot`` is not one of :data:`ROBOTS`.
    """
    if robot not in ROBOTS:
        raise ValueError(f"robot must be one of {', '.join(ROBOTS)}, got {robot!r}")
    return {(name if name.startswith("lasa_") else robot + name.removeprefix("iiwa")): limit
            for name, limit in TARGETS.items() if not (robot in _OBSTACLE_UNCHECKED and name.startswith("iiwa_obstacle_"))}


def _checks(lasa: dict[str, Any], part: dict[str, Any], robot: str = "iiwa") -> dict[str, dict[str, Any]]:
    obstacle = part.get("obstacle", {})
    values = {
        "lasa_via_error_mm": (lasa["via_error_mm"], "<="),
        "lasa_direction_error_rad": (lasa["direction_error_rad"], "<="),
        "lasa_sample_via_error_mm": (lasa["sample_paths"]["via_error_mm"], "<="),
        "lasa_min_cos": (lasa["min_cos"], ">="),
        "lasa_max_end_dist_relative": (lasa["max_end_dist_mm"] / lasa["extent_mm"], "<="),
        f"{robot}_via_position_error_m": (part["via_position_error_m"], "<="),
        f"{robot}_via_orientation_error_rad": (part["via_orientation_error_rad"], "<="),
        f"{robot}_ik_reachable_fraction": (part["ik_reachable_fraction"], ">="),
        f"{robot}_tracking_position_error_m": (part["tracking_max_position_error_m"], "<="),
        f"{robot}_tracking_orientation_error_rad": (part["tracking_max_orientation_error_rad"], "<="),
        f"{robot}_joint_limit_violations": (part["joint_limit_violations"], "<="),
        f"{robot}_collisions": (part["collisions"], "<="),
        f"{robot}_obstacle_via_position_error_m": (obstacle.get("via_position_error_m", math.nan), "<="),
        f"{robot}_obstacle_clearance_ratio": (obstacle.get("min_clearance_m", math.nan) / OBSTACLE_CLEARANCE_M[robot], ">="),
        f"{robot}_obstacle_collisions": (obstacle.get("collisions", math.nan), "<="),
        f"{robot}_obstacle_tracking_position_error_m": (obstacle.get("tracking_max_position_error_m", math.nan), "<="),
    }
    targets = robot_targets(robot)
    checks = {}
    for name, (value, comparison) in values.items():
        if name not in targets:
            continue
        limit = targets[name]
        value = float(value)
        passed = math.isfinite(value) and (value <= limit if comparison == "<=" else value >= limit)
        checks[name] = {"value": value, "limit": float(limit), "comparison": comparison, "passed": bool(passed)}
    return checks


def _plain(value: Any) -> Any:
    """Tensors and numpy scalars -> Python numbers, recursively (for ``json.dumps``)."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, torch.Tensor):
        return _plain(value.tolist())
    if hasattr(value, "item") and not isinstance(value, (str, bytes)):
        return value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value
