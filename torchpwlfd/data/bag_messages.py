"""Messages of a ROS bag topic -> stamps and values: poses, tf chains, joint states, trajectories.

The readers of :func:`torchpwlfd.data.load_rosbag`, one per kind of message. Each takes an opened
``rosbags`` reader and the topic's connections, and returns integer-nanosecond stamps in bag order
with the values at them; ordering checks, splitting and the conversion to demonstrations happen in
:mod:`torchpwlfd.data.rosbag`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any, Iterator, Sequence

import numpy as np
import torch

from torchpwlfd.data.demonstration import Demonstration

__all__ = ["Samples", "check_order", "messages", "read_joint_states", "read_joint_trajectories", "read_poses", "read_tf"]

logger = logging.getLogger(__name__)

_SUPPORTED = (
    "a pose (geometry_msgs/PoseStamped, PoseWithCovarianceStamped, TransformStamped, Pose, Transform, "
    "nav_msgs/Odometry), tf2_msgs/TFMessage (with parent= and child=), sensor_msgs/JointState or "
    "trajectory_msgs/JointTrajectory"
)


@dataclass(frozen=True)
class Samples:
    """What one topic gave: stamps in integer nanoseconds and the values at them."""

    stamps: np.ndarray  # (N,) int64 ns
    values: np.ndarray  # (N, K) float64: position + quaternion xyzw, or joint values
    names: tuple[str, ...] | None = None


def messages(reader: Any, connections: list) -> Iterator[tuple[int, Any]]:
    """``(receive stamp ns, message)`` in bag order."""
    if not connections:  # rosbags reads every topic for an empty filter
        return
    for connection, receive, raw in reader.messages(connections=connections):
        yield int(receive), reader.deserialize(raw, connection.msgtype)


def _stamp_ns(time: Any) -> int:
    return int(time.sec) * 1_000_000_000 + int(time.nanosec)


def _header_stamp(message: Any, receive: int, stamp: str, topic: str) -> int:
    if stamp == "receive":
        return receive
    header = getattr(message, "header", None)
    if header is None:
        raise ValueError(
            f"topic {topic!r} carries {type(message).__msgtype__}, which has no header stamp: "
            "pass stamp='receive' to use the time the bag received each message"
        )
    return _stamp_ns(header.stamp)


def _pose_fields(message: Any) -> tuple[list[float], list[float]] | None:
    """``(position, quaternion xyzw)`` of a pose-like message, or ``None`` if it holds none.

    Walks down ``pose`` / ``transform`` fields (Odometry: ``pose.pose``; TransformStamped:
    ``transform``) until a Pose (``position``, ``orientation``) or Transform (``translation``,
    ``rotation``) is found.
    """
    node = message
    for _ in range(4):
        if hasattr(node, "position") and hasattr(node, "orientation"):
            point, rotation = node.position, node.orientation
            break
        if hasattr(node, "translation") and hasattr(node, "rotation"):
            point, rotation = node.translation, node.rotation
            break
        node = getattr(node, "pose", None) or getattr(node, "transform", None)
        if node is None:
            return None
    else:
        return None
    return [point.x, point.y, point.z], [rotation.x, rotation.y, rotation.z, rotation.w]


def read_poses(reader: Any, connections: list, topic: str, stamp: str) -> Samples:
    stamps, values, frames = [], [], set()
    for receive, message in messages(reader, connections):
        header = getattr(message, "header", None)
        if header is not None:
            frames.add(header.frame_id)
        if len(frames) > 1:
            raise ValueError(
                f"topic {topic!r} holds poses in several frames ({', '.join(sorted(map(repr, frames)))}); "
                "a demonstration needs one frame"
            )
        fields = _pose_fields(message)
        if fields is None:
            raise ValueError(
                f"topic {topic!r} carries {connections[0].msgtype}, which load_rosbag cannot read: "
                f"expected {_SUPPORTED}"
            )
        stamps.append(_header_stamp(message, receive, stamp, topic))
        values.append(fields[0] + fields[1])
    return Samples(np.asarray(stamps, dtype=np.int64), np.asarray(values, dtype=np.float64).reshape(-1, 7))


def _select_joints(names: Sequence[str], joints: Sequence[str] | None) -> list[int] | None:
    if joints is None:
        return list(range(len(names)))
    where = {name: j for j, name in enumerate(names)}
    if not all(joint in where for joint in joints):
        return None
    return [where[joint] for joint in joints]


def read_joint_states(reader: Any, connections: list, topic: str, stamp: str, joints: Sequence[str] | None) -> Samples:
    """Joint values by name; messages without the requested joints (another publisher on the
    same topic, e.g. a gripper's) are skipped, with a warning when they held only some of them."""
    stamps, values, seen, partial = [], [], set(), 0
    first_names = None
    for receive, message in messages(reader, connections):
        names = list(message.name)
        seen.update(names)
        if joints is None:
            if first_names is None:
                first_names = names
            elif names != first_names:
                raise ValueError(
                    f"topic {topic!r}: the messages name different joints ({first_names} then {names}); "
                    "pass joints=[...] to choose and order them"
                )
        index = _select_joints(names, joints)
        if index is None:
            partial += any(joint in names for joint in joints)
            continue
        position = np.asarray(message.position, dtype=np.float64)
        if position.shape[0] != len(names):
            raise ValueError(f"topic {topic!r}: a JointState names {len(names)} joints but holds {position.shape[0]} positions")
        stamps.append(_header_stamp(message, receive, stamp, topic))
        values.append(position[index])
    if not stamps:
        raise ValueError(
            f"topic {topic!r}: no message holds every joint of joints={list(joints)}; the joints there are: "
            f"{', '.join(sorted(seen)) or 'none'}"
        )
    if partial:
        logger.warning("topic %s: skipped %d message(s) holding only some of the joints %s", topic, partial, list(joints))
    chosen = tuple(joints) if joints is not None else tuple(first_names)
    return Samples(np.asarray(stamps, dtype=np.int64), np.stack(values), chosen)


def read_joint_trajectories(reader: Any, connections: list, topic: str, joints: Sequence[str] | None, dtype: torch.dtype) -> list[Demonstration]:
    demos = []
    for number, (_, message) in enumerate(messages(reader, connections)):
        names = list(message.joint_names)
        index = _select_joints(names, joints)
        if index is None:
            raise ValueError(f"topic {topic!r}, message {number}: joints {list(joints)} are not all in its joint_names {names}")
        if not message.points:
            raise ValueError(f"topic {topic!r}, message {number}: the JointTrajectory holds no points")
        stamps = np.asarray([_stamp_ns(point.time_from_start) for point in message.points], dtype=np.int64)
        check_order(stamps, topic, sort=False, what=f"message {number}'s time_from_start")
        position = np.stack([np.asarray(point.positions, dtype=np.float64)[index] for point in message.points])
        t = torch.from_numpy(stamps.astype(np.float64) / 1e9).to(dtype)
        chosen = joints if joints is not None else names
        demos.append(Demonstration(t, torch.from_numpy(position).to(dtype), names=chosen))
    return demos


def _frame(name: str) -> str:
    return name.lstrip("/")  # ROS 1 tf frames may carry a leading slash, tf2 drops it


def _transforms(reader: Any, connections: list, stamp: str) -> Iterator[tuple[tuple[str, str], int, list[float]]]:
    """``((parent, child), stamp ns, [x, y, z, qx, qy, qz, qw])`` of every transform, in bag order."""
    for receive, message in messages(reader, connections):
        for transform in message.transforms:
            edge = (_frame(transform.header.frame_id), _frame(transform.child_frame_id))
            ns = receive if stamp == "receive" else _stamp_ns(transform.header.stamp)
            moved, turned = transform.transform.translation, transform.transform.rotation
            yield edge, ns, [moved.x, moved.y, moved.z, turned.x, turned.y, turned.z, turned.w]


def read_tf(reader: Any, connections: list, static_connections: list, parent: str, child: str, *, stamp: str, topic: str, sort: bool) -> Samples:
    """The pose of ``child`` in ``parent`` from the dynamic ``topic`` and the static transforms."""
    from torchpwlfd.data.tf_chain import chain_edges, chain_poses

    recorded: dict[tuple[str, str], tuple[list[int], list[list[float]]]] = {}
    for edge, ns, values in _transforms(reader, connections, stamp):
        stamps, rows = recorded.setdefault(edge, ([], []))
        stamps.append(ns)
        rows.append(values)
    # a static transform holds for all time; a later one replaces an earlier one, as in tf2
    static = {edge: values for edge, _, values in _transforms(reader, static_connections, "receive")}
    dynamic = {}
    used = set(chain_edges(recorded, static, parent, child))
    for edge, (stamps, rows) in recorded.items():
        if edge not in used:  # other frames' stamps are not this chain's concern
            continue
        stamps = np.asarray(stamps, dtype=np.int64)
        rows = np.asarray(rows, dtype=np.float64)
        order = check_order(stamps, topic, sort=sort, what=f"the stamps of transform {edge[0]} -> {edge[1]}")
        dynamic[edge] = (stamps, rows) if order is None else (stamps[order], rows[order])
    stamps, values, dropped = chain_poses(dynamic, static, parent, child)
    if dropped:
        logger.info("%s: %d stamp(s) outside the span of another dynamic transform of the chain dropped", topic, dropped)
    if stamps.size == 0:
        raise ValueError(f"topic {topic!r}: the dynamic transforms between {parent!r} and {child!r} never overlap in time")
    return Samples(stamps, values)


def check_order(stamps: np.ndarray, topic: str, *, sort: bool, what: str = "stamps") -> np.ndarray | None:
    """The order that sorts ``stamps`` (``None`` when already strictly increasing)."""
    steps = np.diff(stamps)
    if stamps.size and np.all(steps > 0):
        return None
    order = np.argsort(stamps, kind="stable") if sort else None
    checked = stamps[order] if sort else stamps
    bad = np.nonzero(np.diff(checked) <= 0)[0]
    if bad.size:
        j = int(bad[0])
        what_happens = "repeats" if checked[j + 1] == checked[j] else "is earlier than"
        hint = "" if sort or checked[j + 1] == checked[j] else " (sort=True sorts the messages by stamp)"
        raise ValueError(
            f"topic {topic!r}: {what} must be strictly increasing, but message {j + 1}'s "
            f"{int(checked[j + 1])} ns {what_happens} message {j}'s {int(checked[j])} ns{hint}"
        )
    return order
