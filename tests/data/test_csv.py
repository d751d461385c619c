"""Flexible CSV loading: the real joint and pose files, and the same pose data written the ways
recorders and spreadsheets write it (read back exactly); clear errors; dir(tp.data)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import torchpwlfd as tp
from torchpwlfd.data import load_joint_csv, load_pose_csv

ROOT = Path(__file__).resolve().parents[2]


def _raw(path: Path) -> tuple[list[str], np.ndarray]:
    """Independent parse: header and float64 values."""
    lines = path.read_text().splitlines()
    return lines[0].split(","), np.array([[float(v) for v in line.split(",")] for line in lines[1:] if line])


# --- the real joint files -------------------------------------------------------------------------


@pytest.mark.parametrize(("robot", "name", "rate", "joints"), [("iiwa", "joint_gaussian", 100.0, 7), ("adam", "Grasping", 30.0, 6)])
def test_real_joint_files(shared_data, robot, name, rate, joints):
    for k in (1, 2, 3):
        path = shared_data / "joint" / robot / f"{name}_{k}.csv"
        header, values = _raw(path)
        demo = load_joint_csv(path, rate_hz=rate)
        assert demo.names == tuple(f"joint_{j}" for j in range(joints)) == tuple(header)
        np.testing.assert_array_equal(demo.y.numpy(), values)  # the same text, both parsed correctly rounded
        np.testing.assert_array_equal(demo.t.numpy(), np.arange(values.shape[0]) / rate)  # the loader's own arange / rate
        # the data README: these rates keep every joint below 1 rad/s
        assert float((torch.diff(demo.y, dim=0) / torch.diff(demo.t).unsqueeze(-1)).abs().max()) < 1.0
    with pytest.raises(ValueError, match=r"no time column \(looked for time, t, timestamp, stamp.*found joint_0.*rate_hz="):
        load_joint_csv(path)


def test_joint_columns_names_and_time_column(shared_data, tmp_path):
    path = shared_data / "joint" / "adam" / "Grasping_1.csv"
    _, values = _raw(path)
    picked = load_joint_csv(path, rate_hz=30.0, columns=["joint_5", "JOINT_0", 2])
    np.testing.assert_array_equal(picked.y.numpy(), values[:, [5, 0, 2]])  # the same text parsed, columns picked
    assert picked.names == ("joint_5", "joint_0", "joint_2")
    renamed = load_joint_csv(path, rate_hz=30.0, names=[f"rb1_right_arm_joint_{j}" for j in range(6)])
    assert renamed.names[0] == "rb1_right_arm_joint_0"

    # a time column called Stamp, in milliseconds, semicolons, decimal commas, 0.5 s offset
    t_ms = 500.0 + np.arange(values.shape[0]) * 20.0
    lines = ["Stamp;" + ";".join(f"j{j}" for j in range(6))]
    lines += [";".join(repr(float(v)).replace(".", ",") for v in (tk, *row)) for tk, row in zip(t_ms, values)]
    (tmp_path / "ms.csv").write_text("\n".join(lines) + "\n")
    demo = load_joint_csv(tmp_path / "ms.csv", time_unit="ms", decimal=",")
    np.testing.assert_array_equal(demo.y.numpy(), values)  # repr() text with ',' for '.': the same bits parsed
    # (t - t0) ms are exact integers 20 k; the loader's fl(20 k x fl(1e-3)) and the reference's
    # fl(k x fl(0.02)) are each two roundings off k / 50, so at most 4 u = 2 eps(dtype) apart
    # (relative; c = 2, n = 1, cond = 1). Validated in float32 below: the same file read as float32
    # against the reference in float32 arithmetic is 0.998 eps32 apart at most (float64: 0 here),
    # inside 2 eps32. A wrong unit (ms read as s) is 1e3 x off, far outside.
    np.testing.assert_allclose(demo.t.numpy(), np.arange(values.shape[0]) * 0.02, rtol=2 * np.finfo(np.float64).eps, atol=0)
    demo32 = load_joint_csv(tmp_path / "ms.csv", time_unit="ms", decimal=",", dtype=torch.float32)
    reference32 = np.arange(values.shape[0], dtype=np.float32) * np.float32(0.02)
    np.testing.assert_allclose(demo32.t.numpy(), reference32, rtol=2 * np.finfo(np.float32).eps, atol=0)
    with pytest.raises(ValueError, match="decimal=','"):
        load_joint_csv(tmp_path / "ms.csv", time_unit="ms")
    with pytest.raises(ValueError, match="rate_hz and time_column exclude each other"):
        load_joint_csv(tmp_path / "ms.csv", rate_hz=50.0, time_column="Stamp")
    # without a header: positions; time in column 0 named explicitly
    (tmp_path / "bare.csv").write_text("\n".join(lines[1:]) + "\n")
    bare = load_joint_csv(tmp_path / "bare.csv", header=False, time_column=0, columns=[1, 2], decimal=",", time_unit="ms")
    assert bare.names is None
    np.testing.assert_array_equal(bare.y.numpy(), values[:, :2])  # the same text parsed
    with pytest.raises(ValueError, match="has no header.*positions"):
        load_joint_csv(tmp_path / "bare.csv", header=False, rate_hz=30.0, columns=["j0"], decimal=",")
    with pytest.raises(ValueError, match="has no column 'joint_9'"):
        load_joint_csv(path, rate_hz=30.0, columns=["joint_9"])
    with pytest.raises(ValueError, match="rate_hz must be positive"):
        load_joint_csv(path, rate_hz=0.0)


# --- pose files written in other conventions ----------------------------------------------------------


@pytest.fixture
def obstacle(shared_data) -> tuple[tp.PoseDemonstration, np.ndarray]:
    """The iiwa recording and its raw columns x,y,z,qx,qy,qz,qw,time."""
    path = shared_data / "iiwa" / "obstacle_3.csv"
    header, values = _raw(path)
    assert header == ["x", "y", "z", "qx", "qy", "qz", "qw", "time"]
    return load_pose_csv(path), values


def _write(path: Path, header: list[str] | None, rows: np.ndarray, delimiter: str = ",") -> Path:
    lines = [] if header is None else [delimiter.join(header)]
    lines += [delimiter.join(repr(float(v)) for v in row) for row in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


def _same(demo: tp.PoseDemonstration, reference: tp.PoseDemonstration) -> None:
    # every variant holds repr() of the reference file's float64 numbers: the parse gives the same
    # bits, and the same operations (shift, sign continuity on a contiguous copy) run on them
    assert torch.equal(demo.t, reference.t)  # the same bits, then the same t - t0
    assert torch.equal(demo.position, reference.position)  # the same bits, no arithmetic
    assert torch.equal(demo.quaternion, reference.quaternion)  # the same numbers, the same normalisation


def test_pose_variants_read_back_exactly(obstacle, tmp_path):
    reference, raw = obstacle
    xyz, q_xyzw, time = raw[:, :3], raw[:, 3:7], raw[:, 7:]
    q_wxyz = q_xyzw[:, [3, 0, 1, 2]]
    capitalised = ["X", "Y", "Z", "QX", "QY", "QZ", "QW", "Timestamp"]
    variants = {
        "semicolon, capitalised, timestamp": (
            _write(tmp_path / "a.csv", capitalised, raw, ";"), {}),
        "tab, t": (_write(tmp_path / "b.tsv", ["t", "qw", "qx", "qy", "qz", "x", "y", "z"],
                          np.concatenate([time, q_wxyz, xyz], 1), "\t"), {}),
        "spaces, no header": (_write(tmp_path / "c.txt", None, raw, " "), {"header": False}),
        "no header, wxyz": (_write(tmp_path / "d.csv", None, np.concatenate([xyz, q_wxyz, time], 1)),
                            {"header": False, "quaternion_order": "wxyz"}),
        "mapped names, wxyz group": (
            _write(tmp_path / "e.csv", ["stamp_s", "pos_x", "pos_y", "pos_z", "q0", "q1", "q2", "q3", "gripper"],
                   np.concatenate([time, xyz, q_wxyz, np.zeros_like(time)], 1)),
            {"columns": {"position": ["pos_x", "pos_y", "pos_z"], "quaternion": ["q0", "q1", "q2", "q3"]},
             "quaternion_order": "wxyz", "time_column": "stamp_s"}),
        "positions by index": (_write(tmp_path / "f.csv", None, np.concatenate([time, raw[:, :7]], 1)),
                               {"header": False, "columns": {"time": 0, "x": 1, "y": 2, "z": 3, "qx": 4, "qy": 5, "qz": 6, "qw": 7}}),
    }
    for label, (path, options) in variants.items():
        _same(load_pose_csv(path, **options), reference)

    # time in nanoseconds as integers, as ROS tools export it
    ns = 1_734_000_000_000_000_000 + np.rint((time[:, 0] - time[0, 0]) * 1e9).astype(np.int64)
    lines = ["time_ns,x,y,z,qx,qy,qz,qw"] + [
        ",".join([str(n), *(repr(float(v)) for v in row)]) for n, row in zip(ns, raw[:, :7])
    ]
    (tmp_path / "ns.csv").write_text("\n".join(lines) + "\n")
    from_ns = load_pose_csv(tmp_path / "ns.csv", time_column="time_ns", time_unit="ns")
    torch.testing.assert_close(from_ns.position, reference.position, rtol=0, atol=0)  # the same repr() text parsed
    # 1.7e18 ns read as float64 keeps 256 ns steps: the shifted times are within 256 ns + rounding
    np.testing.assert_allclose(from_ns.t.numpy(), reference.t.numpy(), rtol=0, atol=3e-7)


def test_rate_and_position_only(obstacle, tmp_path):
    reference, raw = obstacle
    no_time = _write(tmp_path / "no_time.csv", ["x", "y", "z", "qx", "qy", "qz", "qw"], raw[:, :7])
    demo = load_pose_csv(no_time, rate_hz=250.0)
    np.testing.assert_array_equal(demo.t.numpy(), np.arange(raw.shape[0]) / 250.0)  # the loader's own arange / rate
    assert torch.equal(demo.position, reference.position)  # the same repr() text parsed
    with pytest.raises(ValueError, match=r"lacks the column\(s\) time .*rate_hz= or time_column="):
        load_pose_csv(no_time)
    with pytest.raises(ValueError, match="drop_duplicates needs a time column"):
        load_pose_csv(no_time, rate_hz=250.0, drop_duplicates=True)

    positions = _write(tmp_path / "xyz.csv", ["Time", "X", "Y", "Z"], raw[:, [7, 0, 1, 2]])
    with pytest.raises(ValueError, match=r"lacks the column\(s\) qx, qy, qz, qw .*position_only=True"):
        load_pose_csv(positions)
    only = load_pose_csv(positions, position_only=True)
    assert isinstance(only, tp.Demonstration) and only.names == ("x", "y", "z")
    assert torch.equal(only.y, reference.position) and torch.equal(only.t, reference.t)  # the same text parsed, the same t - t0
    # a full pose file read as positions only ignores the quaternion
    assert torch.equal(load_pose_csv(tmp_path / "no_time.csv", rate_hz=1.0, position_only=True).y, reference.position)  # parsed text
    bare = _write(tmp_path / "bare_xyz.csv", None, raw[:, :3])
    assert torch.equal(load_pose_csv(bare, header=False, position_only=True, rate_hz=100.0).y, reference.position)  # parsed text


def test_pose_csv_errors(obstacle, tmp_path):
    _, raw = obstacle
    rows = raw[:5]
    # an exact name wins over case-insensitive ones; two case-insensitive matches are ambiguous
    both = _write(tmp_path / "both.csv", ["x", "y", "z", "qx", "qy", "qz", "qw", "TIME", "Time"], np.concatenate([rows, rows[:, 7:]], 1))
    with pytest.raises(ValueError, match="several columns named 'time'.*time_column="):
        load_pose_csv(both)
    assert load_pose_csv(both, time_column="Time").n_samples == 5
    with pytest.raises(ValueError, match="rate_hz and a time column exclude each other"):
        load_pose_csv(both, time_column="TIME", rate_hz=10.0)
    bare = _write(tmp_path / "bare.csv", None, rows[:, :6])
    with pytest.raises(ValueError, match=r"no header and 6 columns; the default layout is x,y,z,qx,qy,qz,qw,time"):
        load_pose_csv(bare, header=False)
    with pytest.raises(ValueError, match="quaternion_order"):
        load_pose_csv(both, quaternion_order="wxzy")
    with pytest.raises(ValueError, match=r"unknown key\(s\) 'roll'"):
        load_pose_csv(both, columns={"roll": "x"})
    with pytest.raises(ValueError, match=r"columns\['quaternion'\] must list 4 columns"):
        load_pose_csv(both, columns={"quaternion": ["qx", "qy"]})
    with pytest.raises(ValueError, match=r"columns\['x'\].*no column 'pos_x'"):
        load_pose_csv(both, columns={"x": "pos_x"})
    with pytest.raises(ValueError, match="used for two fields"):
        load_pose_csv(both, columns={"x": "y"}, time_column="Time")
    with pytest.raises(ValueError, match="time_unit"):
        load_pose_csv(both, time_unit="h")
    with pytest.raises(ValueError, match="delimiter"):
        load_pose_csv(both, delimiter=";;")


# --- the package's namespace ------------------------------------------------------------------------------


def test_dir_lists_the_loaders_and_import_stays_light():
    names = dir(tp.data)
    for name in ("load_lasa", "load_pose_csv", "save_pose_csv", "lasa_shapes", "load_joint_csv", "load_rosbag",
                 "save_joint_csv", "save_joint_trajectory_bag", "Demonstration", "align"):
        assert name in names
    assert "importlib" not in names and "annotations" not in names
    code = (
        "import sys, torchpwlfd as tp\n"
        "assert callable(tp.data.load_rosbag) and callable(tp.data.save_joint_trajectory_bag)\n"
        "print('rosbags' in sys.modules)\n"
    )
    result = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    assert result.stdout.strip() == "False"  # rosbags is imported only when a bag is read or written
