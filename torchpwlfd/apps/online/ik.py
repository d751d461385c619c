"""The one place the online loop calls the robot's inverse kinematics, configured once from its
settings: a full solve (the cold start) and warm-started tracking steps."""

from __future__ import annotations

from typing import Any

import torch

from torchpwlfd.apps.online.options import LoopOptions

__all__ = ["LoopIK"]


class LoopIK:
    """The robot's IK as the loop uses it.

    Args:
        robot: an arm with ``inverse_kinematics`` and ``track`` (:class:`~torchpwlfd.robots.Arm`).
        options: the loop's settings (``ik_iterations``, the tolerances and the damping).
    """

    def __init__(self, robot: Any, options: LoopOptions):
        self.robot = robot
        self.options = options

    def solve(self, position: torch.Tensor, quaternion: torch.Tensor, q0: torch.Tensor | None) -> Any:
        """The robot's full IK (with restarts) of poses `(..., K, 3)`, `(..., K, 4)` from ``q0``;
        returns its result (``q``, ``position_error``, ``orientation_error``)."""
        return self.robot.inverse_kinematics(position, quaternion, q0=q0)

    def track(self, q: torch.Tensor, target_p: torch.Tensor, target_q: torch.Tensor
              ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Warm-started steps of the robot's IK core on all poses `(K, 3)`, `(K, 4)` at once, from
        joints `(K, J)`, inside the limits (:meth:`~torchpwlfd.robots.Arm.track`: at most
        ``ik_iterations`` steps, each pose stopping within 0.1x the tolerances).

        Returns the joints, the final position (m) and orientation (rad) errors `(K,)` and the
        residual `(K, 6)` they are the norms of.
        """
        options = self.options
        return self.robot.track(
            q,
            target_p,
            target_q,
            iterations=options.ik_iterations,
            position_tolerance=options.position_tolerance,
            orientation_tolerance=options.orientation_tolerance,
            damping=options.damping,
            lm_damping=options.lm_damping,
            return_residual=True,
        )

    def within(self, position_error: torch.Tensor, orientation_error: torch.Tensor) -> bool:
        """Whether every pose error `(K,)` is within the tolerances."""
        options = self.options
        return bool(((position_error <= options.position_tolerance)
                     & (orientation_error <= options.orientation_tolerance)).all())

    def badness(self, position_error: torch.Tensor, orientation_error: torch.Tensor) -> float:
        """Worst pose error over the horizon in units of the tolerances."""
        options = self.options
        return float(torch.maximum(position_error / options.position_tolerance,
                                   orientation_error / options.orientation_tolerance).max())
