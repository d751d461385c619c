"""Joint trajectories for a real robot: CSV files and ``trajectory_msgs/JointTrajectory`` bags.

An adapted primitive gives joint targets ``q (T, J)`` on a clock ``t (T,)``; a robot's driver
wants them with the joint names, as a CSV file or as the ``JointTrajectory`` message that ROS
controllers execute (``joint_trajectory_controller`` in ROS 1 and ROS 2). Both files read back
with this package's own loaders: :func:`~torchpwlfd.data.load_joint_csv` and
:func:`~torchpwlfd.data.load_rosbag`. Bags are written with ``rosbags`` (imported inside the
function): a ROS 1 ``.bag`` file or a ROS 2 bag folder (sqlite3 or mcap storage).
"""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from torchpwlfd._validation import as_float_tensor, check_times

__all__ = ["save_joint_csv", "save_joint_trajectory_bag"]

_STORAGES = ("sqlite3", "mcap")


def _trajectory(t: Any, q: Any, names: Sequence[str] | None, velocities: Any = None) -> tuple[np.ndarray, np.ndarray, list[str], np.ndarray | None]:
    """``t (T,)``, ``q (T, J)``, `J` names and optional velocities ``(T, J)`` as float64 numpy."""
    q = as_float_tensor(q, "q")
    if q.dim() != 2 or q.shape[1] == 0:
        raise ValueError(f"q must have shape (T, J) with J >= 1 joints, got {tuple(q.shape)}")
    t = check_times(as_float_tensor(t, "t", dtype=q.dtype, device=q.device), "t")
    if t.shape[0] != q.shape[0]:
        raise ValueError(f"t and q must have the same length T, got t {t.shape[0]} and q {q.shape[0]}")
    if names is None:
        names = [f"joint_{j}" for j in range(q.shape[1])]
    if isinstance(names, str) or not all(isinstance(name, str) for name in names):
        raise TypeError(f"names must be a list of joint names (str), got {names!r}")
    names = list(names)
    if len(names) != q.shape[1]:
        raise ValueError(f"names must hold one name per joint (J = {q.shape[1]}), got {len(names)}")
    if len(set(names)) != len(names) or any(not name for name in names):
        raise ValueError(f"names must be distinct and non-empty, got {names}")
    qd = None
    if velocities is not None:
        velocities = as_float_tensor(velocities, "velocities", dtype=q.dtype, device=q.device)
        if velocities.shape != q.shape:
            raise ValueError(f"velocities must have the shape of q {tuple(q.shape)}, got {tuple(velocities.shape)}")
        qd = velocities.detach().to(device="cpu", dtype=torch.float64).numpy()
    as_numpy = lambda x: x.detach().to(device="cpu", dtype=torch.float64).numpy()  # noqa: E731
    return as_numpy(t), as_numpy(q), names, qd


def save_joint_csv(
    path: str | os.PathLike, t: Any, q: Any, names: Sequence[str] | None = None, *, time_column: str = "time"
) -> None:
    """Write a joint trajectory as CSV: header ``time,<names>``, one row per time step.

    Values are written with Python's shortest round-trip ``repr``, so
    ``load_joint_csv(path, shift_time=False)`` reads back exactly the same float64 numbers.

    Args:
        path: the file to create (overwritten if it exists).
        t: `(T,)` seconds, strictly increasing.
        q: `(T, J)` joint values (radians or metres), e.g. ``adapted(t)`` of a joint-space
            primitive.
        names: `J` joint names (e.g. ``arm.joint_names``); ``None``: ``joint_0, ..., joint_{J-1}``.
        time_column: the name of the time column.

    Raises:
        ValueError: NaN/Inf, unsorted or repeated times, mismatched shapes, wrong or repeated names.
        TypeError: non-numeric input, names that are not strings.
    """
    t, q, names, _ = _trajectory(t, q, names)
    if not isinstance(time_column, str) or time_column in names or not time_column:
        raise ValueError(f"time_column must be a non-empty name that is not a joint name, got {time_column!r}")
    lines = [",".join([time_column, *names])]
    lines.extend(",".join(repr(float(v)) for v in (t_k, *q_k)) for t_k, q_k in zip(t.tolist(), q.tolist()))
    Path(path).write_text("\n".join(lines) + "\n")


def _durations(t: np.ndarray) -> list[tuple[int, int]]:
    """Seconds -> ``(sec, nanosec)`` of ``builtin_interfaces/Duration``, rounded to the nanosecond."""
    if t[0] < 0:
        raise ValueError(f"t must start at or after 0 (time_from_start), got {float(t[0])!r}")
    ns = np.rint(t * 1e9).astype(np.int64)
    if np.any(np.diff(ns) <= 0):
        raise ValueError("t has steps below 1 ns, which a JointTrajectory cannot hold")
    return [(int(n) // 10**9, int(n) % 10**9) for n in ns]


def _bag_format(path: Path, ros_version: int | None, storage: str) -> int:
    if ros_version is None:
        ros_version = 1 if path.suffix == ".bag" else 2
    if ros_version not in (1, 2):
        raise ValueError(f"ros_version must be 1 or 2, got {ros_version!r}")
    if ros_version == 1 and path.suffix != ".bag":
        raise ValueError(f"path {str(path)!r}: a ROS 1 bag is a file ending in .bag")
    if ros_version == 2 and storage not in _STORAGES:
        raise ValueError(f"storage must be one of {', '.join(_STORAGES)}, got {storage!r}")
    if path.exists():
        raise FileExistsError(f"path {str(path)!r} exists; bags are never overwritten")
    return ros_version


def _trajectory_message(store: Any, ros_version: int, t: np.ndarray, q: np.ndarray, names: list[str], qd: np.ndarray | None, stamp_ns: int, frame_id: str) -> Any:
    types = store.types
    empty = np.zeros(0, dtype=np.float64)
    header_fields = {"seq": 0} if ros_version == 1 else {}
    header = types["std_msgs/msg/Header"](
        stamp=types["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9),
        frame_id=frame_id,
        **header_fields,
    )
    duration = types["builtin_interfaces/msg/Duration"]
    points = [
        types["trajectory_msgs/msg/JointTrajectoryPoint"](
            positions=q[k].copy(),
            velocities=empty if qd is None else qd[k].copy(),
            accelerations=empty,
            effort=empty,
            time_from_start=duration(sec=sec, nanosec=nanosec),
        )
        for k, (sec, nanosec) in enumerate(_durations(t))
    ]
    return types["trajectory_msgs/msg/JointTrajectory"](header=header, joint_names=names, points=points)


def save_joint_trajectory_bag(
    path: str | os.PathLike,
    t: Any,
    q: Any,
    names: Sequence[str],
    *,
    velocities: Any = None,
    topic: str = "/joint_trajectory",
    ros_version: int | None = None,
    storage: str = "sqlite3",
    stamp_ns: int = 0,
    frame_id: str = "",
) -> Path:
    """Write a joint trajectory as one ``trajectory_msgs/JointTrajectory`` message in a bag.

    Each time step becomes a ``JointTrajectoryPoint`` with ``positions``, ``velocities`` if
    given, and ``time_from_start = t`` rounded to the nanosecond. Read it back with
    ``load_rosbag(path, topic=topic)`` (one :class:`~torchpwlfd.data.Demonstration` per message).

    Args:
        path: ``*.bag`` for ROS 1; otherwise a new folder for a ROS 2 bag in format version 8
            (the oldest rosbags writes; ROS 2 Jazzy's). rosbag2 reads older formats but not newer
            ones: on Humble, delete the folder's ``metadata.yaml`` and run ``ros2 bag reindex``.
        t: `(T,)` seconds from the start of the motion, strictly increasing, ``t[0] >= 0``.
        q: `(T, J)` joint positions (radians or metres).
        names: `J` joint names, as the robot's controller knows them (e.g. ``arm.joint_names``).
        velocities: optional `(T, J)` joint velocities (e.g. from ``adapted.derivative(t)``).
        topic: the topic to write.
        ros_version: 1 or 2; ``None``: 1 for a ``.bag`` path, else 2.
        storage: ROS 2 storage, ``"sqlite3"`` or ``"mcap"``.
        stamp_ns: the header stamp (and the bag's record time) in nanoseconds since the epoch;
            0 means "start on receipt" to a ROS controller.
        frame_id: the header's frame.

    Returns:
        The path written (the ``.bag`` file or the ROS 2 folder).

    Raises:
        ValueError: bad ``t`` / ``q`` / ``names`` / ``velocities`` (see :func:`save_joint_csv`),
            ``t[0] < 0``, an unknown ``storage`` or ``ros_version``.
        FileExistsError: ``path`` exists (bags are never overwritten).
    """
    path = Path(path)
    t, q, names, qd = _trajectory(t, q, names, velocities)
    if isinstance(stamp_ns, bool) or not isinstance(stamp_ns, (int, np.integer)) or stamp_ns < 0:
        raise ValueError(f"stamp_ns must be a non-negative integer (nanoseconds), got {stamp_ns!r}")
    ros_version = _bag_format(path, ros_version, storage)
    if importlib.util.find_spec("rosbags") is None:
        raise ImportError("save_joint_trajectory_bag needs the rosbags package: pip install 'torchpwlfd[ros]'")

    from rosbags.typesys import Stores, get_typestore

    msgtype = "trajectory_msgs/msg/JointTrajectory"
    if ros_version == 1:
        from rosbags.rosbag1 import Writer as Writer1

        store = get_typestore(Stores.ROS1_NOETIC)
        writer, serialize = Writer1(path), store.serialize_ros1
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer as Writer2

        store = get_typestore(Stores.ROS2_HUMBLE)
        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        writer, serialize = Writer2(path, version=8, storage_plugin=plugin), store.serialize_cdr
    message = _trajectory_message(store, ros_version, t, q, names, qd, int(stamp_ns), frame_id)
    with writer:
        connection = writer.add_connection(topic, msgtype, typestore=store)
        writer.write(connection, int(stamp_ns), serialize(message, msgtype))
    return path
