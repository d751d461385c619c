"""Export of joint trajectories for a robot: CSV and trajectory_msgs/JointTrajectory bags (ROS 1,
ROS 2 sqlite3, ROS 2 mcap), read back with the package's own loaders and independently."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

import torchpwlfd as tp

EPS = float(np.finfo(np.float64).eps)
IIWA_JOINTS = [f"lbr_iiwa_joint_{j}" for j in range(1, 8)]


@pytest.fixture
def iiwa_joints(shared_data) -> tp.Demonstration:
    return tp.data.load_joint_csv(shared_data / "joint" / "iiwa" / "joint_gaussian_2.csv", rate_hz=100.0, names=IIWA_JOINTS)


def _bag_path(tmp_path: Path, fmt: str) -> tuple[Path, dict]:
    if fmt == "ros1":
        return tmp_path / "trajectory.bag", {}
    return tmp_path / f"trajectory_{fmt}", {"storage": fmt}


def test_joint_csv_round_trip_is_exact(iiwa_joints, tmp_path):
    path = tmp_path / "q.csv"
    tp.data.save_joint_csv(path, iiwa_joints.t, iiwa_joints.y, IIWA_JOINTS)
    assert path.read_text().splitlines()[0] == "time," + ",".join(IIWA_JOINTS)
    back = tp.data.load_joint_csv(path, shift_time=False)
    assert back.names == tuple(IIWA_JOINTS)
    assert torch.equal(back.t, iiwa_joints.t) and torch.equal(back.y, iiwa_joints.y)  # repr() text parsed back: the same bits, no arithmetic
    # a float32 trajectory goes through float64, exactly
    tp.data.save_joint_csv(tmp_path / "f32.csv", iiwa_joints.t.float(), iiwa_joints.y.float())
    back32 = tp.data.load_joint_csv(tmp_path / "f32.csv", shift_time=False, dtype=torch.float32)
    assert torch.equal(back32.y, iiwa_joints.y.float()) and back32.names == tuple(f"joint_{j}" for j in range(7))  # float32 -> float64 -> repr -> float32: exact


@pytest.mark.parametrize("fmt", ["ros1", "sqlite3", "mcap"])
def test_joint_trajectory_bag_round_trip(iiwa_joints, tmp_path, fmt):
    pytest.importorskip("rosbags")
    t, q = iiwa_joints.t, iiwa_joints.y
    qd = torch.gradient(q, spacing=(t,), dim=0)[0]
    path, options = _bag_path(tmp_path, fmt)
    stamp = 1_734_000_000_000_000_007
    written = tp.data.save_joint_trajectory_bag(path, t, q, IIWA_JOINTS, velocities=qd, stamp_ns=stamp, **options)
    assert written == path

    (back,) = tp.data.load_rosbag(path, topic="/joint_trajectory")
    assert back.names == tuple(IIWA_JOINTS)
    assert torch.equal(back.y, q)  # float64 in the message: exact
    # time_from_start is rounded to the nanosecond: |error| <= 0.5 ns plus one rounding of t
    # (eps(dtype) x max t: the division ns / 1e9 and the cast to dtype). Validated in float32
    # just below: the same bag read as float32 against t in float32, the same formula at eps32.
    # A clock shifted by one sample (10 ms) is 1e4 x even the float32 bound.
    assert float((back.t - t).abs().max()) <= 0.5e-9 + EPS * float(t[-1])
    back32 = tp.data.load_rosbag(path, topic="/joint_trajectory", dtype=torch.float32)[0]
    eps32 = float(torch.finfo(torch.float32).eps)
    assert float((back32.t.double() - t.float().double()).abs().max()) <= 0.5e-9 + eps32 * float(t[-1])
    reordered = tp.data.load_rosbag(path, topic="/joint_trajectory", joints=IIWA_JOINTS[::-1])[0]
    assert torch.equal(reordered.y, q.flip(-1)) and reordered.names == tuple(IIWA_JOINTS[::-1])  # a column permutation: no arithmetic

    # read independently with rosbags: message type, header stamp, velocities, durations
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    with AnyReader([path], default_typestore=get_typestore(Stores.LATEST)) as reader:
        (connection,) = reader.connections
        assert connection.msgtype == "trajectory_msgs/msg/JointTrajectory"
        ((_, receive, raw),) = list(reader.messages())
        message = reader.deserialize(raw, connection.msgtype)
    assert receive == stamp
    assert message.header.stamp.sec * 10**9 + message.header.stamp.nanosec == stamp
    np.testing.assert_array_equal(np.stack([p.velocities for p in message.points]), qd.numpy())  # float64 stored as written
    durations = np.array([p.time_from_start.sec * 10**9 + p.time_from_start.nanosec for p in message.points])
    np.testing.assert_array_equal(durations, np.rint(t.numpy() * 1e9).astype(np.int64))  # the exporter's own rint(t x 1e9) on the same t


def test_adapted_joint_trajectory_exported_and_read_back(iiwa_joints, tmp_path):
    """The workflow a robot needs: learn, adapt to a joint via-point, export, read back."""
    pytest.importorskip("rosbags")
    demo = tp.Demonstration(iiwa_joints.t[::20], iiwa_joints.y[::20], names=IIWA_JOINTS)
    model = tp.GPMovementPrimitive().fit([demo])
    t = torch.linspace(0.0, float(demo.t[-1]), 200, dtype=torch.float64)
    target = demo.y[len(demo.t) // 2] + 0.05
    adapted = model.adapt(tp.ViaPoints(t=demo.t[len(demo.t) // 2 : len(demo.t) // 2 + 1], y=target.unsqueeze(0)))
    q = adapted(t).detach()
    path = tp.data.save_joint_trajectory_bag(tmp_path / "adapted", t, q, IIWA_JOINTS, storage="mcap")
    (back,) = tp.data.load_rosbag(path, topic="/joint_trajectory")
    assert torch.equal(back.y, q)  # float64 in the message: stored and read without arithmetic
    tp.data.save_joint_csv(tmp_path / "adapted.csv", t, q, IIWA_JOINTS)
    assert torch.equal(tp.data.load_joint_csv(tmp_path / "adapted.csv").y, q)  # repr() text parsed back: the same bits


def test_export_errors(tmp_path):
    t = torch.linspace(0.0, 1.0, 5, dtype=torch.float64)
    q = torch.zeros(5, 2, dtype=torch.float64)
    with pytest.raises(ValueError, match="names must hold one name per joint"):
        tp.data.save_joint_csv(tmp_path / "a.csv", t, q, ["a"])
    with pytest.raises(ValueError, match="distinct"):
        tp.data.save_joint_csv(tmp_path / "a.csv", t, q, ["a", "a"])
    with pytest.raises(ValueError, match="^t"):
        tp.data.save_joint_csv(tmp_path / "a.csv", t.flip(0), q, ["a", "b"])
    with pytest.raises(ValueError, match="same length"):
        tp.data.save_joint_csv(tmp_path / "a.csv", t[:4], q, ["a", "b"])
    with pytest.raises(ValueError, match="q must have shape"):
        tp.data.save_joint_csv(tmp_path / "a.csv", t, q[:, 0], ["a"])
    with pytest.raises(ValueError, match="q"):
        tp.data.save_joint_csv(tmp_path / "a.csv", t, q.fill_diagonal_(float("nan")), ["a", "b"])
    with pytest.raises(TypeError, match="names"):
        tp.data.save_joint_csv(tmp_path / "a.csv", t, torch.zeros(5, 2), "ab")
    with pytest.raises(ValueError, match="time_column"):
        tp.data.save_joint_csv(tmp_path / "a.csv", t, torch.zeros(5, 2), ["time", "b"])
    pytest.importorskip("rosbags")
    q = torch.zeros(5, 2, dtype=torch.float64)
    with pytest.raises(ValueError, match=r"t must start at or after 0"):
        tp.data.save_joint_trajectory_bag(tmp_path / "b.bag", t - 1.0, q, ["a", "b"])
    with pytest.raises(ValueError, match="storage"):
        tp.data.save_joint_trajectory_bag(tmp_path / "c", t, q, ["a", "b"], storage="zip")
    with pytest.raises(ValueError, match="ROS 1 bag is a file ending in .bag"):
        tp.data.save_joint_trajectory_bag(tmp_path / "d", t, q, ["a", "b"], ros_version=1)
    with pytest.raises(ValueError, match="velocities"):
        tp.data.save_joint_trajectory_bag(tmp_path / "e.bag", t, q, ["a", "b"], velocities=q[:, :1])
    tp.data.save_joint_trajectory_bag(tmp_path / "f.bag", t, q, ["a", "b"])
    with pytest.raises(FileExistsError, match="never overwritten"):
        tp.data.save_joint_trajectory_bag(tmp_path / "f.bag", t, q, ["a", "b"])
    with pytest.raises(ValueError, match="split_gap and windows do not apply"):
        tp.data.load_rosbag(tmp_path / "f.bag", topic="/joint_trajectory", split_gap=1.0)
    with pytest.raises(ValueError, match=r"joints \['c'\] are not all in its joint_names"):
        tp.data.load_rosbag(tmp_path / "f.bag", topic="/joint_trajectory", joints=["c"])


def test_missing_rosbags_is_a_clear_import_error(monkeypatch, tmp_path):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "rosbags" else real(name, *a))
    t = torch.linspace(0.0, 1.0, 3, dtype=torch.float64)
    with pytest.raises(ImportError, match=r"torchpwlfd\[ros\]"):
        tp.data.save_joint_trajectory_bag(tmp_path / "a.bag", t, torch.zeros(3, 1, dtype=torch.float64), ["a"])
    with pytest.raises(ImportError, match=r"load_rosbag needs the rosbags package"):
        tp.data.load_rosbag(tmp_path / "a.bag", topic="/x")
