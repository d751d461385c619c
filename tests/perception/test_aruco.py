"""ArUco perception: rendered images of markers at known poses through the real OpenCV detector."""

from __future__ import annotations

import math
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

cv2 = pytest.importorskip("cv2")

from torchpwlfd.orientation import (  # noqa: E402
    geodesic_distance,
    matrix_to_quaternion,
    quaternion_exp,
    quaternion_multiply,
    quaternion_to_matrix,
)
from torchpwlfd.perception import (  # noqa: E402
    MarkerDetector,
    MarkerObservation,
    MarkerViaPointMapper,
    camera_matrix_from_fov,
    detect_markers,
    render_markers,
)

from conftest import rounding_tol  # noqa: E402

IMAGE_SIZE = (640, 480)
LENGTH = 0.15
K = camera_matrix_from_fov(IMAGE_SIZE, math.radians(60))
FACING = torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=torch.float64)  # marker z towards the camera


def random_marker_pose(generator: torch.Generator, max_tilt: float = math.radians(35)):
    """A pose 0.5-1 m in front of the camera, in view, tilted up to ``max_tilt``, any spin."""
    def uniform(low, high):
        return low + (high - low) * torch.rand((), generator=generator, dtype=torch.float64)

    z = uniform(0.5, 1.0)
    position = torch.stack([uniform(-0.2, 0.2) * z, uniform(-0.12, 0.12) * z, z])
    axis = torch.cat([torch.randn(2, generator=generator, dtype=torch.float64), torch.zeros(1, dtype=torch.float64)])
    axis = axis / axis.norm()
    tilt = uniform(0.0, max_tilt)
    spin = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64) * uniform(-math.pi, math.pi)
    quaternion = quaternion_multiply(quaternion_exp(axis * tilt), quaternion_multiply(FACING, quaternion_exp(spin)))
    return position, quaternion, float(tilt)


def transform(position, quaternion) -> torch.Tensor:
    T = torch.eye(4, dtype=torch.float64)
    T[:3, :3] = quaternion_to_matrix(torch.as_tensor(quaternion, dtype=torch.float64))
    T[:3, 3] = torch.as_tensor(position, dtype=torch.float64)
    return T


def test_pose_accuracy_on_noisy_tilted_markers():
    generator = torch.Generator().manual_seed(11)
    position_errors, angle_errors, tilts = [], [], []
    for _ in range(40):
        position, quaternion, tilt = random_marker_pose(generator)
        marker_id = int(torch.randint(0, 50, (), generator=generator))
        image = render_markers(
            (position[None], quaternion[None]), K, IMAGE_SIZE, LENGTH, [marker_id],
            noise_std=4.0, blur_sigma=0.5, generator=generator,
        )
        observations = detect_markers(image, K, None, LENGTH)
        assert [obs.id for obs in observations] == [marker_id]
        obs = observations[0]
        position_errors.append(float((obs.position - position).norm()))
        angle_errors.append(math.degrees(float(geodesic_distance(obs.quaternion, quaternion))))
        tilts.append(math.degrees(tilt))
        assert obs.reprojection_error < 1.0
    assert max(tilts) > 30  # the sample does reach the tilt the claim is about
    assert max(position_errors) <= 0.005, max(position_errors)
    assert max(angle_errors) <= 3.0, max(angle_errors)
    assert np.median(position_errors) <= 0.0025


def three_marker_scene():
    """Three tilted markers (ids 17, 4, 42) rendered with noise: ``(image, ids, position, quaternion)``."""
    generator = torch.Generator().manual_seed(3)
    ids = [17, 4, 42]
    position = torch.tensor([[-0.3, -0.1, 0.95], [0.3, -0.12, 1.0], [0.02, 0.17, 0.9]], dtype=torch.float64)
    tilt = torch.tensor([[0.3, 0.0, 0.0], [0.0, -0.4, 0.0], [0.2, 0.2, 0.0]], dtype=torch.float64)
    quaternion = quaternion_multiply(quaternion_exp(tilt), FACING.expand(3, 4))
    image = render_markers((position, quaternion), K, IMAGE_SIZE, LENGTH, ids, noise_std=3.0, generator=generator)
    return image, ids, position, quaternion


def test_several_markers_get_their_own_ids_and_poses():
    image, ids, position, quaternion = three_marker_scene()
    observations = {obs.id: obs for obs in detect_markers(image, K, None, LENGTH)}
    assert sorted(observations) == sorted(ids)
    for i, marker_id in enumerate(ids):
        assert float((observations[marker_id].position - position[i]).norm()) <= 0.005
        assert math.degrees(float(geodesic_distance(observations[marker_id].quaternion, quaternion[i]))) <= 3.0


def test_refined_corners_match_the_projected_true_corners():
    position = torch.tensor([0.03, -0.02, 0.7], dtype=torch.float64)
    quaternion = quaternion_multiply(quaternion_exp(torch.tensor([0.25, -0.3, 0.0], dtype=torch.float64)), FACING)
    image = render_markers((position[None], quaternion[None]), K, IMAGE_SIZE, LENGTH, [5])
    (obs,) = detect_markers(image, K, None, LENGTH)
    half = LENGTH / 2
    corners = np.array([[-half, half, 0], [half, half, 0], [half, -half, 0], [-half, -half, 0]])
    rvec, _ = cv2.Rodrigues(quaternion_to_matrix(quaternion).numpy())
    projected, _ = cv2.projectPoints(corners, rvec, position.numpy(), K.numpy(), None)
    corner_error = np.linalg.norm(obs.corners.numpy() - projected.reshape(4, 2), axis=1)
    assert corner_error.max() < 0.35  # pixels; cornerSubPix rounds a corner inwards by ~0.15 px


def test_partly_hidden_marker_is_dropped_by_its_reprojection_error():
    # marker 12's corner is covered by the white quiet zone of marker 8 in front of it
    position = torch.tensor([[-0.0665, -0.0744, 0.9342], [-0.2177, 0.0924, 0.9475]], dtype=torch.float64)
    quaternion = torch.tensor([[0.7555, 0.6549, 0.0037, 0.0149], [0.7518, 0.6593, 0.0023, 0.0140]], dtype=torch.float64)
    quaternion = quaternion / quaternion.norm(dim=-1, keepdim=True)
    image = render_markers((position, quaternion), K, IMAGE_SIZE, LENGTH, [8, 12])
    kept = {obs.id: obs for obs in MarkerDetector(K, None, LENGTH, max_reprojection_error=None)(image)}
    assert sorted(kept) == [8, 12]
    assert kept[12].reprojection_error > 1.5 and float((kept[12].position - position[1]).norm()) > 0.005
    assert [obs.id for obs in MarkerDetector(K, None, LENGTH)(image)] == [8]
    with pytest.raises(ValueError, match="max_reprojection_error"):
        MarkerDetector(K, None, LENGTH, max_reprojection_error=0.0)


def test_observation_unpacks_as_id_position_quaternion():
    position = torch.tensor([0.0, 0.0, 0.8], dtype=torch.float64)
    image = render_markers((position[None], FACING[None]), K, IMAGE_SIZE, LENGTH, [9])
    observations = detect_markers(image, K, np.zeros(5), LENGTH)
    assert len(observations) == 1 and isinstance(observations[0], MarkerObservation)
    marker_id, p, q = observations[0]
    assert marker_id == 9 and isinstance(marker_id, int)
    assert p.shape == (3,) and q.shape == (4,) and p.dtype == torch.float64
    assert abs(float(q.norm()) - 1.0) < rounding_tol(1.0, n=8)  # a unit quaternion, to rounding
    # the detector is float64 only; the same norm formula at float32's eps, on q cast to float32
    assert abs(float(q.float().norm()) - 1.0) < rounding_tol(1.0, torch.float32, n=8)
    assert torch.allclose(observations[0].transform()[:3, 3], p)
    assert observations[0].corners.shape == (4, 2)


def test_image_without_markers_gives_no_observation():
    generator = torch.Generator().manual_seed(0)
    blank = np.full((480, 640), 120, dtype=np.uint8)
    noise = render_markers(torch.empty(0, 4, 4), K, IMAGE_SIZE, LENGTH, [], noise_std=20.0, generator=generator)
    assert detect_markers(blank, K, None, LENGTH) == []
    assert detect_markers(noise, K, None, LENGTH) == []
    assert detect_markers(np.zeros((480, 640, 3), dtype=np.uint8), K, None, LENGTH) == []


def test_bad_inputs_raise_naming_the_argument():
    image = np.zeros((480, 640), dtype=np.uint8)
    with pytest.raises(TypeError, match="image"):
        detect_markers(image.astype(np.float64), K, None, LENGTH)
    with pytest.raises(ValueError, match="image"):
        detect_markers(np.zeros((480, 640, 2), dtype=np.uint8), K, None, LENGTH)
    with pytest.raises(ValueError, match="image"):
        detect_markers(np.zeros((4, 480, 640, 3), dtype=np.uint8), K, None, LENGTH)
    with pytest.raises(TypeError, match="image"):
        detect_markers([[0, 1], [2, 3]], K, None, LENGTH)
    with pytest.raises(ValueError, match="camera_matrix"):
        detect_markers(image, torch.eye(4), None, LENGTH)
    with pytest.raises(ValueError, match="camera_matrix"):
        detect_markers(image, -K, None, LENGTH)
    with pytest.raises(ValueError, match="dist_coeffs"):
        detect_markers(image, K, [0.1, 0.2, 0.3], LENGTH)
    with pytest.raises(ValueError, match="marker_length"):
        detect_markers(image, K, None, -0.1)
    with pytest.raises(ValueError, match="dictionary"):
        detect_markers(image, K, None, LENGTH, dictionary="DICT_9X9_1")
    with pytest.raises(ValueError, match="ids"):
        render_markers((torch.zeros(1, 3), FACING[None]), K, IMAGE_SIZE, LENGTH, [50])
    with pytest.raises(ValueError, match="poses"):
        render_markers(torch.eye(3), K, IMAGE_SIZE, LENGTH, [1])


def test_inputs_are_not_modified_and_colour_equals_grey():
    position = torch.tensor([[0.05, 0.0, 0.75]], dtype=torch.float64)
    quaternion = FACING[None].clone()
    grey = render_markers((position, quaternion), K, IMAGE_SIZE, LENGTH, [3], noise_std=2.0,
                          generator=torch.Generator().manual_seed(1))
    before = grey.copy()
    K_before = K.clone()
    colour = np.repeat(grey[:, :, None], 3, axis=2)
    a = detect_markers(grey, K, None, LENGTH)
    b = detect_markers(torch.from_numpy(colour), K, None, LENGTH)
    assert np.array_equal(grey, before) and torch.equal(K, K_before)  # inputs untouched: compared with their copies
    assert torch.equal(position, torch.tensor([[0.05, 0.0, 0.75]], dtype=torch.float64))  # untouched: the same literals
    assert a[0].id == b[0].id == 3
    assert torch.allclose(a[0].position, b[0].position, atol=1e-9)


def test_another_dictionary():
    position = torch.tensor([[0.0, 0.0, 0.8]], dtype=torch.float64)
    image = render_markers((position, FACING[None]), K, IMAGE_SIZE, LENGTH, [77], dictionary="DICT_5X5_100")
    detector = MarkerDetector(K, None, LENGTH, dictionary="DICT_5X5_100")
    (obs,) = detector(image)
    assert obs.id == 77
    assert float((obs.position - position[0]).norm()) < 0.005
    assert detect_markers(image, K, None, LENGTH, dictionary="DICT_4X4_50") == []


def test_render_noise_is_seeded_and_has_the_asked_spread():
    args = (torch.empty(0, 4, 4), K, IMAGE_SIZE, LENGTH, [])
    a = render_markers(*args, noise_std=5.0, background=100, generator=torch.Generator().manual_seed(4))
    b = render_markers(*args, noise_std=5.0, background=100, generator=torch.Generator().manual_seed(4))
    c = render_markers(*args, noise_std=5.0, background=100, generator=torch.Generator().manual_seed(5))
    assert np.array_equal(a, b) and not np.array_equal(a, c)  # uint8 images: the same seed, the same operations
    n = a.size
    # rounding to integers adds variance 1/12; the standard error of a sample std is std / sqrt(2n)
    expected = math.sqrt(25 + 1 / 12)
    assert abs(a.astype(float).std() - expected) < 5 * expected / math.sqrt(2 * n)
    assert abs(a.astype(float).mean() - 100) < 5 * expected / math.sqrt(n)


def test_marker_behind_the_camera_is_not_rendered():
    image = render_markers((torch.tensor([[0.0, 0.0, -0.5]]), FACING[None]), K, IMAGE_SIZE, LENGTH, [1], background=90)
    assert np.all(image == 90)


# --------------------------------------------------------------------------------------------
# Markers -> via-points in the robot base frame
# --------------------------------------------------------------------------------------------

CAMERA_POSITION = torch.tensor([0.6, -0.1, 1.2], dtype=torch.float64)
# camera looking down (z_cam = -z_base), x_cam = -y_base
CAMERA_ROTATION = torch.tensor([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]], dtype=torch.float64)
CAMERA_QUATERNION = matrix_to_quaternion(CAMERA_ROTATION)


def make_mapper(**kwargs) -> MarkerViaPointMapper:
    return MarkerViaPointMapper(
        marker_ids=[4, 7, 2], t=[0.2, 0.5, 0.9], camera_pose=(CAMERA_POSITION, CAMERA_QUATERNION), **kwargs
    )


def _ulps(x: torch.Tensor, k: int, seed: int) -> torch.Tensor:
    """``x`` with each entry moved by up to ``k`` ulps: the mapper composes in float64 whatever the
    input, so its rounding bounds are validated by rerunning on inputs a few roundings away."""
    g = torch.Generator().manual_seed(seed)
    return x * (1 + k * float(torch.finfo(torch.float64).eps) * (2 * torch.rand(x.shape, generator=g, dtype=x.dtype) - 1))


@pytest.mark.parametrize("ulps", [0, 4])
def test_mapper_matches_the_explicit_transform_product(ulps):
    offset_q = quaternion_exp(torch.tensor([math.pi, 0.0, 0.0], dtype=torch.float64))
    offset_p = torch.tensor([0.0, 0.0, 0.05], dtype=torch.float64)
    mapper = make_mapper(marker_to_via=(offset_p, offset_q))
    generator = torch.Generator().manual_seed(2)
    p_cam = torch.randn(2, 3, generator=generator, dtype=torch.float64)
    q_cam = torch.randn(2, 4, generator=generator, dtype=torch.float64)
    q_cam = q_cam / q_cam.norm(dim=-1, keepdim=True)
    p_cam, q_cam = _ulps(p_cam, ulps, 1), _ulps(q_cam, ulps, 2)  # ulps = 4: the validation of the bound
    result = mapper([(7, p_cam[0], q_cam[0]), (4, p_cam[1], q_cam[1]), (33, p_cam[0], q_cam[0])])
    T_bc = transform(CAMERA_POSITION, CAMERA_QUATERNION)
    T_mv = transform(offset_p, offset_q)
    for row, k in ((0, 1), (1, 0)):
        expected = T_bc @ transform(p_cam[k], q_cam[k]) @ T_mv
        # three rigid transforms composed (4 x 4 products), ours and the test's: roundings of the positions' size
        # (c x n x eps x scale, n = 24, 2 paths); validated by perturbation: ulps = 4
        tol = rounding_tol(expected[:3, 3].abs().max() + 3.0, n=24, paths=2)
        assert torch.allclose(result.position[row], expected[:3, 3], rtol=0, atol=tol)
        assert float(geodesic_distance(result.quaternion[row], matrix_to_quaternion(expected[:3, :3]))) < 1e-9
    assert result.mask.tolist() == [True, True, False]
    assert torch.isnan(result.position[2]).all() and torch.isnan(result.quaternion[2]).all()
    assert result.t.tolist() == [0.2, 0.5, 0.9] and result.marker_ids.tolist() == [4, 7, 2]  # the given floats, stored: no arithmetic


def test_mapper_4x4_extrinsic_equals_position_quaternion():
    a = make_mapper()
    b = MarkerViaPointMapper([4, 7, 2], [0.2, 0.5, 0.9], transform(CAMERA_POSITION, CAMERA_QUATERNION))
    observation = [(2, torch.tensor([0.1, 0.2, 0.9]), torch.tensor([0.0, 0.0, 0.0, 1.0]))]
    ra, rb = a(observation), b(observation)
    assert torch.allclose(ra.position, rb.position, equal_nan=True)
    assert torch.allclose(ra.quaternion.abs(), rb.quaternion.abs(), equal_nan=True)


def test_mapper_prefers_lower_reprojection_error_and_skips_nan():
    mapper = make_mapper()
    q = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=torch.float64)
    good = MarkerObservation(4, torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64), q, torch.zeros(4, 2), 0.1)
    bad = MarkerObservation(4, torch.tensor([0.5, 0.0, 1.0], dtype=torch.float64), q, torch.zeros(4, 2), 2.0)
    nan = (7, torch.tensor([float("nan"), 0.0, 1.0]), q)
    result = mapper([bad, good, nan])
    expected = CAMERA_ROTATION @ good.position + CAMERA_POSITION
    assert torch.allclose(result.position[0], expected)
    assert result.mask.tolist() == [True, False, False]
    assert mapper([]).mask.tolist() == [False, False, False]


@pytest.mark.parametrize("ulps", [0, 4])
def test_mapper_inverse_round_trip_and_errors(ulps):
    mapper = make_mapper(marker_to_via=torch.tensor(
        [[1.0, 0, 0, 0.01], [0, -1, 0, 0.02], [0, 0, -1, 0.03], [0, 0, 0, 1]], dtype=torch.float64))
    generator = torch.Generator().manual_seed(8)
    p = torch.randn(3, 3, generator=generator, dtype=torch.float64)
    q = torch.randn(3, 4, generator=generator, dtype=torch.float64)
    q = q / q.norm(dim=-1, keepdim=True)
    p = _ulps(p, ulps, 3)  # ulps = 4: the validation of the round trip's bound (float64-only path)
    p_cam, q_cam = mapper.marker_poses_in_camera(p, q)
    back = mapper([(i, p_cam[k], q_cam[k]) for k, i in enumerate([4, 7, 2])])
    assert torch.allclose(back.position, p, rtol=0, atol=rounding_tol(p.abs().max() + 3.0, n=24, paths=2))  # to the camera and back
    assert float(geodesic_distance(back.quaternion, q).max()) < 1e-9
    with pytest.raises(ValueError, match="t"):
        MarkerViaPointMapper([1, 2], [0.1], transform(CAMERA_POSITION, CAMERA_QUATERNION))
    with pytest.raises(TypeError, match="marker_ids"):
        MarkerViaPointMapper([1.5], [0.1], transform(CAMERA_POSITION, CAMERA_QUATERNION))
    with pytest.raises(ValueError, match="camera_pose"):
        MarkerViaPointMapper([1], [0.1], torch.ones(4, 4))
    with pytest.raises(ValueError, match="quaternion"):
        MarkerViaPointMapper([1], [0.1], (CAMERA_POSITION, torch.zeros(4)))


def test_rendered_via_points_come_back_in_the_base_frame():
    """Via poses in the base frame -> marker poses -> image -> detector -> mapper -> via poses."""
    mapper = make_mapper(marker_to_via=(torch.zeros(3), quaternion_exp(torch.tensor([math.pi, 0.0, 0.0]))))
    p = torch.tensor([[0.4, 0.25, 0.35], [0.75, -0.2, 0.3], [0.65, 0.05, 0.45]], dtype=torch.float64)
    down = torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=torch.float64)  # tool z pointing down
    tilt = torch.tensor([[0.2, 0.0, 0.0], [0.0, 0.3, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    q = quaternion_multiply(quaternion_exp(tilt), down.expand(3, 4))
    p_cam, q_cam = mapper.marker_poses_in_camera(p, q)
    image = render_markers((p_cam, q_cam), K, IMAGE_SIZE, LENGTH, [4, 7, 2], noise_std=3.0,
                           generator=torch.Generator().manual_seed(6))
    result = mapper(detect_markers(image, K, None, LENGTH))
    assert result.mask.all()
    assert float((result.position - p).norm(dim=-1).max()) <= 0.005
    assert math.degrees(float(geodesic_distance(result.quaternion, q).max())) <= 3.0


def test_to_pose_via_points():
    pose = pytest.importorskip("torchpwlfd.pose")
    result = make_mapper()([(7, torch.tensor([0.0, 0.0, 1.0]), torch.tensor([0.0, 0.0, 0.0, 1.0]))])
    vias = result.to_pose_via_points()
    assert isinstance(vias, pose.PoseViaPoints)
    assert torch.allclose(vias.position, result.position, equal_nan=True)


def test_import_is_light():
    code = "import sys, torchpwlfd.perception; assert 'cv2' not in sys.modules, 'cv2 imported'"
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # tests/perception/ -> root
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([root, os.environ.get("PYTHONPATH", "")])}
    completed = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, env=env)
    assert completed.returncode == 0, completed.stderr


def test_detection_rendering_and_mapping_under_a_meta_default_device():
    """CPU inputs under ``torch.set_default_device("meta")``: every tensor made follows the
    inputs (or the CPU, for OpenCV's numpy arrays), none lands on the default device."""
    position = torch.tensor([[0.02, -0.01, 0.8]], dtype=torch.float64)
    extrinsic = transform(CAMERA_POSITION, CAMERA_QUATERNION)  # the test's helper makes tensors: before the switch

    def pipeline():
        image = render_markers((position, FACING[None]), K, IMAGE_SIZE, LENGTH, [7], noise_std=2.0,
                               generator=torch.Generator().manual_seed(4))
        observations = MarkerDetector(K, torch.zeros(5, dtype=torch.float64, device="cpu"), LENGTH)(image)
        mapper = MarkerViaPointMapper([7, 4], torch.tensor([0.2, 0.5], dtype=torch.float64, device="cpu"),
                                      (CAMERA_POSITION, CAMERA_QUATERNION))
        mapper_4x4 = MarkerViaPointMapper([7], [0.2], extrinsic, marker_to_via=extrinsic)
        result, result_4x4 = mapper(observations), mapper_4x4(observations)
        back = mapper_4x4.marker_poses_in_camera(result_4x4.position, result_4x4.quaternion)
        return image, [
            *(t for obs in observations for t in (obs.position, obs.quaternion, obs.corners, obs.transform())),
            *(t for r in (result, result_4x4) for t in (r.t, r.position, r.quaternion, r.mask, r.marker_ids)),
            *back,
            camera_matrix_from_fov(IMAGE_SIZE, math.radians(60)),
        ]

    image, expected = pipeline()
    try:
        torch.set_default_device("meta")
        got_image, got = pipeline()
    finally:
        torch.set_default_device("cpu")
    np.testing.assert_array_equal(got_image, image)  # the same rendering on the same inputs
    assert len(got) == len(expected) > 15
    for a, b in zip(got, expected):
        assert a.device.type == "cpu"
        torch.testing.assert_close(a, b, rtol=0, atol=0, equal_nan=True)  # the same pipeline on the same CPU inputs


def test_one_threshold_window_finds_the_markers_of_the_sweep_at_the_same_corners():
    """``adaptive_threshold_window=23``: one thresholding pass instead of OpenCV's 3/13/23 sweep
    finds these 80-100 px markers too, their corners refined to the same place."""
    image, ids, _, _ = three_marker_scene()
    sweep = {obs.id: obs for obs in MarkerDetector(K, None, LENGTH)(image)}
    single = {obs.id: obs for obs in MarkerDetector(K, None, LENGTH, adaptive_threshold_window=23)(image)}
    assert sorted(single) == sorted(sweep) == sorted(ids)
    for marker_id in ids:
        # sub-pixel refinement converges to within its 0.01 px accuracy from either pass's start
        assert float((single[marker_id].corners - sweep[marker_id].corners).abs().max()) <= 0.05
    for bad in (2, 22, 1.5, True):
        with pytest.raises(ValueError, match="adaptive_threshold_window"):
            MarkerDetector(K, None, LENGTH, adaptive_threshold_window=bad)
