"""Check joint targets in PyBullet: replay, tracking error, joint limits, collisions, via-points.

PyBullet runs in DIRECT mode (no GUI) on the URDF of the :class:`torchpwlfd.robots.Arm` (mesh paths
resolved through its ``package_dirs``, meshes that cannot be found dropped), with the arm's base
pose and tool frame, gravity on, physics at 240 Hz. The arm's joints are found by name; joints of
the URDF outside the arm's chain (fingers, a second arm) are held at 0 (or their nearest limit). The targets are replayed
on the trajectory's own clock: at every physics step the joint target is the linear interpolation
of the targets at that time.

**Controller.** Each joint is driven by PyBullet's ``POSITION_CONTROL`` motor with
``positionGain = velocityGain = 1`` and the URDF effort limit as the maximal force. Bullet's motor
asks for the joint velocity ``kp (q_target - q) / dt + (1 - kd) qdot + kd qdot_target``; with
``kp = kd = 1`` and ``qdot_target = 0`` that is exactly the velocity that reaches the next target
in one physics step, a stiff position servo like the iiwa's own. PyBullet's defaults
(``positionGain = 0.1``) lag by about 30 mrad on a 0.75 rad/s motion; feeding the target velocity
forward with ``kd = 1`` leads by ``qdot dt``. What remains as tracking error is what the effort
limits, the simulated joint limits and contacts do not allow. The joints are reset to the first
target (zero velocity) before the replay.

**Collisions** are geometric queries (``getClosestPoints`` with distance 0) at every physics step:
between links of the robot that are more than one arm joint apart (``|k_a - k_b| >= 2``, ``k`` the
number of the arm's joints between the URDF root and the link; neighbours touch by construction),
which includes the robot's parts outside the chain (``k = 0``: its torso, another arm), and between
every link and each obstacle. Links without collision geometry are listed in the report. Obstacles also collide physically, so a collision shows up in the tracking error too;
self-collisions do not act physically (PyBullet's default), they are only reported.

**Obstacles** are :mod:`torchpwlfd.obstacles` shapes (:class:`~torchpwlfd.obstacles.Sphere`,
:class:`~torchpwlfd.obstacles.Box`, :class:`~torchpwlfd.obstacles.Capsule`, loaded with
:func:`torchpwlfd.obstacles.create_body`, so PyBullet's geometry is the one the adaptation kept its
clearance from), boxes given as tuples, or URDF files. At every physics step each obstacle is
queried once with ``getClosestPoints`` up to ``obstacle_query_distance``: the closest distance of
every robot link to it gives the contacts (distance <= 0) and the report's closest approach per
obstacle (:class:`ObstacleDistance`, the tool's link apart from the others) and the per-sample
minimum distance ``min_obstacle_distance``.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from typing import Any, Sequence

import torch

from torchpwlfd.sim import trust as _trust
# the modules of the check; their names stay importable from here (private ones included)
from torchpwlfd.sim.replay import (  # noqa: F401
    _aggregate_collisions,
    _check_arguments,
    _check_via_times,
    _commanded_poses,
    _geodesic,
    _interpolate_quaternions,
    _interpolate_rows,
    _limit_violations,
    _nearest_step_minimum,
    _obstacle_distances,
    _replay,
    _report,
    _sample_times,
    _via_errors,
    _via_point_arrays,
)
from torchpwlfd.sim.reports import (  # noqa: F401
    BatchSimulationReport,
    Collision,
    JointLimitViolation,
    ObstacleDistance,
    SimulationReport,
    _trust_summary,
)
from torchpwlfd.sim.world import (  # noqa: F401
    _QUERY_MARGIN,
    _UNLIMITED_FORCE,
    DEFAULT_OBSTACLE_QUERY_DISTANCE,
    DEFAULT_SAMPLE_PERIOD,
    PHYSICS_HZ,
    _Obstacle,
    _obstacle_list,
    _pose_part,
    _pybullet,
    _World,
)

__all__ = [
    "check_in_pybullet",
    "SimulationReport",
    "BatchSimulationReport",
    "Collision",
    "JointLimitViolation",
    "ObstacleDistance",
    "PHYSICS_HZ",
]

logger = logging.getLogger(__name__)


def _replay_trust(world: _World, mode: str) -> tuple[_trust.ReplayTrust, str]:
    """What PyBullet's model of the arm lacks, the replay mode that runs, and one warning where
    the replay cannot be trusted."""
    trust = _trust.assess(world)
    chosen = _trust.choose_mode(mode, trust)
    if not trust.trustworthy:
        logger.warning("check_in_pybullet (%s replay): %s", chosen, " ".join(w + "." for w in trust.warnings(chosen)))
    return trust, chosen


def check_in_pybullet(
    robot: Any,
    q: Any,
    position: Any = None,
    quaternion: Any = None,
    times: Any = None,
    obstacles: Sequence[Any] = (),
    via_points: Any = None,
    tolerance: tuple[float, float] = (5e-3, 0.05),
    *,
    joint_limit_tolerance: float = 1e-6,
    position_gain: float = 1.0,
    velocity_gain: float = 1.0,
    physics_hz: float = PHYSICS_HZ,
    obstacle_query_distance: float = DEFAULT_OBSTACLE_QUERY_DISTANCE,
    mode: str = "auto",
) -> SimulationReport | BatchSimulationReport:
    """Replay joint targets in PyBullet and report tracking error, limits, collisions and via-points.

    Args:
        robot: a :class:`torchpwlfd.robots.Arm` (its URDF, base pose, tool frame, joints by name and
            limits are used).
        q: `(T, J)` or `(*B, T, J)` joint targets (rad). Targets outside the joint limits are
            reported in ``joint_limit_violations`` (source ``"target"``), not clamped here.
        position: `(*B, T, 3)` commanded tool positions (m, world frame), e.g. the adapted
            trajectory the targets came from; default forward kinematics of ``q``.
        quaternion: `(*B, T, 4)` commanded unit xyzw orientations; default from ``q``.
            Give both or neither.
        times: `(T,)` or `(*B, T)` strictly increasing sample times (s); default
            ``0.01 * arange(T)``. The replay follows this clock; targets between samples are
            interpolated linearly.
        obstacles: an obstacle or a sequence of them, all fixed in the world: unbatched 3-D
            :class:`~torchpwlfd.obstacles.Sphere` / :class:`~torchpwlfd.obstacles.Box` /
            :class:`~torchpwlfd.obstacles.Capsule` (m, the shapes ``model.adapt(...,
            obstacles=...)`` avoids), boxes ``(half_extents (3,), position (3,), quaternion (4,))``
            (m, xyzw) and/or URDF paths (or ``(path, position, quaternion)``). Contacts with them
            are in ``collisions``, the closest approach to each in ``obstacle_distances``.
        via_points: an object with ``.t (M,)|(*B, M)``, ``.position (*B, M, 3)``,
            ``.quaternion (*B, M, 4)`` (e.g. ``tp.PoseViaPoints``; NaN = that part free) or a
            sequence of ``(time, position, quaternion)``; each is checked against the simulated
            pose at its time.
        tolerance: (position m, orientation rad) for via-points and for ``report.ok``'s tracking check.
        joint_limit_tolerance: rad; values beyond a limit by more than this are violations.
        position_gain, velocity_gain: PyBullet motor gains (see the module docstring).
        physics_hz: physics rate (Hz).
        obstacle_query_distance: m, robot-obstacle distances up to this are resolved (farther
            ones are reported as ``inf``); larger costs more per physics step.
        mode: ``"dynamic"`` (the motors above, physics stepped), ``"kinematic"`` (the joints set
            to the interpolated targets at every physics step, then the same collision queries) or
            ``"auto"``: kinematic where PyBullet's model has degenerate inertias (links whose
            meshes were dropped: :mod:`torchpwlfd.sim.trust` explains why), else dynamic. The
            report's ``mode``, ``trustworthy`` and ``warnings`` say what ran and what to doubt.

    Returns:
        A :class:`SimulationReport` for `(T, J)` input, a :class:`BatchSimulationReport` for a batch.
        Tensors are in ``q``'s dtype (CPU).

    Raises:
        ValueError: shapes that do not agree, T < 2, NaN/Inf, non-unit quaternions, bad times,
            via-point times outside the trajectory's time range, bad obstacles, non-positive
            tolerances, an unknown ``mode``.
        TypeError: non-numeric input, malformed obstacles or via-points.
        ImportError: pybullet is not installed.
    """
    q = _check_arguments(robot, q, tolerance, physics_hz, obstacle_query_distance)
    _trust.choose_mode(mode, _trust.ReplayTrust((), ()))  # checks mode before PyBullet starts
    out_dtype, J = q.dtype, robot.n_joints
    batch, T = tuple(q.shape[:-2]), q.shape[-2]
    obstacles = _obstacle_list(obstacles)
    q64 = q.detach().to(device="cpu", dtype=torch.float64)
    commanded_p, commanded_q = _commanded_poses(robot, q64, position, quaternion, batch, T)
    times_t = _sample_times(times, batch, T)
    via_t, via_p, via_q = _via_point_arrays(via_points, batch)

    n = math.prod(batch)
    q_np = q64.reshape(n, T, J).numpy()
    times_np = times_t.reshape(n, T).numpy()
    _check_via_times(via_t, times_np)
    cp_np = commanded_p.reshape(n, T, 3).numpy()
    cq_np = commanded_q.reshape(n, T, 4).numpy()
    lower, upper = robot.joint_lower.double().cpu().numpy(), robot.joint_upper.double().cpu().numpy()

    reports = []
    with _World(robot, obstacles, physics_hz, obstacle_query_distance) as world:
        trust, chosen = _replay_trust(world, mode)
        for i in range(n):
            record = _replay(world, q_np[i], times_np[i], position_gain, velocity_gain, chosen)
            limits = (lower, upper, robot.joint_names, joint_limit_tolerance)
            vias = (via_t[i], via_p[i], via_q[i])
            report = _report(record, times_np[i], q_np[i], cp_np[i], cq_np[i], vias, limits, tolerance, world, out_dtype)
            reports.append(dataclasses.replace(
                report, mode=chosen, trustworthy=trust.trustworthy, warnings=trust.warnings(chosen),
                links_with_degenerate_inertia=trust.links_with_degenerate_inertia,
            ))
    if not batch:
        return reports[0]
    return BatchSimulationReport(reports, batch)
