"""Synthetic camera images of ArUco markers at known 6-DoF poses, for tests, notebooks and the demo.

Each marker is OpenCV's own marker image (``cv2.aruco.generateImageMarker``) with a white quiet
zone around it, warped into the image by the homography its pose and the intrinsics induce:

    x_image ~ K [r1 r2 t] A x_texture

(``r1, r2`` the first two columns of the marker's rotation in the camera frame, ``t`` its
position, ``A`` texture pixels -> marker-plane metres). The image is rendered ``supersampling``
times larger and area-averaged down, so edges are antialiased as a real sensor integrates light
over a pixel; optional Gaussian blur (optics) and Gaussian noise (sensor) follow. The point is
that tests put real images through the real detector.

Pixel convention (OpenCV's): integer pixel coordinates are pixel centres. No lens distortion is
rendered (pass ``dist_coeffs=None`` to the detector for these images).
"""

from __future__ import annotations

import logging
import math
from typing import Any, Sequence

import numpy as np
import torch

from torchpwlfd.perception.checks import as_rigid_transforms, check_camera, check_marker_length
from torchpwlfd.perception.detection import marker_dictionary

__all__ = ["render_markers", "camera_matrix_from_fov"]

logger = logging.getLogger(__name__)

# The texture is made at least this many texels per supersampled image pixel, so warping only
# magnifies it (bilinear minification would alias).
_TEXELS_PER_PIXEL = 1.0
_MAX_TEXTURE_SIDE = 2048


def camera_matrix_from_fov(
    image_size: Sequence[int], horizontal_fov: float, *, device: torch.device | str = "cpu"
) -> torch.Tensor:
    """Ideal pinhole intrinsics: square pixels, principal point at the image centre.

    Args:
        image_size: ``(width, height)`` in pixels (OpenCV's order).
        horizontal_fov: full horizontal field of view, radians, in (0, pi).
        device: where to make ``K`` (built from Python numbers, so there is no input's to take).

    Returns:
        `(3, 3)` float64 ``K``, pixels.

    Raises:
        ValueError: non-positive size, or a field of view outside (0, pi).
    """
    width, height = _check_image_size(image_size)
    if not 0 < float(horizontal_fov) < math.pi:
        raise ValueError(f"horizontal_fov must be in (0, pi) radians, got {horizontal_fov}")
    f = (width / 2) / math.tan(float(horizontal_fov) / 2)
    return torch.tensor(
        [[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]], dtype=torch.float64, device=device
    )


def _check_image_size(image_size: Any) -> tuple[int, int]:
    try:
        width, height = (int(v) for v in image_size)
    except (TypeError, ValueError):
        raise TypeError(f"image_size must be (width, height) in pixels, got {image_size!r}") from None
    if width <= 0 or height <= 0:
        raise ValueError(f"image_size must be positive (width, height), got {image_size!r}")
    return width, height


def render_markers(
    poses: Any,
    camera_matrix: Any,
    image_size: Sequence[int],
    marker_length: float,
    ids: Sequence[int],
    *,
    dictionary: str = "DICT_4X4_50",
    noise_std: float = 0.0,
    blur_sigma: float = 0.0,
    background: float = 110.0,
    quiet_zone: float = 0.25,
    supersampling: int = 4,
    generator: torch.Generator | None = None,
) -> np.ndarray:
    """Render a grey camera image of ArUco markers at known poses in the camera frame.

    Markers are painted far to near, so a nearer one hides a farther one; a marker any corner of
    whose quiet zone lies behind (or within 1 cm of) the camera plane is skipped (logged at DEBUG).

    Args:
        poses: marker poses in the camera frame, ``T_camera_marker``: `(N, 4, 4)` transforms or
            ``(position (N, 3) m, quaternion (N, 4) xyzw)``; the marker frame is OpenCV's (see
            :mod:`torchpwlfd.perception.aruco`).
        camera_matrix: `(3, 3)` intrinsics, pixels.
        image_size: ``(width, height)`` pixels.
        marker_length: side of the black square, metres.
        ids: `(N,)` marker ids in ``dictionary``.
        dictionary: OpenCV predefined dictionary name.
        noise_std: standard deviation of additive Gaussian noise, grey levels (0-255 scale).
        blur_sigma: standard deviation of a Gaussian blur (optics), pixels; 0 = none.
        background: grey level of the background.
        quiet_zone: width of the white border around the black square, as a fraction of
            ``marker_length``.
        supersampling: render ``supersampling`` times larger per axis and area-average down.
        generator: random source for the noise (``None``: torch's default generator).

    Returns:
        `(height, width)` uint8 image (a new array).

    Raises:
        TypeError / ValueError: bad poses, intrinsics, sizes, ids (not in the dictionary or a count
            that differs from the poses), or negative noise/blur.
    """
    cv2 = _cv2()
    K, _ = check_camera(camera_matrix, None)
    width, height = _check_image_size(image_size)
    length = check_marker_length(marker_length)
    rotation, translation = as_rigid_transforms(poses, "poses")
    ids_array, aruco_dictionary = _check_ids(ids, rotation.shape[0], dictionary)
    _check_render_options(noise_std, blur_sigma, quiet_zone, supersampling)
    K_fine, canvas = _fine_canvas(K, width, height, supersampling, background)
    _paint_markers(cv2, canvas, K_fine, rotation, translation, ids_array, aruco_dictionary, length, float(quiet_zone))
    return _finish_image(cv2, canvas, width, height, supersampling, blur_sigma, noise_std, generator)


def _check_ids(ids: Sequence[int], n_poses: int, dictionary: str) -> tuple[np.ndarray, Any]:
    """The ids as int64 and the ArUco dictionary they must belong to."""
    ids_array = np.asarray(ids).reshape(-1)
    if ids_array.size and ids_array.dtype.kind not in "iu":
        raise TypeError(f"ids must be integers, got dtype {ids_array.dtype}")
    ids_array = ids_array.astype(np.int64)
    if ids_array.size != n_poses:
        raise ValueError(f"ids has {ids_array.size} ids but poses has {n_poses} poses")
    aruco_dictionary = marker_dictionary(dictionary)
    n_codes = aruco_dictionary.bytesList.shape[0]
    if ((ids_array < 0) | (ids_array >= n_codes)).any():
        raise ValueError(f"ids must be in [0, {n_codes}) for {dictionary}, got {ids_array.tolist()}")
    return ids_array, aruco_dictionary


def _check_render_options(noise_std: float, blur_sigma: float, quiet_zone: float, supersampling: int) -> None:
    if not (float(noise_std) >= 0 and math.isfinite(float(noise_std))):
        raise ValueError(f"noise_std must be a non-negative number of grey levels, got {noise_std}")
    if not (float(blur_sigma) >= 0 and math.isfinite(float(blur_sigma))):
        raise ValueError(f"blur_sigma must be non-negative (pixels), got {blur_sigma}")
    if not 0 <= float(quiet_zone) <= 10:
        raise ValueError(f"quiet_zone must be in [0, 10] (fraction of marker_length), got {quiet_zone}")
    if isinstance(supersampling, bool) or not isinstance(supersampling, int) or not 1 <= supersampling <= 16:
        raise ValueError(f"supersampling must be an int in [1, 16], got {supersampling!r}")


def _fine_canvas(K: np.ndarray, width: int, height: int, k: int, background: float) -> tuple[np.ndarray, np.ndarray]:
    """Intrinsics of the ``k`` times supersampled image and that image, filled with ``background``."""
    # Supersampled intrinsics: fine pixel k*i + (k-1)/2 has its centre where coarse pixel i has.
    K_fine = K.copy()
    K_fine[:2, :] *= k
    K_fine[0, 2] += (k - 1) / 2
    K_fine[1, 2] += (k - 1) / 2
    fine_w, fine_h = width * k, height * k
    return K_fine, np.full((fine_h, fine_w), float(background), dtype=np.float32)


def _paint_markers(
    cv2: Any,
    canvas: np.ndarray,
    K_fine: np.ndarray,
    rotation: torch.Tensor,
    translation: torch.Tensor,
    ids_array: np.ndarray,
    aruco_dictionary: Any,
    length: float,
    quiet_zone: float,
) -> None:
    """Paint the markers onto ``canvas`` in place, far to near, skipping any behind the camera."""
    cells = aruco_dictionary.markerSize + 2  # data bits + one black border bit per side
    rotation_np, translation_np = rotation.numpy(), translation.numpy()
    half_outer = length * (0.5 + quiet_zone)
    outer_plane = np.array(
        [[-half_outer, half_outer, 0], [half_outer, half_outer, 0], [half_outer, -half_outer, 0], [-half_outer, -half_outer, 0]]
    )
    order = np.argsort(-translation_np[:, 2])  # far to near
    for index in order:
        R, t = rotation_np[index], translation_np[index]
        corners_camera = outer_plane @ R.T + t
        if (corners_camera[:, 2] < 0.01).any():
            logger.debug("marker %d is (partly) behind the camera; not rendered", int(ids_array[index]))
            continue
        projected = corners_camera @ K_fine.T
        projected = projected[:, :2] / projected[:, 2:]
        texture, side, pad = _marker_texture(cv2, aruco_dictionary, int(ids_array[index]), projected, quiet_zone, cells)
        # Texture pixel (u, v) -> marker plane (x, y) metres; the black square spans
        # [pad - 0.5, pad + side - 0.5] in continuous texel coordinates.
        scale = length / side
        centre = pad - 0.5 + side / 2
        A = np.array([[scale, 0.0, -scale * centre], [0.0, -scale, scale * centre], [0.0, 0.0, 1.0]])
        H = K_fine @ np.column_stack([R[:, 0], R[:, 1], t]) @ A
        _composite(cv2, canvas, texture, H, projected)


def _marker_texture(
    cv2: Any, aruco_dictionary: Any, marker_id: int, projected: np.ndarray, quiet_zone: float, cells: int
) -> tuple[np.ndarray, int, int]:
    """The marker's float texture with its white quiet zone, its black square's side and the pad, texels."""
    footprint = max(np.linalg.norm(projected - np.roll(projected, 1, axis=0), axis=1).max(), 1.0)
    # Texture resolution: a multiple of the cell count, at least the on-image footprint.
    inner_fraction = 1.0 / (1.0 + 2 * quiet_zone)
    texels = footprint * inner_fraction * _TEXELS_PER_PIXEL
    side = int(min(_MAX_TEXTURE_SIDE, max(cells, cells * math.ceil(texels / cells))))
    pad = int(round(quiet_zone * side))
    texture = cv2.aruco.generateImageMarker(aruco_dictionary, marker_id, side, borderBits=1)
    texture = cv2.copyMakeBorder(texture, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=255).astype(np.float32)
    return texture, side, pad


def _composite(cv2: Any, canvas: np.ndarray, texture: np.ndarray, H: np.ndarray, projected: np.ndarray) -> None:
    """Warp ``texture`` by ``H`` over the marker's bounding box and paint it onto ``canvas`` in place."""
    fine_h, fine_w = canvas.shape
    x0 = int(max(0, math.floor(projected[:, 0].min()) - 2))
    y0 = int(max(0, math.floor(projected[:, 1].min()) - 2))
    x1 = int(min(fine_w, math.ceil(projected[:, 0].max()) + 3))
    y1 = int(min(fine_h, math.ceil(projected[:, 1].max()) + 3))
    if x1 <= x0 or y1 <= y0:
        return
    shift = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]])
    H_roi = shift @ H
    size = (x1 - x0, y1 - y0)
    # Zero outside the texture in both warps: ``warped`` is premultiplied by the coverage
    # ``alpha``, which antialiases the marker's outline against the background.
    warped = cv2.warpPerspective(texture, H_roi, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    alpha = cv2.warpPerspective(
        np.ones_like(texture), H_roi, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0
    )
    region = canvas[y0:y1, x0:x1]
    canvas[y0:y1, x0:x1] = region * (1.0 - alpha) + warped


def _finish_image(
    cv2: Any,
    canvas: np.ndarray,
    width: int,
    height: int,
    k: int,
    blur_sigma: float,
    noise_std: float,
    generator: torch.Generator | None,
) -> np.ndarray:
    """Area-average the canvas down to ``(height, width)``, blur, add noise, round to uint8."""
    image = cv2.resize(canvas, (width, height), interpolation=cv2.INTER_AREA) if k > 1 else canvas
    if blur_sigma > 0:
        image = cv2.GaussianBlur(image, (0, 0), sigmaX=float(blur_sigma), sigmaY=float(blur_sigma))
    if noise_std > 0:
        # On the CPU: the noise joins a numpy image that OpenCV made.
        noise = torch.randn(height, width, generator=generator, dtype=torch.float32, device="cpu").numpy()
        image = image + float(noise_std) * noise
    return np.clip(np.rint(image), 0, 255).astype(np.uint8)


def _cv2():
    import cv2  # lazy: OpenCV is an optional dependency (extra "vision")

    return cv2
