"""Joint-space primitives on the iiwa: the real joint demonstrations learned, adapted to joint
via-points and to Cartesian via-poses; forward kinematics meets them, the joint limits hold along
the whole trajectory (not by clamping), batch = loop, and bad input is named."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

import torchpwlfd as tp
from torchpwlfd.orientation import geodesic_distance, quaternion_exp, quaternion_multiply

pytestmark = pytest.mark.usefixtures("one_torch_thread")

EPS = torch.finfo(torch.float64).eps
VIA_T = 8.0  # s: the tool is in the middle of the workspace there
NEAR_LIMIT_T = 19.7  # s: the shoulder (joint 1) is 0.5 rad from its lower limit there
DENSE = 20001  # check grid: 1 ms spacing over the 21.5 s demonstration, 32x finer than the kernel needs


def load_joint_csv(path: Path, rate_hz: float) -> tp.Demonstration:
    """A joint CSV without a time column (header joint_0,...) as a Demonstration at ``rate_hz``."""
    y = np.loadtxt(path, delimiter=",", skiprows=1)
    return tp.Demonstration(torch.arange(len(y), dtype=torch.float64) / rate_hz, torch.from_numpy(y))


@pytest.fixture(scope="module")
def iiwa():
    pytest.importorskip("pybullet_data")
    return tp.robots.IIWA()


@pytest.fixture(scope="module")
def demos(shared_data):
    return [load_joint_csv(shared_data / "joint" / "iiwa" / f"joint_gaussian_{i}.csv", 100.0) for i in (1, 2, 3)]


@pytest.fixture(scope="module")
def model(iiwa, demos):
    return tp.JointMovementPrimitive(iiwa).fit(demos)


@pytest.fixture(scope="module")
def dense(model):
    return torch.linspace(*model.time_range, DENSE, dtype=torch.float64)


def moved_pose(model, t_v, shift, angle):
    """The learned mean's tool pose at ``t_v (M,)``, moved by ``shift`` m and turned by ``angle`` rad about y."""
    position, quaternion = model.predict_pose(t_v)
    turn = quaternion_exp(torch.tensor([0.0, angle, 0.0], dtype=torch.float64)).expand_as(quaternion)
    return position + torch.tensor(shift, dtype=torch.float64), quaternion_multiply(turn, quaternion)


def assert_inside_limits(iiwa, q):
    # strictly inside: the adaptation keeps the limits by construction, nothing rounds onto them
    assert bool(((q >= iiwa.joint_lower) & (q <= iiwa.joint_upper)).all())


def test_learned_mean_follows_the_demonstrations_and_the_data_is_inside_the_limits(model, demos, iiwa, dense):
    mean, var = model.predict(dense)
    assert mean.shape == (DENSE, 7) and var.shape == (DENSE, 7)
    assert_inside_limits(iiwa, mean)
    # three repetitions of one task: the mean lies within the demonstrations' spread (0.2 rad
    # covers their largest disagreement after alignment) at the start
    start = torch.stack([d.y[0] for d in demos])
    assert float((mean[0] - start.mean(0)).abs().max()) < 0.2


def test_joint_via_point_is_met_and_the_rest_stays_smooth(model, iiwa, dense):
    t_v = torch.tensor([VIA_T], dtype=torch.float64)
    q_v = model.predict(t_v)[0] + torch.tensor([0.2, -0.1, 0.15, 0.1, -0.2, 0.1, 0.3], dtype=torch.float64)
    adapted = model.adapt(tp.ViaPoints(t=t_v, y=q_v))
    q = adapted(dense)
    assert q.shape == (DENSE, 7)
    # met to cond x eps x scale (joints ~2 rad), c = 64; validated in float32 by
    # test_joint_via_point_bound_holds_in_float32 (both at 0.8 % of the bound)
    cond = float(adapted.adapted.condition_number().max())
    assert float((adapted(t_v) - q_v).abs().max()) <= 64 * cond * EPS * 2
    assert_inside_limits(iiwa, q)
    assert int(adapted.n_limit_points) == 0
    # the very update of the wrapped GP: no limit observation was needed
    assert torch.equal(q, model.gp.adapt(tp.ViaPoints(t=t_v, y=q_v))(dense))  # the same gp.adapt on the same via-points and grid


def test_cartesian_via_pose_is_met_by_forward_kinematics(model, iiwa, dense):
    t_v = torch.tensor([VIA_T, 13.0], dtype=torch.float64)
    p_v, q_v = moved_pose(model, t_v, (-0.05, 0.04, -0.03), math.radians(20))
    adapted = model.adapt(tp.PoseViaPoints(t=t_v, position=p_v, quaternion=q_v))
    position, quaternion = adapted.pose(t_v)
    assert float((position - p_v).norm(dim=-1).max()) <= 1e-6  # the contract, in metres
    assert float(geodesic_distance(quaternion, q_v).max()) <= 1e-5  # the contract, in radians
    q = adapted(dense)
    assert_inside_limits(iiwa, q)
    # seeded from the learned mean: the IK solution is on the demonstrated branch, near the mean
    # (a moved and turned hand shifts the joints by tenths of a radian, a flip by ~pi)
    assert float((adapted.via_joints - model.predict(t_v)[0]).abs().max()) < 1.5


def test_position_only_via_pose_keeps_the_learned_tool_orientation(model):
    t_v = torch.tensor([VIA_T], dtype=torch.float64)
    p_v, _ = moved_pose(model, t_v, (0.04, -0.03, 0.02), 0.0)
    free = torch.full((1, 4), math.nan, dtype=torch.float64)
    for quaternion in (None, free):
        adapted = model.adapt(tp.PoseViaPoints(t=t_v, position=p_v, quaternion=quaternion))
        position, reached = adapted.pose(t_v)
        assert float((position - p_v).norm()) <= 1e-6
        assert float(geodesic_distance(reached, model.predict_pose(t_v)[1]).max()) <= 1e-5


def near_limit_vias(model, iiwa):
    """The shoulder pushed to 10 mrad above its lower limit: the plain update overshoots the limit."""
    t_v = torch.tensor([NEAR_LIMIT_T], dtype=torch.float64)
    q_v = model.predict(t_v)[0].clone()
    q_v[0, 1] = float(iiwa.joint_lower[1]) + 0.01
    return tp.ViaPoints(t=t_v, y=q_v)


def test_limits_are_kept_by_constraint_not_by_clamping(model, iiwa, dense):
    vias = near_limit_vias(model, iiwa)
    t_v, q_v = vias.t, vias.y
    plain = model.gp.adapt(vias)(dense)
    assert float(plain[:, 1].min()) < float(iiwa.joint_lower[1])  # the case this test is about
    adapted = model.adapt(vias)
    q = adapted(dense)
    assert int(adapted.n_limit_points) >= 1
    assert_inside_limits(iiwa, q)
    cond = float(adapted.adapted.condition_number().max())
    assert float((adapted(t_v) - q_v).abs().max()) <= 64 * cond * EPS * 2
    # smooth, not clamped: the second difference scales as h^2 (a kink would scale as h), so the
    # acceleration estimated at spacings h and 2h agrees to O(h^2 q'''') (< 5 % here)
    h = float(dense[1] - dense[0])
    acc_h = (q[2:] - 2 * q[1:-1] + q[:-2]).abs().amax(0) / h**2
    coarse = q[::2]
    acc_2h = (coarse[2:] - 2 * coarse[1:-1] + coarse[:-2]).abs().amax(0) / (2 * h) ** 2
    assert torch.allclose(acc_h, acc_2h, rtol=0.05)
    # the limit observations constrain the shoulder alone: the other joints are the plain update's
    others = [0, 2, 3, 4, 5, 6]
    assert float((q[:, others] - plain[:, others]).abs().max()) <= 64 * cond * EPS * 3


def test_unkeepable_limits_raise(model, iiwa):
    with pytest.raises(ValueError, match="limits of joint 1"):
        model.adapt(near_limit_vias(model, iiwa), max_limit_iterations=0)


@pytest.mark.parametrize("batch", [(), (3,), (2, 2)])
def test_batch_equals_loop(model, iiwa, batch):
    t_v = torch.tensor([VIA_T, NEAR_LIMIT_T], dtype=torch.float64)
    n = math.prod(batch)
    generator = torch.Generator().manual_seed(3)
    base = model.predict(t_v)[0]
    y = base + 0.15 * (torch.rand(n, 2, 7, generator=generator, dtype=torch.float64) - 0.5)
    y[0, 1, 1] = float(iiwa.joint_lower[1]) + 0.01  # the first set needs limit observations, the others not
    y = y.reshape(*batch, 2, 7)
    grid = torch.linspace(*model.time_range, 2001, dtype=torch.float64)
    adapted = model.adapt(tp.ViaPoints(t=t_v, y=y))
    q = adapted(grid)
    assert q.shape == (*batch, 2001, 7)
    assert tuple(adapted.n_limit_points.shape) == batch
    assert int(adapted.n_limit_points.reshape(n)[0]) > 0  # the batch mixes constrained and free sets
    cond = float(adapted.adapted.condition_number().max())
    flat_q, flat_y = q.reshape(n, 2001, 7), y.reshape(n, 2, 7)
    for b in range(n):
        single = model.adapt(tp.ViaPoints(t=t_v, y=flat_y[b]))
        # the same update, solved with padded (inactive) rows in the batch: cond x eps x scale (the
        # formula whose float32 validation is test_joint_via_point_bound_holds_in_float32)
        bound = 64 * max(cond, float(single.adapted.condition_number().max())) * EPS * 3
        assert float((flat_q[b] - single(grid)).abs().max()) <= bound
        assert int(single.n_limit_points) == int(adapted.n_limit_points.reshape(n)[b])


def test_batched_via_poses_equal_the_loop(model):
    t_v = torch.tensor([VIA_T], dtype=torch.float64)
    shifts = [(-0.05, 0.0, 0.0), (0.0, 0.06, -0.02), (0.03, -0.03, 0.05)]
    poses = [moved_pose(model, t_v, s, math.radians(15 + 5 * i)) for i, s in enumerate(shifts)]
    p_v = torch.stack([p for p, _ in poses])
    q_v = torch.stack([q for _, q in poses])
    grid = torch.linspace(*model.time_range, 501, dtype=torch.float64)
    batched = model.adapt(tp.PoseViaPoints(t=t_v, position=p_v, quaternion=q_v))
    assert batched(grid).shape == (3, 501, 7)
    for b in range(3):
        single = model.adapt(tp.PoseViaPoints(t=t_v, position=p_v[b], quaternion=q_v[b]))
        # independent IK problems (the solver's answer does not depend on its batch) and the same
        # update: joints agree to the IK's convergence (1e-7 m / 1e-6 rad => ~1e-6 rad in joints)
        assert float((batched(grid)[b] - single(grid)).abs().max()) <= 1e-5


def test_bad_input_is_named(model, iiwa, demos):
    t_v = torch.tensor([VIA_T], dtype=torch.float64)
    with pytest.raises(ValueError, match="J = 7"):
        model.adapt(tp.ViaPoints(t=t_v, y=torch.zeros(1, 6, dtype=torch.float64)))
    with pytest.raises(ValueError, match="J = 7"):
        tp.JointMovementPrimitive(iiwa).fit([tp.Demonstration(demos[0].t, demos[0].y[:, :6])])
    with pytest.raises(ValueError, match="outside the demonstrated"):
        model.adapt(tp.ViaPoints(t=torch.tensor([30.0], dtype=torch.float64), y=model.predict(t_v)[0]))
    p_v, q_v = model.predict_pose(t_v)
    with pytest.raises(ValueError, match="outside the demonstrated"):
        model.adapt(tp.PoseViaPoints(t=torch.tensor([-1.0], dtype=torch.float64), position=p_v, quaternion=q_v))
    with pytest.raises(ValueError, match="via-pose 0 .*out of reach"):
        model.adapt(tp.PoseViaPoints(t=t_v, position=p_v + torch.tensor([2.0, 0.0, 0.0], dtype=torch.float64),
                                     quaternion=q_v))
    outside = model.predict(t_v)[0].clone()
    outside[0, 1] = 2.5  # beyond the 2.09 rad limit of joint 1
    with pytest.raises(ValueError, match="joint 1 .*outside the joint limits"):
        model.adapt(tp.ViaPoints(t=t_v, y=outside))
    with pytest.raises(ValueError, match="position must be given in full"):
        model.adapt(tp.PoseViaPoints(t=t_v, position=torch.tensor([[0.5, math.nan, 0.5]], dtype=torch.float64),
                                     quaternion=q_v))
    with pytest.raises(ValueError, match="direction"):
        model.adapt(tp.PoseViaPoints(t=t_v, position=p_v, quaternion=q_v,
                                     direction=torch.tensor([[1.0, 0.0, 0.0]], dtype=torch.float64)))
    with pytest.raises(ValueError, match="limit_margin"):
        model.adapt(tp.ViaPoints(t=t_v, y=model.predict(t_v)[0]), limit_margin=-1.0)
    with pytest.raises(ValueError, match="not fitted"):
        tp.JointMovementPrimitive(iiwa).adapt(tp.ViaPoints(t=t_v, y=torch.zeros(1, 7, dtype=torch.float64)))
    with pytest.raises(TypeError, match="arm"):
        tp.JointMovementPrimitive(object())
    with pytest.raises(TypeError, match="ViaPoints"):
        model.adapt({"t": t_v})
    wild = demos[0].y.clone()
    wild[10, 5] = 3.0  # beyond joint 5's 2.09 rad limit
    with pytest.raises(ValueError, match=r"demos\[0\]\.y\[10\] joint 5"):
        tp.JointMovementPrimitive(iiwa).fit([tp.Demonstration(demos[0].t, wild)])


def test_inference_under_the_meta_default_device(model):
    t_v = torch.tensor([VIA_T], dtype=torch.float64)
    q_v = model.predict(t_v)[0] + 0.05
    grid = torch.linspace(*model.time_range, 101, dtype=torch.float64)
    expected = model.adapt(tp.ViaPoints(t=t_v, y=q_v))(grid)
    torch.set_default_device("meta")
    try:
        q = model.adapt(tp.ViaPoints(t=t_v, y=q_v))(grid)
    finally:
        torch.set_default_device("cpu")
    assert q.device.type == "cpu"
    assert torch.equal(q, expected)  # the same operations on the same CPU inputs


def test_joint_via_point_bound_holds_in_float32(iiwa, demos):
    """The float32 validation of the via-point bound above: the same model, fitted and adapted in
    float32, meets its via-point within the same formula at eps32 (measured: 0.8 % of it, as in
    float64)."""
    dtype = torch.float32
    model = tp.JointMovementPrimitive(iiwa, dtype=dtype).fit([d.to(dtype) for d in demos])
    t_v = torch.tensor([VIA_T], dtype=dtype)
    q_v = model.predict(t_v)[0] + torch.tensor([0.2, -0.1, 0.15, 0.1, -0.2, 0.1, 0.3], dtype=dtype)
    adapted = model.adapt(tp.ViaPoints(t=t_v, y=q_v))
    cond = float(adapted.adapted.condition_number().max())
    assert float((adapted(t_v) - q_v).abs().max()) <= 64 * cond * torch.finfo(dtype).eps * 2
