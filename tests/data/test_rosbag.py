"""load_rosbag: bags written with rosbags itself (ROS 1, ROS 2 sqlite3, ROS 2 mcap) from the real
demonstrations in ../shared/data, read back exactly; bad bags give clear errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import torchpwlfd as tp

pytest.importorskip("rosbags")

EPS = float(np.finfo(np.float64).eps)
EPOCH_NS = 1_734_000_000_123_456_789  # a realistic stamp: seconds since 1970 with nanoseconds


def _stamps(t: torch.Tensor) -> np.ndarray:
    """Header stamps in ns for a demonstration's clock, on an epoch-sized offset."""
    return EPOCH_NS + np.rint(t.numpy() * 1e9).astype(np.int64)


def _pose_rows(demo: tp.PoseDemonstration) -> np.ndarray:
    return np.concatenate([demo.position.numpy(), demo.quaternion.numpy()], axis=1)


def _as_ns(t: torch.Tensor) -> np.ndarray:
    # t < 100 s: float64 spacing there is below 1.5e-14 s, so rounding t * 1e9 recovers the integer ns
    return np.rint(t.numpy() * 1e9).astype(np.int64)


def _ulps(rows: np.ndarray, seed: int, k: int = 4) -> np.ndarray:
    """``rows`` with every entry moved by up to ``k`` ulps: the validation of a float64-only path's
    bound (the tf chain composes in float64 whatever the dtype): the bound must also cover the
    reference computed from inputs a few roundings away, else it held by luck."""
    rng = np.random.default_rng(seed)
    return rows * (1.0 + k * EPS * rng.uniform(-1.0, 1.0, rows.shape))


def _assert_same_quaternions(q: torch.Tensor, reference: np.ndarray) -> None:
    # both unit; the loader casts to q's dtype (u) and renormalises once more: the 4-term norm
    # (n/2 + 1 = 3 u) and the division (u), on components <= 1: 5 u = 2.5 eps(dtype); 3 eps
    # (c = 3, cond = 1, scale 1). Validated in float32 in test_pose_stamped_round_trip. A swapped
    # component order or a lost sign flip is O(1) off.
    tol = 3 * float(torch.finfo(q.dtype).eps)
    np.testing.assert_allclose(q.double().numpy(), reference, rtol=0, atol=tol)


# --- pose topics --------------------------------------------------------------------------------


def test_pose_stamped_round_trip(shared_data, bag_types, bag_writer):
    demo = tp.data.load_pose_csv(shared_data / "iiwa" / "obstacle_1.csv")
    stamps = _stamps(demo.t)
    rows = _pose_rows(demo)
    delay = 1_000_003 + np.arange(stamps.size) * 7  # receive time: transport delay, growing
    messages = [(int(s + d), bag_types.pose_stamped(int(s), r)) for s, d, r in zip(stamps, delay, rows)]
    path = bag_writer(bag_types, {"/tool_pose": ("geometry_msgs/msg/PoseStamped", messages)})

    (back,) = tp.data.load_rosbag(path, topic="/tool_pose")
    assert isinstance(back, tp.PoseDemonstration) and back.n_samples == demo.n_samples
    np.testing.assert_array_equal(_as_ns(back.t), stamps - stamps[0])  # to the nanosecond (integers)
    assert float(back.t[0]) == 0.0  # (s0 - s0) / 1e9: an exact zero
    np.testing.assert_array_equal(back.position.numpy(), rows[:, :3])  # float64 both ways: exact
    _assert_same_quaternions(back.quaternion, rows[:, 3:])
    # the float32 validation of that bound: the same bag read as float32 (measured 0.64 eps32;
    # float64 above: 1.0 eps)
    (back32,) = tp.data.load_rosbag(path, topic="/tool_pose", dtype=torch.float32)
    _assert_same_quaternions(back32.quaternion, rows[:, 3:])

    (received,) = tp.data.load_rosbag(path, topic="/tool_pose", stamp="receive")
    receive = stamps + delay
    np.testing.assert_array_equal(_as_ns(received.t), receive - receive[0])  # integer ns (see _as_ns)

    (absolute,) = tp.data.load_rosbag(path, topic="/tool_pose", shift_time=False)
    # seconds since the epoch in float64: within half an ulp of 1.7e9 s (about 1.2e-7 s)
    np.testing.assert_allclose(absolute.t.numpy(), stamps / 1e9, rtol=0, atol=np.spacing(2.0e9))


def test_odometry_and_transform_topics_remove_sign_flips(shared_data, bag_types, bag_writer):
    # Libro1 holds an antipodal quaternion flip; the bag keeps it, the loader removes it as
    # load_pose_csv does.
    path_csv = shared_data / "adam" / "Libro1.csv"
    reference = tp.data.load_pose_csv(path_csv)
    raw = np.loadtxt(path_csv, delimiter=",", skiprows=1)  # x,y,z,qx,qy,qz,qw,time
    stamps = _stamps(torch.from_numpy(raw[:, 7] - raw[0, 7]))
    odometry = [(int(s), bag_types.odometry(int(s), r)) for s, r in zip(stamps, raw[:, :7])]
    transforms = [(int(s), bag_types.transform(int(s), "map", "hand", r)) for s, r in zip(stamps, raw[:, :7])]
    path = bag_writer(
        bag_types,
        {
            "/odom": ("nav_msgs/msg/Odometry", odometry),
            "/hand": ("geometry_msgs/msg/TransformStamped", transforms),
        },
    )
    for topic in ("/odom", "/hand"):
        (back,) = tp.data.load_rosbag(path, topic=topic)
        np.testing.assert_array_equal(_as_ns(back.t), stamps - stamps[0])  # integer ns (see _as_ns)
        np.testing.assert_array_equal(back.position.numpy(), raw[:, :3])  # float64 stored and read: no arithmetic
        _assert_same_quaternions(back.quaternion, reference.quaternion.numpy())
        assert float((back.quaternion[1:] * back.quaternion[:-1]).sum(-1).min()) > 0.99


# --- tf chains ----------------------------------------------------------------------------------


def _transform_matrix(row: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    matrix = np.eye(4)
    matrix[:3, :3] = Rotation.from_quat(row[3:]).as_matrix()
    matrix[:3, 3] = row[:3]
    return matrix


def _row(matrix: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return np.concatenate([matrix[:3, 3], Rotation.from_matrix(matrix[:3, :3]).as_quat()])


STATIC = {
    ("world", "base"): np.array([0.4, -0.2, 0.1, 0.0, 0.0, np.sin(0.35), np.cos(0.35)]),
    ("wrist", "tool"): np.array([0.0, 0.0, 0.12, np.sin(0.2), 0.0, 0.0, np.cos(0.2)]),
    ("world", "camera"): np.array([1.2, 0.3, 0.9, 0.1, 0.7, -0.1, 0.7]),
}


def _unit(row: np.ndarray) -> np.ndarray:
    out = row.copy()
    out[3:] /= np.linalg.norm(out[3:])
    return out


def test_tf_chain_through_static_and_dynamic_frames(shared_data, bag_types, bag_writer):
    """camera -> world -> base -> wrist -> tool: up to the common root and down again, two static
    transforms on /tf_static, the arm's on /tf, and an unrelated moving frame beside them."""
    demo = tp.data.load_pose_csv(shared_data / "iiwa" / "obstacle_2.csv")
    stamps = _stamps(demo.t)
    wrist = _pose_rows(demo)
    static = {edge: _unit(row) for edge, row in STATIC.items()}
    static_msg = bag_types.tf([bag_types.transform(0, p, c, r) for (p, c), r in static.items()])
    dynamic = []
    for k, (s, r) in enumerate(zip(stamps, wrist)):
        transforms = [bag_types.transform(int(s), "base", "wrist", r)]
        if k % 3 == 0:  # another frame, at its own rate, in the same messages
            transforms.append(bag_types.transform(int(s) + 17, "world", "cart", [k * 1e-3, 0, 0, 0, 0, 0, 1]))
        dynamic.append((int(s) + 500_000, bag_types.tf(transforms)))
    path = bag_writer(
        bag_types,
        {
            "/tf_static": ("tf2_msgs/msg/TFMessage", [(EPOCH_NS - 10**9, static_msg)]),
            "/tf": ("tf2_msgs/msg/TFMessage", dynamic),
        },
    )

    (back,) = tp.data.load_rosbag(path, topic="/tf", parent="camera", child="tool")
    np.testing.assert_array_equal(_as_ns(back.t), stamps - stamps[0])  # integer ns (see _as_ns)
    # four compositions of metre-scale transforms (plus scipy's matrix round trip): each costs a
    # few eps of the scale; 64 eps x scale bounds them with margin (c x n x eps x scale, c = 16,
    # n = 4 compositions, cond = 1: rotations), far below any real error (a transform left out or
    # inverted is >= 0.1 m off). The chain composes in float64 whatever the dtype, so the float32
    # validation is by perturbation: the reference from inputs 4 ulps away stays inside as well.
    perturbed = ({edge: _ulps(row, j) for j, (edge, row) in enumerate(static.items())}, _ulps(wrist, 9))
    for static_rows, wrist_rows in (perturbed, (static, wrist)):  # the unperturbed last: kept below
        fixed = {edge: _transform_matrix(row) for edge, row in static_rows.items()}
        expected = np.stack(
            [
                _row(np.linalg.inv(fixed[("world", "camera")]) @ fixed[("world", "base")] @ _transform_matrix(r) @ fixed[("wrist", "tool")])
                for r in wrist_rows
            ]
        )
        scale = 1.0 + np.abs(expected[:, :3]).max()
        np.testing.assert_allclose(back.position.numpy(), expected[:, :3], rtol=0, atol=64 * EPS * scale)
        sign = np.sign((back.quaternion.numpy() * expected[:, 3:]).sum(1, keepdims=True))
        np.testing.assert_allclose(back.quaternion.numpy(), sign * expected[:, 3:], rtol=0, atol=64 * EPS)

    # the reverse query is the inverse pose, at the same stamps
    (reverse,) = tp.data.load_rosbag(path, topic="/tf", parent="tool", child="camera")
    inverse = np.stack([_row(np.linalg.inv(_transform_matrix(r))) for r in expected])
    np.testing.assert_allclose(reverse.position.numpy(), inverse[:, :3], rtol=0, atol=64 * EPS * scale)


def _smooth_motion(rng: np.random.Generator, n: int, step: float) -> np.ndarray:
    """`(n, 7)` a random smooth path: positions and rotations moving by small steps, as recorded."""
    from scipy.spatial.transform import Rotation

    position = np.cumsum(rng.normal(scale=step, size=(n, 3)), axis=0)
    rotation = Rotation.from_rotvec(np.cumsum(rng.normal(scale=step, size=(n, 3)), axis=0))
    return np.concatenate([position, rotation.as_quat()], axis=1)


def test_tf_two_dynamic_transforms_are_interpolated_like_tf2(make_bag_types, bag_writer):
    """The chain is sampled at the stamps of the transform nearest the child; the other dynamic one
    is interpolated there (lerp, slerp) and stamps outside its span are dropped."""
    from scipy.spatial.transform import Rotation, Slerp

    types = make_bag_types("mcap")  # the interpolation does not depend on the storage
    rng = np.random.default_rng(4)
    outer_ns = EPOCH_NS + np.arange(40) * 10_000_000  # base -> elbow at 100 Hz, 0 .. 390 ms
    inner_ns = EPOCH_NS + 3_000_000 + np.arange(45) * 10_000_000  # elbow -> hand, 3 .. 443 ms
    outer, inner = _smooth_motion(rng, 40, 0.05), _smooth_motion(rng, 45, 0.05)
    messages = [(int(s), types.tf([types.transform(int(s), "base", "elbow", r)])) for s, r in zip(outer_ns, outer)]
    messages += [(int(s), types.tf([types.transform(int(s), "elbow", "hand", r)])) for s, r in zip(inner_ns, inner)]
    messages.sort(key=lambda m: m[0])
    path = bag_writer(types, {"/tf": ("tf2_msgs/msg/TFMessage", messages)}, name="two")

    (back,) = tp.data.load_rosbag(path, topic="/tf", parent="base", child="hand", shift_time=False)
    kept = inner_ns[inner_ns <= outer_ns[-1]]  # 3 + 10 k <= 390 ms: the first 39
    assert kept.size == 39
    np.testing.assert_allclose(back.t.numpy(), kept / 1e9, rtol=0, atol=np.spacing(2.0e9))

    seconds = (outer_ns - outer_ns[0]) / 1e9
    query = (kept - outer_ns[0]) / 1e9
    # lerp, slerp (rotation vectors of steps below 0.2 rad: well conditioned) and one composition
    # of unit-scale transforms: a few eps each; 64 eps x scale is the bound used above, validated
    # the same way (float64-only path): the reference from inputs 4 ulps away stays inside too
    for outer_rows, inner_rows in ((outer, inner), (_ulps(outer, 1), _ulps(inner, 2))):
        slerp = Slerp(seconds, Rotation.from_quat(outer_rows[:, 3:]))
        moved = np.stack([np.interp(query, seconds, outer_rows[:, j]) for j in range(3)], axis=1)
        expected = []
        for k in range(kept.size):
            upper = np.eye(4)
            upper[:3, :3], upper[:3, 3] = slerp(query[k]).as_matrix(), moved[k]
            expected.append(_row(upper @ _transform_matrix(inner_rows[k])))
        expected = np.stack(expected)
        scale = 1.0 + np.abs(expected[:, :3]).max()
        np.testing.assert_allclose(back.position.numpy(), expected[:, :3], rtol=0, atol=64 * EPS * scale)
        sign = np.sign((back.quaternion.numpy() * expected[:, 3:]).sum(1, keepdims=True))
        np.testing.assert_allclose(back.quaternion.numpy(), sign * expected[:, 3:], rtol=0, atol=64 * EPS)


# --- joint states -------------------------------------------------------------------------------

IIWA_JOINTS = [f"lbr_iiwa_joint_{j}" for j in range(1, 8)]


def test_joint_states_selected_and_ordered_by_name(shared_data, bag_types, bag_writer):
    """Each message lists the joints in its own order, a gripper publishes on the same topic, and
    the joints are asked for in yet another order: values come back exactly, by name."""
    demo = tp.data.load_joint_csv(shared_data / "joint" / "iiwa" / "joint_gaussian_1.csv", rate_hz=100.0)
    q = demo.y.numpy()
    stamps = _stamps(demo.t)
    rng = np.random.default_rng(0)
    messages = []
    for k, (s, row) in enumerate(zip(stamps, q)):
        order = rng.permutation(7)
        messages.append((int(s), bag_types.joint_state(int(s), [IIWA_JOINTS[j] for j in order], row[order])))
        if k % 10 == 0:
            messages.append((int(s) + 1, bag_types.joint_state(int(s) + 1, ["finger_left", "finger_right"], [0.01, 0.01])))
    path = bag_writer(bag_types, {"/joint_states": ("sensor_msgs/msg/JointState", messages)})

    wanted = [IIWA_JOINTS[j] for j in (6, 0, 3, 1, 5, 2, 4)]
    (back,) = tp.data.load_rosbag(path, topic="/joint_states", joints=wanted)
    assert isinstance(back, tp.Demonstration) and back.names == tuple(wanted)
    # 24 s of recording: float64 spacing there is below 4e-15 s, rounding t * 1e9 recovers the ns
    np.testing.assert_array_equal(_as_ns(back.t), stamps - stamps[0])  # integer ns
    np.testing.assert_array_equal(back.y.numpy(), q[:, [6, 0, 3, 1, 5, 2, 4]])  # float64 values picked by name: no arithmetic

    with pytest.raises(ValueError, match=r"name different joints.*joints="):
        tp.data.load_rosbag(path, topic="/joint_states")
    with pytest.raises(ValueError, match=r"no message holds every joint.*finger_left.*lbr_iiwa_joint_1"):
        tp.data.load_rosbag(path, topic="/joint_states", joints=["lbr_iiwa_joint_1", "elbow"])


def test_split_by_gap_and_by_windows(shared_data, make_bag_types, bag_writer):
    """Three ADAM grasps recorded one after another with 2 s pauses in one bag."""
    types = make_bag_types("sqlite3")
    names = [f"rb1_right_arm_joint_{j}" for j in range(6)]
    demos = [
        tp.data.load_joint_csv(shared_data / "joint" / "adam" / f"Grasping_{k}.csv", rate_hz=30.0, names=names)
        for k in (1, 2, 3)
    ]
    messages, start, starts = [], EPOCH_NS, []
    for demo in demos:
        stamps = start + np.rint(demo.t.numpy() * 1e9).astype(np.int64)
        starts.append(int(stamps[0]))
        messages += [(int(s), types.joint_state(int(s), names, row)) for s, row in zip(stamps, demo.y.numpy())]
        start = int(stamps[-1]) + 2 * 10**9
    path = bag_writer(types, {"/joint_states": ("sensor_msgs/msg/JointState", messages)})

    (whole,) = tp.data.load_rosbag(path, topic="/joint_states")
    assert whole.n_samples == sum(d.n_samples for d in demos)
    split = tp.data.load_rosbag(path, topic="/joint_states", split_gap=1.0)
    assert len(split) == 3
    for back, demo in zip(split, demos):
        np.testing.assert_array_equal(_as_ns(back.t), _as_ns(demo.t))  # integer ns both
        np.testing.assert_array_equal(back.y.numpy(), demo.y.numpy())  # float64 stored and read: no arithmetic
        assert back.names == tuple(names)

    second = (starts[1] - starts[0]) / 1e9
    windows = [(second - 0.5, second + demos[1].duration + 0.5), (0.0, 1.0)]
    middle, first_second = tp.data.load_rosbag(path, topic="/joint_states", windows=windows)
    np.testing.assert_array_equal(middle.y.numpy(), demos[1].y.numpy())  # float64 stored and read: no arithmetic
    assert first_second.n_samples == 31  # 0, 1/30, ..., 30/30 s, both ends included
    with pytest.raises(ValueError, match=r"windows\[0\] holds no sample"):
        tp.data.load_rosbag(path, topic="/joint_states", windows=[(1000.0, 1001.0)])
    with pytest.raises(ValueError, match="start < stop"):
        tp.data.load_rosbag(path, topic="/joint_states", windows=[(2.0, 1.0)])
    with pytest.raises(ValueError, match="split_gap"):
        tp.data.load_rosbag(path, topic="/joint_states", split_gap=0.0)


# --- bad bags -----------------------------------------------------------------------------------


def _short_poses(types, n: int = 5, start: int = EPOCH_NS) -> list:
    rows = [[0.1 * k, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0] for k in range(n)]
    return [(start + k * 10**7, types.pose_stamped(start + k * 10**7, r)) for k, r in enumerate(rows)]


def test_bad_bags_give_clear_errors(bag_types, bag_writer, tmp_path):
    imu = bag_types.types["sensor_msgs/msg/Imu"]
    vector = bag_types.types["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=9.81)
    rotation = bag_types.types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
    covariance = np.zeros(9, dtype=np.float64)
    imu_message = imu(
        header=bag_types.header(EPOCH_NS), orientation=rotation, orientation_covariance=covariance,
        angular_velocity=vector, angular_velocity_covariance=covariance,
        linear_acceleration=vector, linear_acceleration_covariance=covariance,
    )
    unsorted = _short_poses(bag_types)
    unsorted[2], unsorted[3] = (unsorted[2][0], unsorted[3][1]), (unsorted[3][0], unsorted[2][1])
    repeated = _short_poses(bag_types)
    repeated[3] = (repeated[3][0], repeated[2][1])
    pose = bag_types.pose([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0])
    mixed = _short_poses(bag_types)
    mixed[4] = (mixed[4][0], bag_types.pose_stamped(mixed[4][0], [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0], frame="camera"))
    path = bag_writer(
        bag_types,
        {
            "/tool_pose": ("geometry_msgs/msg/PoseStamped", _short_poses(bag_types)),
            "/imu": ("sensor_msgs/msg/Imu", [(EPOCH_NS, imu_message)]),
            "/empty": ("geometry_msgs/msg/PoseStamped", []),
            "/unsorted": ("geometry_msgs/msg/PoseStamped", unsorted),
            "/repeated": ("geometry_msgs/msg/PoseStamped", repeated),
            "/bare_pose": ("geometry_msgs/msg/Pose", [(EPOCH_NS + k, pose) for k in range(3)]),
            "/mixed": ("geometry_msgs/msg/PoseStamped", mixed),
        },
    )
    with pytest.raises(ValueError, match=r"topic '/nope' is not in the bag.*/imu \(sensor_msgs/msg/Imu\).*/tool_pose"):
        tp.data.load_rosbag(path, topic="/nope")
    with pytest.raises(ValueError, match=r"'/imu' carries sensor_msgs/msg/Imu, which load_rosbag cannot read.*PoseStamped"):
        tp.data.load_rosbag(path, topic="/imu")
    with pytest.raises(ValueError, match="'/empty'.*holds no messages"):
        tp.data.load_rosbag(path, topic="/empty")
    with pytest.raises(ValueError, match=r"strictly increasing.*message 3.*earlier than message 2.*sort=True"):
        tp.data.load_rosbag(path, topic="/unsorted")
    (sorted_back,) = tp.data.load_rosbag(path, topic="/unsorted", sort=True)
    np.testing.assert_array_equal(sorted_back.position[:, 0].numpy(), 0.1 * np.arange(5))  # the written numbers, reordered
    with pytest.raises(ValueError, match=r"message 3.*repeats message 2"):
        tp.data.load_rosbag(path, topic="/repeated")
    with pytest.raises(ValueError, match=r"'/mixed' holds poses in several frames \('camera', 'world'\)"):
        tp.data.load_rosbag(path, topic="/mixed")
    with pytest.raises(ValueError, match="no header stamp.*stamp='receive'"):
        tp.data.load_rosbag(path, topic="/bare_pose")
    (bare,) = tp.data.load_rosbag(path, topic="/bare_pose", stamp="receive")
    np.testing.assert_array_equal(_as_ns(bare.t), [0, 1, 2])  # integer ns
    with pytest.raises(ValueError, match="parent= and child= apply to a tf topic"):
        tp.data.load_rosbag(path, topic="/tool_pose", parent="world", child="tool")
    with pytest.raises(ValueError, match="joints= applies"):
        tp.data.load_rosbag(path, topic="/tool_pose", joints=["a"])
    with pytest.raises(ValueError, match="stamp must be"):
        tp.data.load_rosbag(path, topic="/tool_pose", stamp="bag")
    with pytest.raises(TypeError, match="topic"):
        tp.data.load_rosbag(path, topic=3)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        tp.data.load_rosbag(tmp_path / "missing.bag", topic="/tool_pose")
    (tmp_path / "notes.txt").write_text("not a bag")
    with pytest.raises(ValueError, match="neither a ROS 1 .bag file nor a ROS 2 bag folder"):
        tp.data.load_rosbag(tmp_path / "notes.txt", topic="/tool_pose")
    (tmp_path / "fake.bag").write_bytes(b"#ROSBAG V1.2\n")
    with pytest.raises(ValueError, match="not a readable ROS bag"):
        tp.data.load_rosbag(tmp_path / "fake.bag", topic="/tool_pose")


def test_tf_chain_errors(bag_types, bag_writer):
    identity = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]
    moving = [
        (EPOCH_NS + k, bag_types.tf([bag_types.transform(EPOCH_NS + k, "base", "wrist", identity)])) for k in range(3)
    ]
    static = bag_types.tf([bag_types.transform(0, "wrist", "tool", identity), bag_types.transform(0, "map", "world", identity)])
    two_parents = bag_types.tf([bag_types.transform(0, "world", "wrist", identity)])
    path = bag_writer(
        bag_types,
        {
            "/tf": ("tf2_msgs/msg/TFMessage", moving),
            "/tf_static": ("tf2_msgs/msg/TFMessage", [(EPOCH_NS, static)]),
            "/tf_bad_static": ("tf2_msgs/msg/TFMessage", [(EPOCH_NS, two_parents)]),
        },
    )
    (ok,) = tp.data.load_rosbag(path, topic="/tf", parent="base", child="tool")
    assert ok.n_samples == 3
    with pytest.raises(ValueError, match=r"child frame 'gripper' is not in the tf data; its frames are: base, map, tool, world, wrist"):
        tp.data.load_rosbag(path, topic="/tf", parent="base", child="gripper")
    with pytest.raises(ValueError, match=r"'world' and 'tool' are not connected.*roots are 'map' and 'base'.*static transform missing"):
        tp.data.load_rosbag(path, topic="/tf", parent="world", child="tool")
    with pytest.raises(ValueError, match="every transform between 'map' and 'world' is static"):
        tp.data.load_rosbag(path, topic="/tf", parent="map", child="world")
    with pytest.raises(ValueError, match="pass parent= and child="):
        tp.data.load_rosbag(path, topic="/tf")
    with pytest.raises(ValueError, match="frame 'wrist' has two parents"):
        tp.data.load_rosbag(path, topic="/tf", parent="base", child="tool", static_topic="/tf_bad_static")
    # without the static transforms the tool frame is not there at all
    with pytest.raises(ValueError, match="child frame 'tool' is not in the tf data"):
        tp.data.load_rosbag(path, topic="/tf", parent="base", child="tool", static_topic="/none")


def test_tf_other_frames_do_not_disturb_the_chain(make_bag_types, bag_writer):
    """A frame outside the chain republished with repeated stamps is not this chain's concern."""
    types = make_bag_types("ros1")
    identity = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]
    messages = []
    for k in range(4):
        arm = types.transform(EPOCH_NS + k * 10**7, "base", "tool", [0.1 * k, 0, 0, 0, 0, 0, 1])
        fixed = types.transform(EPOCH_NS, "base", "camera", identity)  # the same stamp every time
        messages.append((EPOCH_NS + k * 10**7, types.tf([arm, fixed])))
    path = bag_writer(types, {"/tf": ("tf2_msgs/msg/TFMessage", messages)})
    (back,) = tp.data.load_rosbag(path, topic="/tf", parent="base", child="tool")
    np.testing.assert_array_equal(back.position[:, 0].numpy(), 0.1 * np.arange(4))  # one identity-rotation transform: x 1, + 0, exact
    with pytest.raises(ValueError, match=r"transform base -> camera must be strictly increasing.*repeats"):
        tp.data.load_rosbag(path, topic="/tf", parent="base", child="camera")


def test_reading_works_under_a_meta_default_device(make_bag_types, bag_writer):
    """Loaders build their tensors from the file's numbers on the CPU, whatever the default device."""
    types = make_bag_types("mcap")
    identity = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]
    static = types.tf([types.transform(0, "world", "base", [0.5, 0, 0, 0, 0, 0, 1])])
    moving = [(EPOCH_NS + k, types.tf([types.transform(EPOCH_NS + k, "base", "tool", identity)])) for k in range(3)]
    path = bag_writer(types, {"/tf": ("tf2_msgs/msg/TFMessage", moving), "/tf_static": ("tf2_msgs/msg/TFMessage", [(EPOCH_NS, static)])})
    torch.set_default_device("meta")
    try:
        (back,) = tp.data.load_rosbag(path, topic="/tf", parent="world", child="tool")
        (up,) = tp.data.load_rosbag(path, topic="/tf", parent="tool", child="base")
    finally:
        torch.set_default_device("cpu")
    assert back.position.device.type == "cpu"
    np.testing.assert_array_equal(back.position.numpy(), np.tile([0.5, 0.0, 0.0], (3, 1)))  # identity rotations: x 1, + 0, exact
    np.testing.assert_array_equal(up.position.numpy(), np.zeros((3, 3)))  # the same: exact
