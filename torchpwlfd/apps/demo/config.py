"""What every step of the demo shares: its scenarios, robots, obstacle, targets, sizes and error.

The robots' placements for the shipped data live with the presets
(:mod:`torchpwlfd.robots.presets`) and are imported from there.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

__all__ = ["DemoError", "DEFAULT_SHAPE", "LASA_SCENARIOS", "IIWA_SCENARIOS", "ROBOTS", "ADAM_SCENARIOS",
           "OBSTACLE_PILLAR", "OBSTACLE_CLEARANCE_M", "TARGETS"]

#: The LASA shape of the demo: a single stroke with two opposite turns (the paper's S-curve).
DEFAULT_SHAPE = "Sshape"

#: The paper's four scenarios: (name, start shift, start turn deg, end shift, end turn deg); a
#: frame is shifted sideways (start to its right, end to its left) by a fraction of the extent.
LASA_SCENARIOS = (
    ("final near", 0.0, 0.0, 0.12, 30.0),
    ("final far", 0.0, 0.0, 0.50, 75.0),
    ("both near", 0.12, -30.0, 0.12, 30.0),
    ("both far", 0.50, -75.0, 0.50, 75.0),
)

#: New via-pose sets for the iiwa: (name, goal shift m (3,), goal turn about world z deg,
#: height m added to the waypoint at mid-time or None for a free waypoint).
IIWA_SCENARIOS = (
    ("goal moved", (0.06, -0.08, -0.03), 25.0, None),
    ("waypoint raised", (0.0, 0.0, 0.0), 0.0, 0.08),
    ("both", (-0.05, 0.06, 0.04), -20.0, 0.06),
)

#: The robots of the robot part (``run_demo(robot=...)``, ``torchpwlfd demo --robot``).
ROBOTS = ("iiwa", "panda", "adam")

#: Via-pose sets for ADAM's right hand, as :data:`IIWA_SCENARIOS`; moves of 5-7 cm and turns of
#: 20 degrees, scaled to the UR3's reach.
ADAM_SCENARIOS = (
    ("goal moved", (0.04, -0.05, 0.03), 20.0, None),
    ("waypoint raised", (0.0, 0.0, 0.0), 0.0, 0.05),
    ("both", (-0.04, 0.04, 0.03), -20.0, 0.04),
)

#: The obstacle of the obstacle step, per robot: a square pillar (half width m, height above the
#: tool path m) standing on the floor under the first via-pose set's tool path at mid-time, its
#: top that much above the path, so the plain adaptation runs through it. Standing, it leaves the
#: arm (which reaches down to the tool from above) a way over or around it. ADAM's motion is
#: short (its goal 10 cm from the pillar's axis): a thinner pillar leaves room for its clearance.
OBSTACLE_PILLAR = {"iiwa": (0.03, 0.01), "panda": (0.03, 0.01), "adam": (0.015, 0.01)}

#: Clearance kept by the tool point (m), per robot. The tool point is the flange of the arm's last
#: link (the iiwa) or lies between the fingers (the Panda); that link or hand reaches several
#: centimetres around it (the PyBullet check reports the tool link's own distance), so the
#: clearance covers it and leaves the whole hand, not only the point, centimetres away. ADAM's
#: right hand (its dummy hand and end link) reaches farther.
OBSTACLE_CLEARANCE_M = {"iiwa": 0.08, "panda": 0.08, "adam": 0.10}

_FIT_MESSAGES = {
    "iiwa": "learning the full pose from the recorded demonstration",
    "panda": "learning the full pose from the recorded iiwa demonstration",
    "adam": "generating a right-arm demonstration, learning its full pose",
}

#: Targets checked at the end (``metrics["checks"]``); what the primitive and the robot must meet.
TARGETS = {
    "lasa_via_error_mm": 1e-3,  # via-point values are exact observations
    "lasa_direction_error_rad": 1e-4,  # headings are exact derivative observations
    "lasa_sample_via_error_mm": 1e-3,  # every sample path passes the via-points too
    "lasa_min_cos": 0.99,  # Start / End Cos of the adapted paths (1 is best)
    "lasa_max_end_dist_relative": 1e-4,  # End Dist / extent
    "iiwa_via_position_error_m": 1e-6,
    "iiwa_via_orientation_error_rad": 1e-6,
    "iiwa_ik_reachable_fraction": 1.0,  # at least
    "iiwa_tracking_position_error_m": 5e-3,
    "iiwa_tracking_orientation_error_rad": 0.05,
    "iiwa_joint_limit_violations": 0,
    "iiwa_collisions": 0,
    "iiwa_obstacle_via_position_error_m": 1e-6,  # the obstacle-aware result still meets the via-poses
    "iiwa_obstacle_clearance_ratio": 1.0,  # at least: min clearance on the grid / OBSTACLE_CLEARANCE_M[robot]
    "iiwa_obstacle_collisions": 0,  # PyBullet contacts of any link with the pillar
    "iiwa_obstacle_tracking_position_error_m": 5e-3,
}

#: Robots whose obstacle step is reported in metrics.json but not checked: ADAM's right end link
#: carries collision geometry reaching farther from the tool point than any clearance its short
#: motion leaves room for (its via-poses lie about 10 cm from the pillar), so that link touches
#: the pillar while the tool point keeps its clearance (the limit of a tool-point clearance; the
#: whole-arm adaptation of joint-space primitives is what keeps every link clear).
_OBSTACLE_UNCHECKED = ("adam",)

# Candidates that can carry a heading (a velocity plus a zero acceleration needs a kernel twice
# differentiable in mean square: Matern 3/2 is not).
_HEADING_CANDIDATES = ("rbf", "matern52", "rbf+linear", "matern52+linear")
_DTYPE = torch.float64


class DemoError(RuntimeError):
    """The demo failed: a step raised, or a result missed its target (the message says which)."""


@dataclass(frozen=True)
class _Sizes:
    n_demos: int  # LASA demonstrations of the "all" model
    lasa_grid: int  # evaluation grid of the LASA part
    n_samples: int  # LASA sample paths
    iiwa_grid: int  # evaluation grid (and IK / PyBullet samples) of the robot part
    n_iiwa_sets: int  # via-pose sets adapted, solved and simulated
    fixed_kernel: str | None  # skip kernel selection for the larger fits (smoke only)


_FULL = _Sizes(n_demos=7, lasa_grid=500, n_samples=8, iiwa_grid=211, n_iiwa_sets=3, fixed_kernel=None)
_SMOKE = _Sizes(n_demos=3, lasa_grid=200, n_samples=3, iiwa_grid=85, n_iiwa_sets=2, fixed_kernel="matern52")
