"""A simulated "kinesthetic" recorder: drive any PyBullet arm (an :class:`~torchpwlfd.robots.Arm`)
through a smooth joint motion and record the tool poses, as a demonstration recorded by moving a
real arm would be.

The shipped asset ``torchpwlfd/assets/iiwa_recorded_demo.csv`` (a reaching motion, 4.2 s, 505
samples at 120 Hz, recorded with :class:`torchpwlfd.robots.IIWA` at its default base pose) is
:func:`default_demonstration`, written by :func:`write_default_demonstration`. Its joint-space
companion ``torchpwlfd/assets/iiwa_joint_demo.csv`` (:data:`DEFAULT_JOINT_DEMONSTRATION_CSV`, 253
samples at 60 Hz) is :func:`default_joint_demonstration`, the inverse kinematics of every second
recorded pose, written by :func:`write_default_joint_demonstration`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from torchpwlfd._validation import as_float_tensor
from torchpwlfd.data.demonstration import Demonstration, PoseDemonstration
from torchpwlfd.sim.world import PHYSICS_HZ, _World

__all__ = [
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

DEFAULT_DEMONSTRATION_CSV = Path(__file__).resolve().parents[1] / "assets" / "iiwa_recorded_demo.csv"
DEFAULT_JOINT_DEMONSTRATION_CSV = Path(__file__).resolve().parents[1] / "assets" / "iiwa_joint_demo.csv"

# A reach from above the table in front of the robot to a point 0.3 m to its left and lower, the
# tool pointing down; every joint stays at least 0.6 rad inside its limits.
DEFAULT_WAYPOINTS = (
    (0.00, 0.55, 0.00, -1.45, 0.00, 1.15, 0.00),
    (0.35, 0.80, 0.10, -1.25, -0.05, 1.10, 0.30),
    (0.75, 0.95, 0.15, -0.95, -0.10, 1.25, 0.55),
)
DEFAULT_DURATION = 4.2  # s
DEFAULT_RATE_HZ = 120.0


def minimum_jerk_path(waypoints: Any, duration: float) -> Callable[[float], np.ndarray]:
    """A smooth joint motion through ``waypoints`` that starts and ends at rest.

    The path is the natural cubic spline through the waypoints at uniform path parameters
    ``u_k = k / (K - 1)``, timed by the minimum-jerk profile ``u(t) = 10 s^3 - 15 s^4 + 6 s^5``,
    ``s = t / duration``: a bell-shaped speed profile, as in human reaching. For two waypoints it
    is exactly the minimum-jerk motion between them.

    Args:
        waypoints: `(K, J)` joint positions (rad), ``K >= 2``.
        duration: s.

    Returns:
        ``q(t)``: time (s, clipped to ``[0, duration]``) -> `(J,)` joint positions.
    """
    from scipy.interpolate import CubicSpline

    points = as_float_tensor(waypoints, "waypoints", dtype=torch.float64).numpy()
    if points.ndim != 2 or points.shape[0] < 2:
        raise ValueError(f"waypoints must have shape (K, D) with K >= 2, got {points.shape}")
    if not duration > 0:
        raise ValueError(f"duration must be positive, got {duration}")
    spline = CubicSpline(np.linspace(0.0, 1.0, points.shape[0]), points, axis=0, bc_type="natural")

    def q(t: float) -> np.ndarray:
        s = min(max(t / duration, 0.0), 1.0)
        return spline(10 * s**3 - 15 * s**4 + 6 * s**5)

    return q


def record_demonstration(
    robot: Any,
    motion: Any,
    duration: float,
    rate_hz: float = DEFAULT_RATE_HZ,
    *,
    physics_hz: float = PHYSICS_HZ,
    return_joint_positions: bool = False,
) -> PoseDemonstration | tuple[PoseDemonstration, torch.Tensor]:
    """Drive the simulated arm through a joint motion and record its end-effector poses.

    The joints are reset to the motion's start, then driven at ``physics_hz`` by the same stiff
    position servo as :func:`~torchpwlfd.sim.check_in_pybullet`; every ``physics_hz / rate_hz``
    physics steps the tool pose (PyBullet's frame of the arm's ``end_link`` times the tool
    offset, in the world) is recorded. Deterministic: the same inputs give the same numbers.

    Args:
        robot: a :class:`torchpwlfd.robots.Arm` (e.g. ``IIWA()``, ``panda()``).
        motion: `(K, J)` joint waypoints (rad), passed through by :func:`minimum_jerk_path`, or
            a function ``q(t)`` of the time in seconds returning `(J,)` joint positions.
        duration: s, length of the recording.
        rate_hz: recording rate; ``physics_hz / rate_hz`` must be a whole number.
        physics_hz: physics rate.
        return_joint_positions: also return the simulated joint positions `(N, J)`.

    Returns:
        A :class:`~torchpwlfd.data.PoseDemonstration` (float64): ``t (N,)`` from 0 s,
        ``position (N, 3)`` m, ``quaternion (N, 4)`` xyzw, ``N = floor(duration * rate_hz) + 1``;
        with ``return_joint_positions``, also `(N, J)`.

    Raises:
        ValueError: non-positive duration or rates, a rate that does not divide ``physics_hz``,
            waypoints or motion values outside the joint limits or not of length `J`.
        TypeError: ``motion`` is neither array-like nor callable.
    """
    ratio = _physics_steps_per_sample(duration, rate_hz, physics_hz)
    path = _joint_path(robot, motion, duration)
    commands = _joint_commands(robot, path, duration, physics_hz, ratio)
    times, positions, quaternions, joints = _simulate(robot, commands, physics_hz, ratio)
    demo = PoseDemonstration(
        torch.tensor(times, dtype=torch.float64, device="cpu"),
        torch.tensor(positions, dtype=torch.float64, device="cpu"),
        torch.tensor(quaternions, dtype=torch.float64, device="cpu"),
    )
    if return_joint_positions:
        return demo, torch.tensor(joints, dtype=torch.float64, device="cpu")
    return demo


def _physics_steps_per_sample(duration: float, rate_hz: float, physics_hz: float) -> int:
    """``physics_hz / rate_hz`` as an int, after checking the duration and both rates."""
    if not duration > 0:
        raise ValueError(f"duration must be positive, got {duration}")
    if not (rate_hz > 0 and physics_hz > 0):
        raise ValueError(f"rate_hz and physics_hz must be positive, got {rate_hz} and {physics_hz}")
    ratio = physics_hz / rate_hz
    if abs(ratio - round(ratio)) > 1e-9:
        raise ValueError(f"rate_hz must divide physics_hz = {physics_hz} Hz, got {rate_hz} Hz")
    return int(round(ratio))


def _joint_path(robot: Any, motion: Any, duration: float) -> Callable[[float], Any]:
    """``motion`` as a function of time: itself if callable, else its minimum-jerk path."""
    if callable(motion):
        return motion
    try:
        return minimum_jerk_path(motion, duration)
    except TypeError as error:
        raise TypeError(
            f"motion must be (K, {robot.n_joints}) joint waypoints or a function of time, got {type(motion)}"
        ) from error


def _joint_commands(robot: Any, path: Callable[[float], Any], duration: float, physics_hz: float, ratio: int) -> np.ndarray:
    """`(n_steps + 1, J)` joint commands, one per physics step, checked finite and within the limits."""
    lower = robot.joint_lower.double().cpu().numpy()
    upper = robot.joint_upper.double().cpu().numpy()
    n_steps = int(math.floor(duration * physics_hz / ratio + 1e-9)) * ratio
    commands = np.stack([np.asarray(path(k / physics_hz), dtype=np.float64) for k in range(n_steps + 1)])
    if commands.shape[1:] != (robot.n_joints,):
        raise ValueError(
            f"motion must give J = {robot.n_joints} joint positions ({robot.joint_names}), got shape {commands.shape[1:]}"
        )
    if not np.isfinite(commands).all():
        raise ValueError("motion produced NaN or Inf joint positions")
    outside = (commands < lower) | (commands > upper)
    if outside.any():
        k, j = map(int, np.argwhere(outside)[0])
        raise ValueError(
            f"motion leaves the joint limits: joint {j} = {commands[k, j]:.4f} rad at t = {k / physics_hz:.4f} s "
            f"(limits [{lower[j]:.4f}, {upper[j]:.4f}])"
        )
    return commands


def _simulate(robot: Any, commands: np.ndarray, physics_hz: float, ratio: int) -> tuple[list, list, list, list]:
    """Drive the arm through ``commands`` and record times, tool positions, quaternions and joint
    positions every ``ratio`` physics steps (the first command's pose included)."""
    n_steps = commands.shape[0] - 1
    times, positions, quaternions, joints = [], [], [], []
    with _World(robot, (), physics_hz) as world:
        world.reset(commands[0])

        def record(k: int) -> None:
            position, quaternion = world.tool_pose()
            times.append(k / physics_hz)
            positions.append(position)
            quaternions.append(quaternion)
            joints.append(world.joint_positions())

        record(0)
        for k in range(1, n_steps + 1):
            world.command(commands[k], 1.0, 1.0)
            world.step()
            if k % ratio == 0:
                record(k)
    return times, positions, quaternions, joints

def default_demonstration() -> PoseDemonstration:
    """The shipped recording, regenerated: :data:`DEFAULT_WAYPOINTS` over 4.2 s at 120 Hz
    (505 samples) with the default :class:`~torchpwlfd.robots.IIWA` (base at the world origin,
    no tool offset)."""
    from torchpwlfd.robots import IIWA

    return record_demonstration(IIWA(), DEFAULT_WAYPOINTS, DEFAULT_DURATION, DEFAULT_RATE_HZ)


def write_default_demonstration(path: str | Path = DEFAULT_DEMONSTRATION_CSV) -> Path:
    """Write :func:`default_demonstration` as a pose CSV (header ``x,y,z,qx,qy,qz,qw,time``)."""
    from torchpwlfd.data import save_pose_csv

    path = Path(path)
    save_pose_csv(default_demonstration(), path)
    return path


def default_joint_demonstration() -> Demonstration:
    """The shipped joint-space demonstration, regenerated: the iiwa's joint angles along the shipped
    tool-pose recording (:data:`DEFAULT_DEMONSTRATION_CSV`), every second pose (253 samples at
    60 Hz, 4.2 s), by the warm-started inverse kinematics of the default
    :class:`~torchpwlfd.robots.IIWA` from the recording's first waypoint, solved to 1e-6 m and
    1e-5 rad. The arm is redundant (7 joints for a 6-D pose): these are the joints the IK's
    null-space pull picks, not the recorder's own joint path; their forward kinematics is the
    recorded tool path.

    Returns:
        A :class:`~torchpwlfd.data.Demonstration`: ``t (253,)`` s from 0, ``y (253, 7)`` rad, the
        arm's joint names.

    Raises:
        RuntimeError: a pose the IK did not reach to those tolerances (the recording is inside
            the iiwa's workspace, so this means the IK changed).
    """
    from torchpwlfd.data import load_pose_csv
    from torchpwlfd.robots import IIWA

    pose = load_pose_csv(DEFAULT_DEMONSTRATION_CSV)
    arm = IIWA()
    t, position, quaternion = pose.t[::2], pose.position[::2], pose.quaternion[::2]
    start = torch.tensor(DEFAULT_WAYPOINTS[0], dtype=torch.float64, device=t.device)
    ik = arm.inverse_kinematics(position, quaternion, q0=start, times=t, position_tolerance=1e-6,
                                orientation_tolerance=1e-5)
    if not bool(ik.reachable.all()):
        raise RuntimeError(f"the IK of the shipped recording missed {int((~ik.reachable).sum())} poses "
                           f"(worst {float(ik.position_error.max()):.3g} m)")
    return Demonstration(t, ik.q, names=arm.joint_names)


def write_default_joint_demonstration(path: str | Path = DEFAULT_JOINT_DEMONSTRATION_CSV) -> Path:
    """Write :func:`default_joint_demonstration` as a joint CSV (header ``time,<joint names>``),
    the file :func:`torchpwlfd.data.load_joint_csv` reads back exactly."""
    from torchpwlfd.data import save_joint_csv

    demo = default_joint_demonstration()
    path = Path(path)
    save_joint_csv(path, demo.t, demo.y, list(demo.names))
    return path
