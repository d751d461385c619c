"""``torchpwlfd demo``, the main job end to end: now :mod:`torchpwlfd.apps.demo`, one module per step.

This path keeps working: it re-exports the demo's names (and, for code that reached into it, the
steps' own), and the robots' placements of :mod:`torchpwlfd.robots.presets`.
"""

from torchpwlfd._c_output import _c_output_discarded, _import_pybullet_quietly  # noqa: F401
from torchpwlfd.apps.demo.checks import _checks, _plain, robot_targets  # noqa: F401
from torchpwlfd.apps.demo.config import (  # noqa: F401
    _DTYPE,
    _FIT_MESSAGES,
    _FULL,
    _HEADING_CANDIDATES,
    _OBSTACLE_UNCHECKED,
    _SMOKE,
    ADAM_SCENARIOS,
    DEFAULT_SHAPE,
    IIWA_SCENARIOS,
    LASA_SCENARIOS,
    OBSTACLE_CLEARANCE_M,
    OBSTACLE_PILLAR,
    ROBOTS,
    TARGETS,
    DemoError,
    _Sizes,
)
from torchpwlfd.apps.demo.figures import lasa_figures, robot_figures  # noqa: F401
from torchpwlfd.apps.demo.lasa import (  # noqa: F401
    _frame_shift,
    _lasa_adapt,
    _lasa_fit_all,
    _lasa_fit_one,
    _lasa_part,
    _lasa_scenarios,
    _lasa_via_sets,
)
from torchpwlfd.apps.demo.obstacle_step import _obstacle_step, _pillar, _plain_report  # noqa: F401
from torchpwlfd.apps.demo.recordings import _lasa_recording, _robot_recording  # noqa: F401
from torchpwlfd.apps.demo.results import _LasaAdaptation, _ObstacleRun, _RobotSetup  # noqa: F401
from torchpwlfd.apps.demo.robot import (  # noqa: F401
    _adam_demonstration,
    _demonstration_csv,
    _joint_range_used,
    _robot_adapt,
    _robot_fit,
    _robot_part,
    _robot_setup,
    _robot_summary,
    _via_poses,
)
from torchpwlfd.apps.demo.run import _check_robot, _no_geometry_note, _obstacle_note, _run, run_demo  # noqa: F401
from torchpwlfd.apps.demo.steps import ProgressCallback, _stderr_line, _Steps, logger  # noqa: F401
from torchpwlfd.robots.presets import (  # noqa: F401
    ADAM_DEMO_DURATION_S,
    ADAM_DEMO_RATE_HZ,
    ADAM_JOINT_WAYPOINTS,
    PANDA_BASE_POSITION,
    PANDA_TOOL_QUATERNION,
)

__all__ = ["run_demo", "DemoError", "DEFAULT_SHAPE", "LASA_SCENARIOS", "IIWA_SCENARIOS", "TARGETS", "ROBOTS",
           "PANDA_BASE_POSITION", "PANDA_TOOL_QUATERNION", "ADAM_SCENARIOS", "ADAM_JOINT_WAYPOINTS", "robot_targets",
           "OBSTACLE_PILLAR", "OBSTACLE_CLEARANCE_M"]
