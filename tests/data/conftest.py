"""Bags written with ``rosbags`` itself (ROS 1, ROS 2 sqlite3, ROS 2 mcap) for the data tests."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np
import pytest

FORMATS = ("ros1", "sqlite3", "mcap")

# tf2_msgs is not in rosbags' ROS 1 Noetic store; its definition is one line.
_TF_MSG = "geometry_msgs/TransformStamped[] transforms\n"


class BagTypes:
    """Message constructors of one ROS version (ROS 1 headers carry a ``seq``)."""

    def __init__(self, fmt: str):
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore

        self.fmt = fmt
        self.ros1 = fmt == "ros1"
        self.store = get_typestore(Stores.ROS1_NOETIC if self.ros1 else Stores.ROS2_HUMBLE)
        if "tf2_msgs/msg/TFMessage" not in self.store.types:
            self.store.register(get_types_from_msg(_TF_MSG, "tf2_msgs/msg/TFMessage"))
        self.types = self.store.types

    def time(self, ns: int) -> Any:
        return self.types["builtin_interfaces/msg/Time"](sec=int(ns) // 10**9, nanosec=int(ns) % 10**9)

    def header(self, ns: int, frame: str = "world") -> Any:
        kwargs = {"seq": 0} if self.ros1 else {}
        return self.types["std_msgs/msg/Header"](stamp=self.time(ns), frame_id=frame, **kwargs)

    def pose(self, row: Iterable[float]) -> Any:
        x, y, z, qx, qy, qz, qw = (float(v) for v in row)
        T = self.types
        return T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=x, y=y, z=z),
            orientation=T["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
        )

    def pose_stamped(self, ns: int, row: Iterable[float], frame: str = "world") -> Any:
        return self.types["geometry_msgs/msg/PoseStamped"](header=self.header(ns, frame), pose=self.pose(row))

    def transform(self, ns: int, parent: str, child: str, row: Iterable[float]) -> Any:
        x, y, z, qx, qy, qz, qw = (float(v) for v in row)
        T = self.types
        return T["geometry_msgs/msg/TransformStamped"](
            header=self.header(ns, parent),
            child_frame_id=child,
            transform=T["geometry_msgs/msg/Transform"](
                translation=T["geometry_msgs/msg/Vector3"](x=x, y=y, z=z),
                rotation=T["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
            ),
        )

    def tf(self, transforms: list[Any]) -> Any:
        return self.types["tf2_msgs/msg/TFMessage"](transforms=transforms)

    def joint_state(self, ns: int, names: list[str], position: np.ndarray) -> Any:
        empty = np.zeros(0, dtype=np.float64)
        return self.types["sensor_msgs/msg/JointState"](
            header=self.header(ns, ""), name=list(names), position=np.asarray(position, dtype=np.float64),
            velocity=empty, effort=empty,
        )

    def odometry(self, ns: int, row: Iterable[float]) -> Any:
        T = self.types
        covariance = np.zeros(36, dtype=np.float64)
        zero = T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
        return T["nav_msgs/msg/Odometry"](
            header=self.header(ns),
            child_frame_id="base",
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=self.pose(row), covariance=covariance),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](
                twist=T["geometry_msgs/msg/Twist"](linear=zero, angular=zero), covariance=covariance
            ),
        )


def write_bag(path: Path, types: BagTypes, topics: dict[str, tuple[str, list[tuple[int, Any]]]]) -> Path:
    """Write ``{topic: (msgtype, [(receive ns, message), ...])}``; messages in the given order.

    Returns the path to read: the ``.bag`` file (ROS 1) or the bag folder (ROS 2).
    """
    if types.ros1:
        from rosbags.rosbag1 import Writer

        path = path.with_suffix(".bag")
        writer = Writer(path)
        add = lambda topic, msgtype: writer.add_connection(topic, msgtype, typestore=types.store)  # noqa: E731
        serialize = types.store.serialize_ros1
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        plugin = StoragePlugin.MCAP if types.fmt == "mcap" else StoragePlugin.SQLITE3
        writer = Writer(path, version=9, storage_plugin=plugin)
        add = lambda topic, msgtype: writer.add_connection(topic, msgtype, typestore=types.store)  # noqa: E731
        serialize = types.store.serialize_cdr
    with writer:
        for topic, (msgtype, messages) in topics.items():
            connection = add(topic, msgtype)
            for receive, message in messages:
                writer.write(connection, int(receive), serialize(message, msgtype))
    return path


@pytest.fixture(params=FORMATS)
def bag_types(request) -> BagTypes:
    pytest.importorskip("rosbags")
    return BagTypes(request.param)


@pytest.fixture
def make_bag_types() -> Callable[[str], BagTypes]:
    """``make_bag_types("mcap")``: the constructors of one format, for tests that need only one."""
    pytest.importorskip("rosbags")
    return BagTypes


@pytest.fixture
def bag_writer(tmp_path) -> Callable[..., Path]:
    """``bag_writer(types, topics, name="demo")`` -> the path of a new bag in ``tmp_path``."""

    def write(types: BagTypes, topics: dict, name: str = "demo") -> Path:
        return write_bag(tmp_path / f"{name}_{types.fmt}", types, topics)

    return write
