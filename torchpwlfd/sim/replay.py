"""The replay steps of :func:`torchpwlfd.sim.check_in_pybullet`: the arguments' checks, the targets on
the physics clock, the dynamic or kinematic replay, and the events of one set turned into its
:class:`~torchpwlfd.sim.reports.SimulationReport`."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from torchpwlfd._validation import as_float_tensor, check_last_dim, check_times, check_unit_quaternion
from torchpwlfd.sim import trust as _trust
from torchpwlfd.sim.reports import Collision, JointLimitViolation, ObstacleDistance, SimulationReport
from torchpwlfd.sim.world import DEFAULT_SAMPLE_PERIOD, _World


def _interpolate_rows(times: np.ndarray, values: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Linear interpolation of rows ``values (N, D)`` sampled at ``times (N,)`` to ``at (K,)``."""
    index = np.clip(np.searchsorted(times, at, side="right") - 1, 0, len(times) - 2)
    span = times[index + 1] - times[index]
    weight = np.clip((at - times[index]) / span, 0.0, 1.0)[:, None]
    return values[index] * (1 - weight) + values[index + 1] * weight


def _interpolate_quaternions(times: np.ndarray, quaternions: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Normalised linear interpolation of sign-continuous unit quaternions; between 240 Hz
    physics steps it differs from slerp by far less than 1e-9 rad."""
    q = quaternions.copy()
    flips = np.cumsum((np.einsum("ij,ij->i", q[1:], q[:-1]) < 0).astype(int)) % 2
    q[1:] *= (1 - 2 * flips)[:, None]
    out = _interpolate_rows(times, q, at)
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def _geodesic(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    dot = np.abs(np.einsum("...i,...i->...", q1, q2))
    return 2 * np.arccos(np.clip(dot, 0.0, 1.0))


def _aggregate_collisions(events: list[tuple[float, tuple]]) -> list[Collision]:
    pairs: dict[tuple[str, str, str, str], list] = {}
    for time, (kind, link, other, other_link, distance) in events:
        key = (kind, link, other, other_link)
        if key not in pairs:
            pairs[key] = [time, time, 0, math.inf]
        entry = pairs[key]
        entry[1], entry[2], entry[3] = time, entry[2] + 1, min(entry[3], distance)
    return [Collision(*key, *value) for key, value in pairs.items()]


def _obstacle_distances(world: _World, step_times: np.ndarray, distances: np.ndarray) -> list[ObstacleDistance]:
    """Per obstacle, the closest approach over the physics steps ``distances (steps, O, L)``."""
    names = [world.link_names[link] for link in sorted(world.link_columns, key=world.link_columns.get)]
    tool = world.link_columns[world.ee_link]
    others = [column for column in range(len(names)) if column != tool]
    out = []
    for k, obstacle in enumerate(world.obstacles):
        d = distances[:, k, :]  # (steps, L)
        step, column = np.unravel_index(int(np.argmin(d)), d.shape)
        reached = bool(np.isfinite(d[step, column]))
        per_link = d.min(0)
        out.append(ObstacleDistance(
            obstacle=obstacle.name,
            min_distance=float(d[step, column]),
            link=names[column] if reached else "",
            time=float(step_times[step]) if reached else math.nan,
            tool_link_min_distance=float(per_link[tool]),
            other_links_min_distance=float(per_link[others].min()) if others else math.inf,
            link_min_distance={names[j]: float(per_link[j]) for j in range(len(names)) if np.isfinite(per_link[j])},
        ))
    return out


def _nearest_step_minimum(step_times: np.ndarray, distances: np.ndarray, times: np.ndarray) -> np.ndarray:
    """`(T,)` the smallest robot-obstacle distance at the physics step nearest each sample time
    (``inf`` without obstacles: a minimum over nothing)."""
    per_step = distances.reshape(distances.shape[0], -1).min(-1) if distances[0].size else np.full(len(step_times), np.inf)
    nearest = np.clip(np.rint((times - step_times[0]) / (step_times[1] - step_times[0])).astype(int), 0, len(step_times) - 1)
    return per_step[nearest]


def _limit_violations(
    source: str, times: np.ndarray, q: np.ndarray, lower: np.ndarray, upper: np.ndarray, names: list[str], atol: float
) -> list[JointLimitViolation]:
    violations = []
    for j in range(q.shape[1]):
        below = q[:, j] < lower[j] - atol
        above = q[:, j] > upper[j] + atol
        outside = below | above
        if not outside.any():
            continue
        excess = np.where(below, lower[j] - q[:, j], np.where(above, q[:, j] - upper[j], 0.0))
        worst = int(np.argmax(excess))
        limit = lower[j] if below[worst] else upper[j]
        violations.append(
            JointLimitViolation(
                source,
                j,
                names[j],
                float(times[int(np.argmax(outside))]),
                int(outside.sum()),
                float(q[worst, j]),
                float(limit),
                float(excess[worst]),
            )
        )
    return violations


def _replay(
    world: _World,
    q: np.ndarray,
    times: np.ndarray,
    position_gain: float,
    velocity_gain: float,
    mode: str = "dynamic",
) -> dict[str, np.ndarray | list]:
    """Run the replay (``mode``: ``"dynamic"`` or ``"kinematic"``, :mod:`torchpwlfd.sim.trust`);
    return the physics-step records."""
    hz = world.physics_hz
    n_steps = int(math.ceil((times[-1] - times[0]) * hz - 1e-9))
    step_times = times[0] + np.arange(n_steps + 1) / hz
    targets = _interpolate_rows(times, q, np.minimum(step_times, times[-1]))
    world.reset(q[0])
    joints, positions, quaternions, events, distances = [], [], [], [], []

    def record(time: float) -> None:
        joints.append(world.joint_positions())
        position, quaternion = world.tool_pose()
        positions.append(position)
        quaternions.append(quaternion)
        contacts, obstacle_distances = world.contacts()
        events.extend((time, contact) for contact in contacts)
        distances.append(obstacle_distances)

    record(float(step_times[0]))
    if mode == "kinematic":
        _trust.kinematic_steps(world, targets, step_times, record)
    else:
        for k in range(1, n_steps + 1):
            world.command(targets[k], position_gain, velocity_gain)
            world.step()
            record(float(step_times[k]))
    return {
        "step_times": step_times,
        "q": np.asarray(joints),
        "position": np.asarray(positions),
        "quaternion": np.asarray(quaternions),
        "events": events,
        "distances": np.asarray(distances).reshape(len(distances), len(world.obstacles), len(world.link_columns)),
    }


def _via_point_arrays(via_points: Any, batch: tuple[int, ...]):
    """Normalise ``via_points`` to ``t (n, M)``, ``position (n, M, 3)``, ``quaternion (n, M, 4)``
    numpy arrays (NaN = that part is free), ``n = prod(batch)``."""
    n = math.prod(batch)
    if via_points is None:
        return np.zeros((n, 0)), np.zeros((n, 0, 3)), np.zeros((n, 0, 4))
    if all(hasattr(via_points, name) for name in ("t", "position", "quaternion")):
        t, position, quaternion = via_points.t, via_points.position, via_points.quaternion
    else:
        try:
            rows = list(via_points)
            t = [row[0] for row in rows]
            position = [row[1] for row in rows]
            quaternion = [row[2] for row in rows]
        except (TypeError, IndexError) as error:
            raise TypeError(
                "via_points must have .t, .position, .quaternion (e.g. tp.PoseViaPoints) or be a sequence of "
                "(time, position, quaternion)"
            ) from error
        if not rows:
            return np.zeros((n, 0)), np.zeros((n, 0, 3)), np.zeros((n, 0, 4))
    t = as_float_tensor(t, "via_points.t", dtype=torch.float64)
    position = as_float_tensor(position, "via_points.position", dtype=torch.float64, allow_nan=True)
    quaternion = as_float_tensor(quaternion, "via_points.quaternion", dtype=torch.float64, allow_nan=True)
    check_last_dim(position, "via_points.position", 3)
    check_last_dim(quaternion, "via_points.quaternion", 4)
    quaternion = check_unit_quaternion(quaternion, "via_points.quaternion", allow_nan=True)
    M = t.shape[-1] if t.dim() else 0
    try:
        t = torch.broadcast_to(t, batch + (M,))
        position = torch.broadcast_to(position, batch + (M, 3))
        quaternion = torch.broadcast_to(quaternion, batch + (M, 4))
    except RuntimeError as error:
        raise ValueError(
            f"via_points must have t (M,) or (*B, M), position (*B, M, 3), quaternion (*B, M, 4) with "
            f"*B = {batch}; got {tuple(t.shape)}, {tuple(position.shape)}, {tuple(quaternion.shape)}"
        ) from error
    return (
        t.reshape(n, M).numpy().copy(),
        position.reshape(n, M, 3).numpy().copy(),
        quaternion.reshape(n, M, 4).numpy().copy(),
    )


def _commanded_poses(robot: Any, q64: torch.Tensor, position: Any, quaternion: Any, batch: tuple[int, ...], T: int):
    """The poses tracking is measured against: the given ones (checked) or forward kinematics of ``q``."""
    if (position is None) != (quaternion is None):
        raise ValueError("position and quaternion must be given together (or neither)")
    if position is None:
        return robot.forward_kinematics(q64)
    commanded_p = as_float_tensor(position, "position", dtype=torch.float64, device="cpu")
    commanded_q = as_float_tensor(quaternion, "quaternion", dtype=torch.float64, device="cpu")
    if tuple(commanded_p.shape) != batch + (T, 3):
        raise ValueError(f"position must have shape {batch + (T, 3)} to match q, got {tuple(commanded_p.shape)}")
    if tuple(commanded_q.shape) != batch + (T, 4):
        raise ValueError(f"quaternion must have shape {batch + (T, 4)} to match q, got {tuple(commanded_q.shape)}")
    return commanded_p, check_unit_quaternion(commanded_q, "quaternion")


def _sample_times(times: Any, batch: tuple[int, ...], T: int) -> torch.Tensor:
    """`(*B, T)` checked sample times (default ``0.01 * arange(T)``)."""
    if times is None:
        times_t = DEFAULT_SAMPLE_PERIOD * torch.arange(T, dtype=torch.float64, device="cpu")
    else:
        times_t = as_float_tensor(times, "times", dtype=torch.float64, device="cpu")
    if times_t.dim() == 1:
        if times_t.shape[0] != T:
            raise ValueError(f"times must have shape (T,) = ({T},) or (*B, T), got {tuple(times_t.shape)}")
        check_times(times_t, "times")
        return times_t.expand(*batch, T)
    if tuple(times_t.shape) == batch + (T,):
        for row in times_t.reshape(-1, T):
            check_times(row, "times")
        return times_t
    raise ValueError(f"times must have shape (T,) or (*B, T) = {batch + (T,)}, got {tuple(times_t.shape)}")


def _via_errors(step_times: np.ndarray, record: dict, vias: tuple, tolerance: tuple[float, float]):
    """Simulated pose at each via time against the via-point: position and orientation errors
    (NaN where that part is free) and whether each was reached."""
    vt, vp_target, vq_target = vias
    if not vt.size:
        return np.zeros(0), np.zeros(0), np.zeros(0, dtype=bool)
    vp = _interpolate_rows(step_times, record["position"], vt)
    vq = _interpolate_quaternions(step_times, record["quaternion"], vt)
    position_error = np.linalg.norm(vp - vp_target, axis=-1)  # NaN where free
    free_q = np.isnan(vq_target).any(-1)
    orientation_error = np.where(free_q, np.nan, _geodesic(vq, np.nan_to_num(vq_target)))
    reached = (np.isnan(position_error) | (position_error <= tolerance[0])) & (
        np.isnan(orientation_error) | (orientation_error <= tolerance[1])
    )
    return position_error, orientation_error, reached


def _report(record, times, q, commanded_p, commanded_q, vias, limits, tolerance, world, out_dtype) -> SimulationReport:
    """One trajectory's :class:`SimulationReport` from its physics-step record."""
    lower, upper, names, joint_limit_tolerance = limits
    step_times = record["step_times"]
    sim_p = _interpolate_rows(step_times, record["position"], times)
    sim_quat = _interpolate_quaternions(step_times, record["quaternion"], times)
    violations = _limit_violations("target", times, q, lower, upper, names, joint_limit_tolerance) + _limit_violations(
        "simulated", step_times, record["q"], lower, upper, names, joint_limit_tolerance
    )
    via_position_error, via_orientation_error, reached = _via_errors(step_times, record, vias, tolerance)

    def tensor(array: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(array)).to(out_dtype)

    return SimulationReport(
        times=tensor(times),
        target_q=tensor(q),
        simulated_q=tensor(_interpolate_rows(step_times, record["q"], times)),
        simulated_position=tensor(sim_p),
        simulated_quaternion=tensor(sim_quat),
        commanded_position=tensor(commanded_p),
        commanded_quaternion=tensor(commanded_q),
        position_error=tensor(np.linalg.norm(sim_p - commanded_p, axis=-1)),
        orientation_error=tensor(_geodesic(sim_quat, commanded_q)),
        joint_limit_violations=violations,
        collisions=_aggregate_collisions(record["events"]),
        via_points_reached=torch.from_numpy(reached.copy()),
        via_point_position_error=tensor(via_position_error),
        via_point_orientation_error=tensor(via_orientation_error),
        tolerance=(float(tolerance[0]), float(tolerance[1])),
        links_without_collision=world.links_without_collision,
        obstacle_distances=_obstacle_distances(world, step_times, record["distances"]),
        min_obstacle_distance=tensor(_nearest_step_minimum(step_times, record["distances"], times)),
    )


def _check_arguments(robot: Any, q: Any, tolerance: tuple[float, float], physics_hz: float,
                     obstacle_query_distance: float) -> torch.Tensor:
    """``q`` as a float tensor `(*B, T, J)`, after the scalar arguments are checked."""
    q = as_float_tensor(q, "q")
    J = robot.n_joints
    if q.dim() < 2 or q.shape[-1] != J:
        raise ValueError(
            f"q must have shape (*B, T, J) with J = {J} (the joints {robot.joint_names}), got {tuple(q.shape)}"
        )
    if q.shape[-2] < 2:
        raise ValueError(f"q must hold at least 2 samples (T >= 2), got {q.shape[-2]}")
    if not (tolerance[0] > 0 and tolerance[1] > 0):
        raise ValueError(f"tolerance must be positive (m, rad), got {tolerance}")
    if physics_hz <= 0:
        raise ValueError(f"physics_hz must be positive, got {physics_hz}")
    if not (isinstance(obstacle_query_distance, (int, float)) and math.isfinite(obstacle_query_distance)
            and obstacle_query_distance > 0):
        raise ValueError(f"obstacle_query_distance must be a positive number of metres, got {obstacle_query_distance!r}")
    return q


def _check_via_times(via_t: Any, times_np: Any) -> None:
    """Every via time `(n, M)` inside its trajectory's time range `(n, T)` (1 ns slack for rounding)."""
    for i in range(times_np.shape[0]):
        if via_t.shape[1] and (via_t[i].min() < times_np[i, 0] - 1e-9 or via_t[i].max() > times_np[i, -1] + 1e-9):
            raise ValueError(
                f"via_points.t must lie in the trajectory's time range [{times_np[i, 0]}, {times_np[i, -1]}] s, "
                f"got {via_t[i].tolist()}"
            )
