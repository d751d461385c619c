"""Demonstrations from ROS bags: ROS 1 ``.bag`` files and ROS 2 bags (sqlite3 or mcap storage).

Read with the pure-Python ``rosbags`` library (no ROS installation), imported inside the functions.
What a topic holds decides what comes back:

- a pose (``geometry_msgs/PoseStamped``, ``PoseWithCovarianceStamped``, ``TransformStamped``,
  ``nav_msgs/Odometry``, or anything whose message holds a ``pose`` / ``transform`` of the usual
  fields) -> :class:`~torchpwlfd.data.PoseDemonstration`;
- ``tf2_msgs/TFMessage`` (``/tf``, together with ``/tf_static``) with ``parent=`` and ``child=``
  frames -> the pose of ``child`` in ``parent``, chained through the frames between them;
- ``sensor_msgs/JointState`` -> a joint :class:`~torchpwlfd.data.Demonstration` with ``names``;
- ``trajectory_msgs/JointTrajectory`` -> one joint demonstration per message (what
  :func:`~torchpwlfd.data.save_joint_trajectory_bag` writes).

Times are integer nanoseconds in the bag; they are turned into seconds only after subtracting the
demonstration's first stamp, so a stamp is kept to well below a nanosecond for recordings shorter
than a few weeks (float64 has 15-16 significant digits).
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from torchpwlfd.data.bag_messages import (
    Samples,
    check_order,
    read_joint_states,
    read_joint_trajectories,
    read_poses,
    read_tf,
)
from torchpwlfd.data.demonstration import Demonstration, PoseDemonstration

__all__ = ["load_rosbag"]

_STAMPS = ("header", "receive")


def require_rosbags(caller: str) -> None:
    """Raise a clear ImportError when the optional ``rosbags`` package is missing."""
    import importlib.util

    if importlib.util.find_spec("rosbags") is None:
        raise ImportError(f"{caller} needs the rosbags package: pip install 'torchpwlfd[ros]' (or pip install rosbags)")


def _open_reader(path: str | os.PathLike):
    """An opened ``AnyReader`` for a ROS 1 ``.bag`` file or a ROS 2 bag folder.

    A ROS 2 storage file (``.db3`` / ``.mcap``) given directly is read through its folder's
    ``metadata.yaml``.
    """
    require_rosbags("load_rosbag")
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.typesys import Stores, get_typestore

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"path {str(path)!r} does not exist")
    if path.is_file() and path.suffix != ".bag" and (path.parent / "metadata.yaml").is_file():
        path = path.parent
    if path.is_file() and path.suffix != ".bag":
        raise ValueError(
            f"path {str(path)!r} is neither a ROS 1 .bag file nor a ROS 2 bag folder (with metadata.yaml)"
        )
    # ROS 2 bags before Iron carry no message definitions: the standard ones come from rosbags'
    # own store (the messages read here are the same in every ROS 2 distribution).
    reader = AnyReader([path], default_typestore=get_typestore(Stores.LATEST))
    try:
        reader.open()
    except (AnyReaderError, FileNotFoundError) as error:
        raise ValueError(f"path {str(path)!r} is not a readable ROS bag: {error}") from None
    return reader


def _connections(reader: Any, topic: str, path: Path) -> list:
    """The connections of ``topic``, with clear errors for a missing or empty topic."""
    if not isinstance(topic, str):
        raise TypeError(f"topic must be a string such as '/tool_pose', got {type(topic).__name__}")
    topics = reader.topics
    if topic not in topics:
        listing = ", ".join(f"{name} ({info.msgtype})" for name, info in sorted(topics.items())) or "none"
        raise ValueError(f"topic {topic!r} is not in the bag {str(path)!r}; its topics are: {listing}")
    connections = [c for c in reader.connections if c.topic == topic]
    types = sorted({c.msgtype for c in connections})
    if len(types) > 1:
        raise ValueError(f"topic {topic!r} carries several message types ({', '.join(types)}); load_rosbag reads one")
    return connections


def _windows_ns(windows: Any, first: int) -> list[tuple[int, int]]:
    """Windows in seconds from the topic's first stamp -> absolute integer nanoseconds."""
    if isinstance(windows, (str, bytes)) or not hasattr(windows, "__iter__"):
        raise TypeError(f"windows must be a list of (start, stop) pairs in seconds, got {windows!r}")
    out = []
    for k, window in enumerate(windows):
        try:
            start, stop = (float(v) for v in window)
        except (TypeError, ValueError):
            raise TypeError(f"windows[{k}] must be a (start, stop) pair of numbers, got {window!r}") from None
        if not (math.isfinite(start) and math.isfinite(stop) and start < stop):
            raise ValueError(f"windows[{k}] must be finite with start < stop, got {window!r}")
        out.append((first + round(start * 1e9), first + round(stop * 1e9)))
    if not out:
        raise ValueError("windows is empty: give at least one (start, stop) pair")
    return out


def _segments(stamps: np.ndarray, split_gap: float | None, windows: Any) -> list[np.ndarray]:
    """Index arrays of the demonstrations: inside each window, split where the gap exceeds ``split_gap``."""
    pieces = [np.arange(stamps.size)]
    if windows is not None:
        spans = _windows_ns(windows, int(stamps[0]))
        pieces = []
        for k, (start, stop) in enumerate(spans):
            inside = np.nonzero((stamps >= start) & (stamps <= stop))[0]
            if inside.size == 0:
                raise ValueError(
                    f"windows[{k}] holds no sample: the topic spans 0 to {(stamps[-1] - stamps[0]) / 1e9:.9g} s "
                    "(windows are in seconds from its first stamp)"
                )
            pieces.append(inside)
    if split_gap is None:
        return pieces
    gap_ns = float(split_gap) * 1e9
    out = []
    for piece in pieces:
        cuts = np.nonzero(np.diff(stamps[piece]) > gap_ns)[0] + 1
        out.extend(np.split(piece, cuts))
    return out


def _check_options(stamp: Any, split_gap: Any, dtype: Any, joints: Any, parent: Any, child: Any) -> None:
    if stamp not in _STAMPS:
        raise ValueError(f"stamp must be 'header' (the message's own stamp) or 'receive' (the bag's), got {stamp!r}")
    if split_gap is not None:
        if isinstance(split_gap, bool) or not isinstance(split_gap, (int, float)):
            raise TypeError(f"split_gap must be a number of seconds, got {type(split_gap).__name__}")
        if not (math.isfinite(split_gap) and split_gap > 0):
            raise ValueError(f"split_gap must be positive and finite (seconds), got {split_gap!r}")
    if not isinstance(dtype, torch.dtype) or not dtype.is_floating_point:
        raise TypeError(f"dtype must be a floating torch.dtype, got {dtype!r}")
    if joints is not None and (isinstance(joints, str) or not all(isinstance(j, str) for j in joints) or not joints):
        raise TypeError(f"joints must be a non-empty list of joint names, got {joints!r}")
    if joints is not None and len(set(joints)) != len(joints):
        raise ValueError(f"joints repeats a name: {list(joints)}")
    for name, frame in (("parent", parent), ("child", child)):
        if frame is not None and not isinstance(frame, str):
            raise TypeError(f"{name} must be a frame name (str), got {type(frame).__name__}")


def _kind(msgtype: str, topic: str, parent: Any, child: Any, joints: Any) -> str:
    base = msgtype.rsplit("/", 1)[-1]
    kind = {"TFMessage": "tf", "tfMessage": "tf", "JointState": "joint_state", "JointTrajectory": "joint_trajectory"}.get(base, "pose")
    if kind == "tf" and (parent is None or child is None):
        raise ValueError(f"topic {topic!r} carries transforms ({msgtype}): pass parent= and child= frames")
    if kind != "tf" and (parent is not None or child is not None):
        raise ValueError(f"parent= and child= apply to a tf topic, but {topic!r} carries {msgtype}")
    if joints is not None and kind not in ("joint_state", "joint_trajectory"):
        raise ValueError(f"joints= applies to JointState or JointTrajectory topics, but {topic!r} carries {msgtype}")
    return kind


def _to_demonstrations(samples: Samples, kind: str, index_sets: list[np.ndarray], shift_time: bool, dtype: torch.dtype) -> list:
    demos = []
    for index in index_sets:
        stamps = samples.stamps[index]
        origin = int(stamps[0]) if shift_time else 0
        # exact integer difference first, then one correctly rounded division
        t = torch.from_numpy((stamps - origin).astype(np.float64) / 1e9).to(dtype)
        values = torch.from_numpy(samples.values[index]).to(dtype)
        if kind == "joint_state":
            demos.append(Demonstration(t, values, names=samples.names))
        else:
            demos.append(PoseDemonstration(t, values[:, :3], values[:, 3:7]))
    return demos


def load_rosbag(
    path: str | os.PathLike,
    topic: str,
    *,
    parent: str | None = None,
    child: str | None = None,
    joints: Sequence[str] | None = None,
    stamp: str = "header",
    split_gap: float | None = None,
    windows: Sequence[tuple[float, float]] | None = None,
    static_topic: str = "/tf_static",
    sort: bool = False,
    shift_time: bool = True,
    dtype: torch.dtype = torch.float64,
) -> list[PoseDemonstration] | list[Demonstration]:
    """Read demonstrations from one topic of a ROS 1 or ROS 2 bag.

    Example (a bag recorded with ``rosbag record /tool_pose /joint_states /tf /tf_static``)::

        poses = tp.data.load_rosbag("demo.bag", topic="/tool_pose", split_gap=1.0)
        tool = tp.data.load_rosbag("demo.bag", topic="/tf", parent="world", child="tool0")
        arm = tp.data.load_rosbag("demo.bag", topic="/joint_states", joints=arm.joint_names)

    Args:
        path: a ROS 1 ``.bag`` file, or a ROS 2 bag folder (``metadata.yaml`` with sqlite3
            ``.db3`` or ``.mcap`` storage; the storage file itself is accepted too).
        topic: the topic to read (see the module docstring for the message types).
        parent: for a tf topic: the frame the poses are expressed in (e.g. ``"world"``).
        child: for a tf topic: the frame whose pose is read (e.g. the tool frame). The chain
            ``parent -> ... -> child`` may pass through any frames of the tf tree, up and down,
            and mixes dynamic transforms (``topic``) with static ones (``static_topic``). It is
            sampled at the stamps of the dynamic transform nearest ``child``; other dynamic
            transforms of the chain are interpolated there as tf2 does (linearly in translation,
            slerp in rotation), and stamps outside their recorded span are dropped (logged).
        joints: for JointState / JointTrajectory topics: the joints to keep, in this order
            (e.g. ``arm.joint_names``). ``None``: every joint, in the messages' order.
        stamp: ``"header"`` (the message's ``header.stamp``, set where it was measured) or
            ``"receive"`` (when the bag recorded it, which adds transport delay; for messages
            without a header).
        split_gap: split into several demonstrations wherever consecutive stamps are more than
            this many seconds apart (pauses between repetitions). ``None``: no split.
        windows: ``[(start, stop), ...]`` seconds from the topic's first stamp (both included):
            one demonstration per window, each split further by ``split_gap`` if given.
        static_topic: where static transforms are read for a tf chain (ignored when absent).
        sort: sort messages by stamp first, for recorders that write them out of order. Off by
            default: out-of-order stamps are then an error.
        shift_time: each demonstration's time starts at 0 (else seconds since the epoch, float64,
            about 0.2 us resolution at today's dates).
        dtype: floating dtype of the returned tensors.

    Returns:
        A list of demonstrations in time order: :class:`~torchpwlfd.data.PoseDemonstration`
        (``t (N,)`` s, ``position (N, 3)`` m, ``quaternion (N, 4)`` unit xyzw, sign-continuous)
        for pose and tf topics, :class:`~torchpwlfd.data.Demonstration` (``t (N,)``,
        ``y (N, J)``, ``names``) for joint topics. A JointTrajectory topic gives one
        demonstration per message, timed by ``time_from_start`` (not shifted, not split).

    Raises:
        ValueError: a missing topic (the message lists the topics there are), a message type it
            cannot read, an empty topic, stamps that are not strictly increasing, a frame not in
            the tf tree or not connected to the other, joints not in the messages, a window
            without samples, a file that is not a bag.
        TypeError: arguments of the wrong type.
        FileNotFoundError: ``path`` does not exist.
    """
    _check_options(stamp, split_gap, dtype, joints, parent, child)
    path = Path(path)
    reader = _open_reader(path)
    try:
        connections = _connections(reader, topic, path)
        kind = _kind(connections[0].msgtype, topic, parent, child, joints)
        if sum(c.msgcount for c in connections) == 0 and kind != "tf":
            raise ValueError(f"topic {topic!r} of the bag {str(path)!r} holds no messages")
        if kind == "joint_trajectory":
            if split_gap is not None or windows is not None:
                raise ValueError("split_gap and windows do not apply to a JointTrajectory topic (one message, one trajectory)")
            return read_joint_trajectories(reader, connections, topic, joints, dtype)
        if kind == "tf":
            static = [c for c in reader.connections if c.topic == static_topic and static_topic != topic]
            samples = read_tf(reader, connections, static, parent, child, stamp=stamp, topic=topic, sort=sort)
        elif kind == "joint_state":
            samples = read_joint_states(reader, connections, topic, stamp, joints)
        else:
            samples = read_poses(reader, connections, topic, stamp)
    finally:
        reader.close()
    if samples.stamps.size == 0:
        raise ValueError(f"topic {topic!r} of the bag {str(path)!r} holds no messages")
    order = check_order(samples.stamps, topic, sort=sort)
    if order is not None:
        samples = Samples(samples.stamps[order], samples.values[order], samples.names)
    return _to_demonstrations(samples, kind, _segments(samples.stamps, split_gap, windows), shift_time, dtype)
