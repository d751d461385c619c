"""Simulation: check joint targets in PyBullet and record demonstrations there.

pybullet itself is imported only when a check or a recording runs, so importing this package
needs only torch and numpy.
"""

from torchpwlfd.sim.pybullet_check import (
    PHYSICS_HZ,
    BatchSimulationReport,
    Collision,
    JointLimitViolation,
    ObstacleDistance,
    SimulationReport,
    check_in_pybullet,
)
from torchpwlfd.sim.recorder import (
    DEFAULT_DEMONSTRATION_CSV,
    DEFAULT_JOINT_DEMONSTRATION_CSV,
    DEFAULT_WAYPOINTS,
    default_demonstration,
    default_joint_demonstration,
    minimum_jerk_path,
    record_demonstration,
    write_default_demonstration,
    write_default_joint_demonstration,
)

__all__ = [
    "check_in_pybullet",
    "SimulationReport",
    "BatchSimulationReport",
    "Collision",
    "JointLimitViolation",
    "ObstacleDistance",
    "PHYSICS_HZ",
    "record_demonstration",
    "minimum_jerk_path",
    "default_demonstration",
    "write_default_demonstration",
    "DEFAULT_WAYPOINTS",
    "DEFAULT_DEMONSTRATION_CSV",
    "default_joint_demonstration",
    "write_default_joint_demonstration",
    "DEFAULT_JOINT_DEMONSTRATION_CSV",
]
