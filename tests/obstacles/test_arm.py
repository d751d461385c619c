"""Whole-arm obstacle avoidance for joint-space primitives (torchpwlfd.obstacles.arm,
torchpwlfd.obstacles.link_geometry): capsule fit covers the shapes, the arm's signed distance
against a closed form and finite differences, and the adaptation on the iiwa (real joint
demonstrations) and the Panda (a synthetic joint demonstration): via-points exact, clearance on a
dense grid by the true kinematics, limits, smoothness, batch = loop, infeasible scenes flagged,
PyBullet replays without collision."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch

import torchpwlfd as tp
from torchpwlfd.obstacles import Box, LinkGeometry, ObstacleAvoidanceError, Sphere, arm_signed_distances
from torchpwlfd.obstacles.link_geometry import fit_capsule, read_mesh_vertices

pytestmark = pytest.mark.usefixtures("one_torch_thread")

EPS = torch.finfo(torch.float64).eps
CLEARANCE = 0.02  # m
DENSE = 5001  # check grid, 5x the solver's 1000 points


def _segment_distance(p: torch.Tensor, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Distance of points ``p (..., 3)`` to segments ``a-b``: the clamped projection, written out."""
    ab = b - a
    s = (((p - a) * ab).sum(-1) / (ab * ab).sum(-1)).clamp(0, 1)
    return (p - (a + s.unsqueeze(-1) * ab)).norm(dim=-1)


# --------------------------------------------------------------------------- geometry
def test_fitted_capsule_covers_every_vertex_and_is_tight():
    g = torch.Generator().manual_seed(3)
    # an elongated cloud: the capsule follows its long axis
    vertices = torch.randn(500, 3, generator=g, dtype=torch.float64) * torch.tensor([0.2, 0.03, 0.02], dtype=torch.float64)
    a, b, r = fit_capsule(vertices)
    d = _segment_distance(vertices, a, b)
    assert float(d.max()) <= float(r)  # covered (the radius carries a 1e-7 m slack)
    assert float(r - d.max()) < 1e-6  # and touched: the widest vertex sets the radius
    assert abs(float((b - a).norm())) > 0.5 * float(vertices[:, 0].max() - vertices[:, 0].min())


def test_urdf_primitives_and_meshes(tmp_path):
    urdf = tmp_path / "toy.urdf"
    urdf.write_text("""<?xml version="1.0"?><robot name="toy">
      <link name="base"><collision><origin xyz="0 0 0.5" rpy="0 0 0"/><geometry><sphere radius="0.1"/></geometry></collision></link>
      <link name="arm"><collision><origin xyz="0.1 0 0" rpy="0 1.5707963267948966 0"/><geometry><cylinder radius="0.05" length="0.4"/></geometry></collision>
        <collision><geometry><box size="0.2 0.1 0.1"/></geometry></collision></link>
      <joint name="j" type="revolute"><parent link="base"/><child link="arm"/><axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
    </robot>""")
    geom = LinkGeometry.from_urdf(urdf)
    assert geom.links == ("base", "arm", "arm")
    # the sphere exactly; the cylinder as its own axis (rotated onto x), length and radius
    assert torch.allclose(geom.a[0], torch.tensor([0.0, 0.0, 0.5], dtype=torch.float64)) and float(geom.radius[0]) == 0.1  # "0.1" parsed: exact
    # the cylinder's ends: 0.1 -+ 0.2 x sin(fl(pi / 2)) (cos(fl(pi / 2)) = 6e-17 enters the other
    # coordinates): one product and one sum of values <= 0.3 m, c x n x eps(dtype) x scale with
    # c = 4, n = 2, scale 0.3 m; validated in float32 (the same URDF read as float32). A cylinder
    # left along z or half its length is >= 0.1 m off.
    for dtype in (torch.float64, torch.float32):
        typed = LinkGeometry.from_urdf(urdf, dtype=dtype)
        ends = torch.stack([typed.a[1], typed.b[1]]).sort(0).values
        tol = 4 * 2 * torch.finfo(dtype).eps * 0.3
        assert torch.allclose(ends[:, 0], torch.tensor([-0.1, 0.3], dtype=dtype), atol=tol, rtol=0)
    corners = 0.5 * torch.tensor([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=torch.float64) \
        * torch.tensor([0.2, 0.1, 0.1], dtype=torch.float64)
    assert float(_segment_distance(corners, geom.a[2], geom.b[2]).max()) <= float(geom.radius[2])


def test_mesh_reader_reads_obj_and_binary_stl():
    pytest.importorskip("pybullet_data")
    from torchpwlfd.robots.iiwa import pybullet_data_path

    obj = read_mesh_vertices(pybullet_data_path("kuka_iiwa", "meshes", "link_3.obj"))
    stl = read_mesh_vertices(pybullet_data_path("kuka_iiwa", "meshes", "link_3.stl"))
    # the same link exported twice: the same bounding box to the files' float32 / 6-digit rounding
    assert torch.allclose(obj.amin(0), stl.amin(0), atol=1e-4) and torch.allclose(obj.amax(0), stl.amax(0), atol=1e-4)


# --------------------------------------------------------------------------- distances
@pytest.fixture(scope="module")
def iiwa():
    pytest.importorskip("pybullet_data")
    return tp.robots.IIWA()


def test_distance_matches_the_closed_form_for_a_sphere(iiwa):
    """One capsule on the flange (link 7, the tool frame of the default iiwa): the arm's distance to a
    sphere is the sphere centre's distance to the segment in the world, from forward_kinematics."""
    from torchpwlfd.orientation import quaternion_to_matrix

    a_local = torch.tensor([[0.0, 0.0, 0.0]], dtype=torch.float64)
    b_local = torch.tensor([[0.0, 0.0, 0.15]], dtype=torch.float64)
    geom = LinkGeometry(["lbr_iiwa_link_7"], a_local, b_local, torch.tensor([0.04], dtype=torch.float64))
    g = torch.Generator().manual_seed(0)
    lower, upper = iiwa.joint_lower, iiwa.joint_upper
    q = lower + (upper - lower) * torch.rand(64, 7, generator=g, dtype=torch.float64)
    centre = torch.tensor([0.3, -0.2, 0.6], dtype=torch.float64)
    phi, _ = arm_signed_distances(iiwa, q, Sphere(centre, 0.1), geom)
    p, quat = iiwa.forward_kinematics(q)
    rot = quaternion_to_matrix(quat)
    a, b = p + rot @ a_local[0], p + rot @ b_local[0]
    expected = _segment_distance(centre, a, b) - 0.1 - 0.04
    # golden section: the closest point to 5e-7 of the 0.15 m segment; at an interior minimum the
    # distance is off by its square, at a cap it is exact (the ends are evaluated too)
    assert torch.allclose(phi[0], expected, atol=1e-9, rtol=0)


@pytest.mark.parametrize("obstacle", [Sphere(torch.tensor([0.35, 0.1, 0.5], dtype=torch.float64), 0.08),
                                      Box(torch.tensor([0.05, 0.08, 0.1], dtype=torch.float64),
                                          torch.tensor([0.3, -0.25, 0.55], dtype=torch.float64),
                                          torch.tensor([0.0, 0.0, math.sin(0.3), math.cos(0.3)], dtype=torch.float64))])
def test_gradient_matches_finite_differences(iiwa, obstacle):
    """A capsule on link 4 (moved by joints 1-4 only): the gradient against central differences."""
    geom = LinkGeometry(["lbr_iiwa_link_4"], torch.tensor([[0.0, 0.1, 0.0]], dtype=torch.float64),
                        torch.tensor([[0.0, 0.0, 0.05]], dtype=torch.float64), torch.tensor([0.07], dtype=torch.float64))
    g = torch.Generator().manual_seed(1)
    q = (iiwa.joint_lower + (iiwa.joint_upper - iiwa.joint_lower) * torch.rand(16, 7, generator=g, dtype=torch.float64)) * 0.6
    phi, grad = arm_signed_distances(iiwa, q, obstacle, geom)
    h = 1e-5  # rad: truncation h^2 |phi'''| ~ 1e-10 m, rounding eps/h ~ 2e-11, golden-section ~ 1e-9 / h ~ 1e-4 x |grad|
    fd = torch.stack([(arm_signed_distances(iiwa, q + h * e, obstacle, geom)[0]
                       - arm_signed_distances(iiwa, q - h * e, obstacle, geom)[0]) / (2 * h)
                      for e in torch.eye(7, dtype=torch.float64)], -1)
    assert torch.allclose(grad, fd, atol=1e-5, rtol=0)
    assert bool((grad[..., 4:] == 0).all())  # the wrist joints do not move link 4


# --------------------------------------------------------------------------- adaptation
@pytest.fixture(scope="module")
def iiwa_model(iiwa, shared_data):
    from torchpwlfd.benchmarks.obstacles_arm import robot_model

    return robot_model("iiwa", quick=True)


@pytest.fixture(scope="module")
def panda_model():
    pytest.importorskip("pybullet_data")
    from torchpwlfd.benchmarks.obstacles_arm import robot_model

    return robot_model("panda")


def _scene(robot, built, seed):
    from torchpwlfd.benchmarks.obstacles_arm import make_arm_scene

    arm, model = built
    grid = torch.linspace(*model.time_range, 1000, dtype=torch.float64)
    scene = make_arm_scene(robot, arm, model, torch.Generator().manual_seed(seed), grid)
    assert scene is not None
    return scene


def _check_result(arm, model, vias, box, result):
    dense = torch.linspace(*model.time_range, DENSE, dtype=torch.float64)
    base = model.adapt(vias)
    assert float(arm_signed_distances(arm, base(dense), box)[0].min()) < 0  # the plain adaptation collides
    assert bool(result.report.solved)
    # via-points: the obstacle-free accuracy plus eps x the correction's term magnitude (it cancels there),
    # c = 64. The arm distances run in float64 whatever the dtype, so validated by perturbation
    # (measured, Panda seed 5): vias moved by 4 ulps use 0.6 % of the term (0.6 % unmoved)
    base_error = float((base(vias.t) - vias.y).abs().max())
    error = float((result(vias.t) - vias.y).abs().max())
    assert error <= base_error + 64 * EPS * (1.0 + float(result.report.term_magnitude))
    q = result(dense)
    phi, _ = arm_signed_distances(arm, q, box)
    assert float(phi.min()) >= CLEARANCE  # the true kinematics, 5x finer than the solver's grid
    assert bool(arm.within_limits(q).all())
    acc = result.derivative(dense, 2).norm(dim=-1).max()
    assert float(acc) <= 5.0 * float(base.derivative(dense, 2).norm(dim=-1).max())
    return q, dense


@pytest.mark.parametrize("robot", ["iiwa", "panda"])
def test_adapted_arm_keeps_the_clearance_and_meets_the_via_points(robot, request):
    built = request.getfixturevalue("iiwa_model" if robot == "iiwa" else "panda_model")
    arm, model = built
    vias, box, _ = _scene(robot, built, seed=5)
    result = model.adapt(vias, obstacles=[box], clearance=CLEARANCE)
    _check_result(arm, model, vias, box, result)
    assert result.report.kept_clear == "arm" and result.report.summary().endswith("; every link of the arm is kept clear")


@pytest.mark.parametrize("robot", ["iiwa", "panda"])
def test_solved_scene_replays_without_collision_in_pybullet(robot, request):
    pytest.importorskip("pybullet")
    from torchpwlfd.orientation import matrix_to_quaternion

    built = request.getfixturevalue("iiwa_model" if robot == "iiwa" else "panda_model")
    arm, model = built
    vias, box, _ = _scene(robot, built, seed=8)
    grid = torch.linspace(*model.time_range, 1000, dtype=torch.float64)
    spec = (box.half_extents.tolist(), box.position.tolist(), matrix_to_quaternion(box.rotation).tolist())
    plain = tp.sim.check_in_pybullet(arm, model.adapt(vias)(grid), times=grid, obstacles=[spec])
    assert plain.obstacle_collisions  # the scene is a real one in PyBullet too
    result = model.adapt(vias, obstacles=[box], clearance=CLEARANCE)
    report = tp.sim.check_in_pybullet(arm, result(grid), times=grid, obstacles=[spec])
    assert report.obstacle_collisions == []
    assert report.self_collisions == []


def test_batch_equals_loop(panda_model):
    arm, model = panda_model
    scenes = [_scene("panda", panda_model, seed) for seed in (11, 12)]
    vias = tp.ViaPoints(t=scenes[0][0].t, y=torch.stack([s[0].y for s in scenes]))
    boxes = Box(torch.stack([s[1].half_extents for s in scenes]), torch.stack([s[1].position for s in scenes]),
                torch.stack([_quaternion(s[1]) for s in scenes]))
    batched = model.adapt(vias, obstacles=[boxes], clearance=CLEARANCE)
    t = torch.linspace(*model.time_range, 300, dtype=torch.float64)
    loop = torch.stack([model.adapt(s[0], obstacles=[s[1]], clearance=CLEARANCE)(t) for s in scenes])
    assert batched.report.solved.shape == (2,)
    # the same per-set iteration in both (sets that are clear stop): equal up to the QP's rounding,
    # ~eps x cond of the constraint Gram matrices (<1e6) x the joints' scale (rad)
    assert torch.allclose(batched(t), loop, atol=1e-8, rtol=0)


def _quaternion(box):
    from torchpwlfd.orientation import matrix_to_quaternion

    return matrix_to_quaternion(box.rotation)


def test_out_of_budget_is_flagged_or_raised(panda_model):
    arm, model = panda_model
    vias, box, _ = _scene("panda", panda_model, seed=5)
    flagged = model.adapt(vias, obstacles=[box], clearance=CLEARANCE, max_iterations=0, on_failure="flag")
    assert not bool(flagged.report.solved) and float(flagged.report.penetration) > CLEARANCE
    assert float(flagged.report.min_clearance) < 0
    with pytest.raises(ObstacleAvoidanceError, match="no clear and smooth path"):
        model.adapt(vias, obstacles=[box], clearance=CLEARANCE, max_iterations=0)


def test_obstacle_at_a_via_point_raises_naming_it(panda_model):
    arm, model = panda_model
    vias, _, _ = _scene("panda", panda_model, seed=5)
    from torchpwlfd.obstacles.arm_distance import ArmKinematics, _default_geometry

    kin = ArmKinematics.of(arm, _default_geometry(arm), torch.float64, torch.device("cpu"))
    a, b, _, _ = kin.capsules(vias.y[:1])
    e = kin.links.index("panda_link5")
    inside = Sphere(0.5 * (a[0, e] + b[0, e]), 0.05)
    with pytest.raises(ValueError, match=r"via-point 0 .*panda_link5.* inside obstacles\[0\]"):
        model.adapt(vias, obstacles=[inside], clearance=CLEARANCE)


def test_bad_arguments_are_named(panda_model):
    arm, model = panda_model
    vias, box, _ = _scene("panda", panda_model, seed=5)
    with pytest.raises(ValueError, match="need obstacles="):
        model.adapt(vias, clearance=CLEARANCE)
    with pytest.raises(ValueError, match="clearance="):
        model.adapt(vias, obstacles=[box])
    with pytest.raises(ValueError, match="clearance must be"):
        model.adapt(vias, obstacles=[box], clearance=-1.0)
    with pytest.raises(ValueError, match="not links of"):
        model.adapt(vias, obstacles=[box], clearance=CLEARANCE,
                    link_geometry=LinkGeometry(["no_such_link"], torch.zeros(1, 3), torch.zeros(1, 3), torch.ones(1)))
    with pytest.raises(ValueError, match="obstacles\\[0\\] is 2-D"):
        model.adapt(vias, obstacles=[Sphere(torch.zeros(2, dtype=torch.float64), 0.1)], clearance=CLEARANCE)


def test_via_poses_are_met_by_forward_kinematics_with_obstacles(panda_model):
    """Via-poses (the tool poses of the scene's joint via-points): IK, then the whole-arm
    clearance; forward kinematics of the result meets them to the joint-space contract."""
    from torchpwlfd.orientation import geodesic_distance

    arm, model = panda_model
    vias, box, _ = _scene("panda", panda_model, seed=6)
    position, quaternion = arm.forward_kinematics(vias.y)
    pose_vias = tp.PoseViaPoints(t=vias.t, position=position, quaternion=quaternion)
    result = model.adapt(pose_vias, obstacles=[box], clearance=CLEARANCE, on_failure="flag")
    reached_p, reached_q = result.pose(vias.t)
    # 1e-6 m / 1e-5 rad: the joint-space primitive's via-pose contract (IK 10x tighter)
    assert float((reached_p - position).norm(dim=-1).max()) <= 1e-6
    assert float(geodesic_distance(reached_q, quaternion).max()) <= 1e-5
    assert bool(result.report.solved)
    dense = torch.linspace(*model.time_range, DENSE, dtype=torch.float64)
    assert float(arm_signed_distances(arm, result(dense), box)[0].min()) >= CLEARANCE


def test_inference_under_the_meta_default_device(panda_model):
    arm, model = panda_model
    vias, box, _ = _scene("panda", panda_model, seed=5)
    expected = model.adapt(vias, obstacles=[box], clearance=CLEARANCE)
    t = torch.linspace(*model.time_range, 50, dtype=torch.float64)
    torch.set_default_device("meta")
    try:
        result = model.adapt(vias, obstacles=[box], clearance=CLEARANCE)
        q = result(t)
    finally:
        torch.set_default_device(None)
    assert q.device.type == "cpu"
    # the same operations on the same device: bit for bit, like every meta-device check
    assert torch.equal(q, expected(t))  # the same operations on the same CPU inputs: bit for bit


def test_benchmark_section_measures_and_formats(panda_model):
    from torchpwlfd.benchmarks.obstacles_arm import bench_robot, format_arm_obstacles

    result = bench_robot("panda", 2, seed=4, replay=False)
    assert result["scenes"] == 2 and result["plain_collision_percent"] == 100.0  # 100 x k / k: exact
    assert result["solved_percent"] == 100.0 and result["median_s"] > 0  # 100 x k / k: exact
    lines = format_arm_obstacles({"clearance_m": 0.02, "iiwa": None, "panda": result})
    assert "iiwa  skipped" in lines[1] and "ours solved 100 %" in lines[2]
    assert 0 <= result["naive_solved_percent"] <= 100 and "naive loop solved" in lines[2]


def test_the_naive_arm_loop_says_what_it_reached(panda_model):
    """The reference loop's verdict is its path's: solved exactly when every capsule keeps the
    clearance on the grid; the original via-points stay met."""
    from torchpwlfd.benchmarks.obstacles_arm import CLEARANCE, make_arm_scene, naive_arm_loop

    arm, model = panda_model
    grid = torch.linspace(*model.time_range, 400, dtype=torch.float64)
    g = torch.Generator().manual_seed(4)
    for kind in ("box", "sphere"):
        vias, obstacle, _ = make_arm_scene("panda", arm, model, g, grid, kind=kind)
        q, solved, used = naive_arm_loop(model, vias, obstacle, CLEARANCE, grid)
        phi, _ = arm_signed_distances(arm, q, obstacle)
        assert solved == bool(phi.min() >= CLEARANCE) and 0 <= used <= 40
        at_vias = torch.stack([q[int(torch.argmin((grid - t).abs()))] for t in vias.t])
        # the grid holds the via times (both ends of the range); each push is one more via
        # observation, and pushes close in time make the Gram matrix ill-conditioned (the core
        # warns): ~1e-7 rad after nine of them here, where ours stays at rounding
        assert torch.allclose(at_vias, vias.y, atol=1e-6, rtol=0)


def test_sphere_scene_is_avoided_and_replays_without_collision(panda_model):
    """A sphere against a middle link: the plain adaptation collides, ours keeps every capsule clear,
    and its replay in PyBullet with the sphere loaded (the obstacle object itself) touches nothing."""
    pytest.importorskip("pybullet")
    from torchpwlfd.benchmarks.obstacles_arm import _pybullet_collisions, make_arm_scene
    from torchpwlfd.obstacles import Sphere

    arm, model = panda_model
    grid = torch.linspace(*model.time_range, 1000, dtype=torch.float64)
    vias, sphere, _ = make_arm_scene("panda", arm, model, torch.Generator().manual_seed(3), grid, kind="sphere")
    assert isinstance(sphere, Sphere) and 0.03 <= float(sphere.radius) <= 0.05
    result = model.adapt(vias, obstacles=[sphere], clearance=CLEARANCE)
    q, _ = _check_result(arm, model, vias, sphere, result)
    assert _pybullet_collisions(arm, model.adapt(vias)(grid), grid, sphere) > 0  # Bullet sees the plain path hit it
    assert _pybullet_collisions(arm, result(grid), grid, sphere) == 0
    with pytest.raises(ValueError, match="kind"):
        make_arm_scene("panda", arm, model, torch.Generator().manual_seed(3), grid, kind="cylinder")


def test_given_link_geometry_is_the_one_kept_clear(panda_model):
    """A user's geometry (the fitted capsules 1 cm fatter) is what the result keeps clear of."""
    from torchpwlfd.obstacles.arm_distance import _default_geometry

    arm, model = panda_model
    vias, box, _ = _scene("panda", panda_model, seed=7)
    fatter = _default_geometry(arm).inflated(0.01)
    result = model.adapt(vias, obstacles=[box], clearance=CLEARANCE, link_geometry=fatter)
    assert result.link_geometry is fatter and bool(result.report.solved)
    q = result(torch.linspace(*model.time_range, DENSE, dtype=torch.float64))
    assert float(arm_signed_distances(arm, q, box, fatter)[0].min()) >= CLEARANCE
    # the fitted capsules are then 1 cm farther still (a radius is a distance offset: the same closest
    # points, the values 0.01 apart up to the rounding of metre-scale sums, 64 eps m; validated by
    # perturbation, float64-only path: q moved by 4 ulps, measured 0.02 eps below 0.01)
    assert float(arm_signed_distances(arm, q, box)[0].min()) >= CLEARANCE + 0.01 - 64 * EPS


# --------------------------------------------------------------------------- fast kinematics, coarse iterations
def _arm_of(preset: str):
    pytest.importorskip("pybullet_data")
    if preset == "iiwa":
        return tp.robots.IIWA()
    if preset == "panda":
        return tp.robots.panda()
    urdf = Path(__file__).resolve().parents[2].parent / "shared" / "robots" / "adam" / "robotDummy.urdf"
    if not urdf.is_file():
        pytest.skip(f"ADAM URDF not found at {urdf}")
    return tp.robots.adam(arm=preset.split("-")[1], urdf_path=urdf)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("preset", ["iiwa", "panda", "adam-right", "adam-left"])
def test_capsules_match_a_float64_evaluation_of_the_urdf(preset, dtype):
    """:meth:`ArmKinematics.capsules` (the arm's joint frames and one fixed transform per capsule)
    against the URDF's text evaluated in float64 (``tests/urdf_oracle.py``), every link's pose
    composed from the root, the joints outside the arm held, at random postures. float32: the same
    comparison inside the same formula at float32's eps (where the float64 bound was validated)."""
    assert_capsules_match_the_oracle(_arm_of(preset), dtype, n=8)


def assert_capsules_match_the_oracle(arm, dtype: torch.dtype, n: int, geometry: LinkGeometry | None = None) -> None:
    from scipy.spatial.transform import Rotation
    from urdf_oracle import oracle_capsules

    from torchpwlfd.obstacles.arm_distance import ArmKinematics, _default_geometry

    geometry = _default_geometry(arm) if geometry is None else geometry
    kin = ArmKinematics.of(arm, geometry, dtype, torch.device("cpu"))
    lower, upper = arm.sample_range()
    q = lower + (upper - lower) * torch.rand(n, arm.n_joints, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    got = kin.capsules(q.to(dtype))
    *expected, depth = oracle_capsules(arm.urdf_path, arm.base_link, arm.end_link, geometry.links, geometry.a.numpy(),
                                       geometry.b.numpy(), q.numpy(), Rotation.from_quat(arm.base_quaternion.numpy()).as_matrix(),
                                       arm.base_position.numpy())
    scale = 1.0 + max(float(abs(x).max()) for x in expected)  # m: the largest coordinate, a bound on any lever
    # each of the <= depth origins and motions from the root adds a few eps of relative error to the
    # rotation and eps x lever to the position, in both evaluations: c n eps scale, c = 16
    # (float64: 3.3e-16 m measured; pytorch-kinematics' float32 origins gave up to 4.4e-8 m on ADAM)
    tolerance = 16 * depth * torch.finfo(dtype).eps * scale
    for name, x, want in zip("abwo", got, expected):
        error = float((x.double() - torch.from_numpy(want)).abs().max())
        assert error <= tolerance, (name, error, tolerance)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["f64", "f32"])
def test_joint_frames_end_in_the_forward_kinematics(iiwa, dtype):
    """The last joint frame of :meth:`SerialKinematics.joint_frames` times the chain's fixed end
    transform is the end frame of its ``__call__`` (the other frames: the capsule test above)."""
    kin = iiwa.kinematics(dtype)
    q = (torch.rand(16, 7, generator=torch.Generator().manual_seed(4), dtype=torch.float64) * 4 - 2).to(dtype)
    rot, pos = kin.joint_frames(q)
    R, p, _ = kin(q, with_jacobian=False)
    assert rot.shape == (16, 7, 3, 3) and pos.shape == (16, 7, 3)
    # one extra product of unit-scale matrices: a few eps, c x n x eps(dtype) = 16 eps (n = 3
    # terms, c ~ 5, scale 1, cond 1); validated in float32 (f32)
    e = torch.finfo(dtype).eps
    assert torch.allclose(rot[:, -1] @ kin.end_rotation, R, atol=16 * e, rtol=0)
    assert torch.allclose(pos[:, -1] + (rot[:, -1] @ kin.end_translation.unsqueeze(-1)).squeeze(-1), p, atol=16 * e, rtol=0)


def test_bracket_search_finds_the_minimiser_of_convex_functions():
    """The search behind the box distances against the closed-form minimiser of ``2|s - c| + (s - c)^2``
    clamped to [0, 1] (kinked, like a box's distance along a segment), and of a function flat at its minimum."""
    from torchpwlfd.obstacles.arm_distance import _bracket_search

    c = torch.rand(3, 40, generator=torch.Generator().manual_seed(5), dtype=torch.float64) * 1.6 - 0.3
    s = _bracket_search(lambda x: 2 * (x - c.unsqueeze(-1)).abs() + (x - c.unsqueeze(-1)) ** 2, torch.zeros_like(c))
    # the bracket after 7 rounds is (2/16)^7 ~ 4.8e-7 wide; the midpoint is within half of it
    assert float((s - c.clamp(0, 1)).abs().max()) <= 0.5 * (2 / 16) ** 7 + 16 * EPS
    flat = _bracket_search(lambda x: (x - 0.6).clamp_min(0) + (0.3 - x).clamp_min(0), torch.zeros_like(c))
    assert bool(((flat >= 0.3 - 1e-6) & (flat <= 0.6 + 1e-6)).all())  # anywhere on the flat bottom [0.3, 0.6]


@pytest.mark.parametrize("coarse", [12, 200])
def test_coarse_iterations_are_judged_on_the_check_grid(panda_model, monkeypatch, coarse):
    """Iterating on a sub-grid never loosens the guarantee: the result keeps the clearance on the
    check grid by the true kinematics, its report is that grid's, and a sub-grid far too coarse
    (12 points: the dips between them are missed) is caught and solved again on the check grid."""
    import torchpwlfd.obstacles.arm as arm_module
    from torchpwlfd.obstacles.solver import _ClearanceSolver

    monkeypatch.setattr(arm_module, "COARSE_POINTS", coarse)
    dense_solves = []
    original = _ClearanceSolver.solve

    def solve(self, *args, **kwargs):
        if self.check_index is None:  # the check grid's own solver
            dense_solves.append(True)
        return original(self, *args, **kwargs)

    monkeypatch.setattr(_ClearanceSolver, "solve", solve)
    arm, model = panda_model
    vias, box, _ = _scene("panda", panda_model, seed=5)
    grid = torch.linspace(*model.time_range, 1000, dtype=torch.float64)
    result = model.adapt(vias, obstacles=[box], clearance=CLEARANCE, t=grid, on_failure="flag")
    assert bool(result.report.solved)
    phi, _ = arm_signed_distances(arm, result(grid), box)
    # the report's minimum is the check grid's, by the same kinematics (summed in another order: 64 eps m;
    # validated by perturbation, float64-only path: the path moved by 4 ulps, measured 0.19 eps)
    assert abs(float(phi.min()) - float(result.report.min_clearance)) <= 64 * EPS
    assert float(phi.min()) >= CLEARANCE
    # 12 points: the sub-grid answer is not clear between its points and is solved again on the
    # check grid; 200 points: the sub-grid answer passes the check grid's test, no check-grid solve
    assert bool(dense_solves) == (coarse == 12)
    _check_result(arm, model, vias, box, result)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["f64", "f32"])
def test_far_capsules_get_a_lower_bound_and_near_ones_the_exact_distance(dtype):
    """:func:`_near_segments`: below the cutoff the exact segment distance, beyond it a value never
    above the exact one, for random segments: a box's bounding-sphere bound (slack at most the
    sphere's radius less the box's smallest half extent) and a capsule obstacle's 1-Lipschitz
    bound between samples (slack at most L / 8)."""
    from torchpwlfd.obstacles import Capsule
    from torchpwlfd.obstacles.arm_distance import _closest_on_segments, _near_segments

    g = torch.Generator().manual_seed(6)
    half = torch.tensor([[0.03, 0.02, 0.1]], dtype=torch.float64)
    box = Box(half, torch.tensor([[0.4, 0.0, 0.5]], dtype=torch.float64),
              torch.tensor([[0.0, 0.0, math.sin(0.4), math.cos(0.4)]], dtype=torch.float64))
    capsule = Capsule(torch.tensor([[0.35, 0.0, 0.4]], dtype=torch.float64), torch.tensor([[0.45, 0.05, 0.6]], dtype=torch.float64),
                      torch.tensor([0.03], dtype=torch.float64))
    a = torch.rand(1, 300, 3, generator=g, dtype=torch.float64) * 0.8 + torch.tensor([0.0, -0.4, 0.1], dtype=torch.float64)
    b = a + (torch.rand(1, 300, 3, generator=g, dtype=torch.float64) - 0.5) * 0.6
    radius = torch.full((300,), 0.05, dtype=torch.float64)
    a, b, radius, box, capsule = a.to(dtype), b.to(dtype), radius.to(dtype), box.to(dtype=dtype), capsule.to(dtype=dtype)
    # the bounds are sums and differences of exact metre-scale distances: rounding, 16 eps m
    # (c x n x eps(dtype) x scale: a few 3-term norms and differences of ~1 m values, cond 1);
    # validated in float32 (f32). A bound above the exact distance by 1e-12 m shows in float64.
    tol = 16 * torch.finfo(dtype).eps
    # slack: |p - c| - R <= box(p) <= |p - c| - min h; L / 8 with L <= 0.3 sqrt(3) (components of b - a within +-0.3)
    for obstacle, slack in ((box, float(half.norm() - half.min())), (capsule, 0.3 * math.sqrt(3) / 8)):
        exact, _, _ = _closest_on_segments(obstacle, a, b)
        bound, _, _ = _near_segments(obstacle, a, b, radius, -math.inf)  # every capsule "far": all bounds
        assert bool((bound <= exact + tol).all())
        assert float((exact - bound).max()) <= slack + tol
        phi, _, _ = _near_segments(obstacle, a, b, radius, 0.05)
        near = phi - radius < 0.05
        assert bool(near.any()) and bool((~near).any())
        # the same closest point on the same segments, in another batch layout: a few eps of metre-scale values
        assert torch.allclose(phi[near], exact[near], atol=tol, rtol=0)
        assert bool((phi[~near] <= exact[~near] + tol).all())
