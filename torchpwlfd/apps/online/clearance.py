"""The obstacles the online loop keeps its tool point clear of, and the clear adaptation."""

from __future__ import annotations

import math
from typing import Any

import torch

from torchpwlfd.apps.online.results import Blocked

__all__ = ["ObstacleScene"]


class ObstacleScene:
    """3-D obstacles (robot frame) and the clearance (m) kept from them over the remaining horizon.

    Args:
        grid_points: points of the remaining horizon the clearance is checked on.
    """

    def __init__(self, grid_points: int):
        self.grid_points = grid_points
        self.obstacles: list = []
        self.clearance = 0.0

    def __bool__(self) -> bool:
        return bool(self.obstacles)

    def set(self, obstacles: Any, clearance: float | None = None) -> None:
        """Replace the obstacles (a 3-D obstacle, a sequence of them, or None) and optionally the clearance (m).

        Raises:
            ValueError: a clearance that is not a finite non-negative number, or an obstacle that
                is not one 3-D Sphere, Box or Capsule.
        """
        from torchpwlfd.obstacles import Obstacle

        if clearance is not None:
            if (isinstance(clearance, bool) or not isinstance(clearance, (int, float)) or not math.isfinite(clearance)
                    or clearance < 0):
                raise ValueError(f"clearance must be a finite non-negative number (m), got {clearance!r}")
            self.clearance = float(clearance)
        items = [] if obstacles is None else [obstacles] if isinstance(obstacles, Obstacle) else list(obstacles)
        for i, item in enumerate(items):
            if not isinstance(item, Obstacle) or item.dim != 3 or len(item.batch_shape):
                raise ValueError(f"obstacles[{i}] must be one 3-D Sphere, Box or Capsule, got {item!r}")
        self.obstacles = [o.to(dtype=torch.float64) for o in items]

    def clear(self, position: torch.Tensor) -> bool:
        """Whether tool positions `(K, 3)` keep the clearance from every obstacle."""
        from torchpwlfd.obstacles import signed_distances

        phi, _ = signed_distances(self.obstacles, position.to(torch.float64))
        return bool((phi >= self.clearance).all())

    def adapt(self, primitive: Any, vias: tuple[torch.Tensor, torch.Tensor, torch.Tensor], horizon: torch.Tensor,
              t_now: float, min_gap: float, t_end: float) -> tuple[torch.Tensor, torch.Tensor] | Blocked:
        """:func:`torchpwlfd.obstacles.adapt_pose` of ``primitive`` to the via poses ``vias``
        (times `(V,)` s, positions `(V, 3)`, quaternions `(V, 4)`; possibly none) with the
        clearance checked on the remaining horizon from more than ``min_gap`` s after ``t_now``
        (and its knots); the poses on ``horizon`` `(K,)`, or :class:`Blocked` when no clear plan
        is found."""
        from torchpwlfd.obstacles import adapt_pose
        from torchpwlfd.pose import PoseViaPoints

        # from the next control time on: the robot is at the anchor now, wherever the obstacle is
        ahead = horizon[horizon > t_now + min_gap]
        t_next = float(ahead[0]) if ahead.numel() else t_end
        f64 = dict(dtype=torch.float64, device=horizon.device)
        grid = torch.unique(torch.cat([torch.linspace(t_next, t_end, self.grid_points, **f64), ahead]))
        t_v, p_v, q_v = vias
        if t_v.numel() == 0:
            position, quaternion = primitive.predict(horizon)
            clear = self.clear(primitive.predict(grid)[0])
            return (position, quaternion) if clear else Blocked("the learned motion collides and nothing anchors it")
        try:
            # an escape from an approaching obstacle may need a sharp turn: no smoothness bound here
            # (the IK and the joint limits bound what the robot is asked to do)
            via_poses = PoseViaPoints(t=t_v, position=p_v, quaternion=q_v)
            result = adapt_pose(primitive, via_poses, self.obstacles, self.clearance, t=grid, on_failure="flag",
                                check_vias=False, max_acceleration_ratio=math.inf)
        except ValueError as error:
            return Blocked(str(error))
        if not result.report.all_solved:
            return Blocked(f"no clear plan ({result.report.summary()})")
        return result(horizon)
