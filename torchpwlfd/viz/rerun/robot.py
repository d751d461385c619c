"""Entity writer for the robot: joint angles as series (``robot/{name}[/b]/joint_j``) and the
simulated end-effector path (a trajectory, ``world/simulated``)."""

from __future__ import annotations

from typing import Any

from torchpwlfd.viz._arrays import numpy_of
from torchpwlfd.viz.rerun.common import PALETTE, check_name, grid_times, set_suffixes
from torchpwlfd.viz.rerun.trajectories import TrajectoryWriter
from torchpwlfd.viz.rerun.world import World

__all__ = ["RobotWriter"]


class RobotWriter:
    """Logs joint targets and simulated paths into a :class:`~torchpwlfd.viz.rerun.world.World`."""

    def __init__(self, world: World, trajectories: TrajectoryWriter):
        self.world = world
        self.trajectories = trajectories

    def log_joint_targets(self, t: Any, q: Any, *, name: str = "joint_targets") -> None:
        """Log joint angles as one time series per joint: ``robot/{name}[/b]/joint_j``.

        Args:
            t: `(T,)` times, seconds.
            q: `(*B, T, J)` joint angles in radians (`J = 7` for the iiwa); joints numbered from 1
                as in the URDF (``lbr_iiwa_joint_1`` ...).
            name: group name, e.g. ``"joint_targets"`` or ``"simulated_joints"``.

        Raises:
            ValueError: shapes that do not agree, bad times.
        """
        check_name(name)
        q = numpy_of(q, "q")
        if q.ndim < 2:
            raise ValueError(f"q must have shape (*B, T, J), got {q.shape}")
        batch_shape, n_times, n_joints = q.shape[:-2], q.shape[-2], q.shape[-1]
        times = grid_times(t, "t", n_times)
        flat = q.reshape(-1, n_times, n_joints)
        for b, suffix in enumerate(set_suffixes(tuple(batch_shape))):
            group = f"robot/{name}{suffix}"
            if group not in self.world.robot_groups:
                self.world.robot_groups.append(group)
            for j in range(n_joints):
                self.world.series(f"{group}/joint_{j + 1}", times, flat[b][:, j],
                                  color=PALETTE[j % len(PALETTE)], label=f"joint {j + 1}", width=1.5)

    def log_simulated(self, t: Any, position: Any, quaternion: Any = None, *, name: str = "simulated") -> None:
        """Log the simulated end-effector path `(*B, T, 3)` (and `(*B, T, 4)` xyzw) like a trajectory."""
        self.trajectories.log_trajectory(name, t, position, quaternion)
