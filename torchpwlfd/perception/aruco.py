"""ArUco markers as via-points: detection, marker pose, and the mapping into the robot base frame.

Frames (OpenCV's, so poses can be checked against any OpenCV tool):

- **camera frame**: origin at the optical centre, x to the right of the image, y down, z along the
  optical axis (metres).
- **marker frame**: origin at the marker centre, x to the right and y up when the marker is read
  upright, z out of the printed face (towards a camera that sees it). The four corners, clockwise
  from the top-left, are ``(-L/2, L/2, 0), (L/2, L/2, 0), (L/2, -L/2, 0), (-L/2, -L/2, 0)`` with
  ``L`` the side of the black square (``marker_length``).

Quaternions are xyzw (see :mod:`torchpwlfd.orientation`). OpenCV is imported on first use.

Pipeline per image: ``cv2.aruco.ArucoDetector`` finds the markers with sub-pixel corner refinement
(``CORNER_REFINE_SUBPIX``), then ``cv2.solvePnPGeneric(..., SOLVEPNP_IPPE_SQUARE)`` gives the
marker pose in the camera frame, the lower-reprojection-error one of IPPE's two solutions.

Measured on 40 rendered 640x480 images (60 degree field of view) of 15 cm markers 0.5-1 m away,
tilted up to 35 degrees, blur 0.5 px, noise 4 grey levels: position error max 3.7 mm (median
1.2 mm), orientation error max 1.2 degrees (median 0.15); with ``CORNER_REFINE_NONE`` instead
11.1 mm and 9.5 degrees. ``cornerSubPix`` places a corner ~0.15 px inside the true one (it
rounds the corner), which biases the depth by ~1-2 mm at 1 m.
:class:`MarkerViaPointMapper` then takes marker poses to via-points in the robot base frame.
"""

from __future__ import annotations

import functools
import importlib.util
import logging
from dataclasses import dataclass
from typing import Any, Iterator, Sequence

import numpy as np
import torch

from torchpwlfd._validation import as_float_tensor, check_last_dim, check_unit_quaternion
from torchpwlfd.orientation import matrix_to_quaternion, quaternion_to_matrix

__all__ = [
    "MarkerObservation",
    "MarkerDetector",
    "detect_markers",
    "marker_dictionary",
    "MarkerViaPointMapper",
    "MarkerViaPoints",
    "as_rigid_transforms",
]

logger = logging.getLogger(__name__)

_DIST_COEFF_COUNTS = (0, 4, 5, 8, 12, 14)


def _cv2():
    import cv2  # lazy: OpenCV is an optional dependency (extra "vision")

    return cv2


# --------------------------------------------------------------------------------------------
# Input checks
# --------------------------------------------------------------------------------------------


def as_rigid_transforms(pose: Any, name: str) -> tuple[torch.Tensor, torch.Tensor]:
    """Read rigid transforms given either as 4x4 matrices or as (position, xyzw quaternion).

    Args:
        pose: `(4, 4)` or `(N, 4, 4)` homogeneous transforms, or a pair ``(position, quaternion)``
            with position `(3,)` / `(N, 3)` metres and quaternion `(4,)` / `(N, 4)` unit xyzw.
        name: the argument's name, used in error messages.

    Returns:
        ``(rotation (N, 3, 3), translation (N, 3))`` float64 tensors (new memory), ``N = 1`` for a
        single transform.

    Raises:
        TypeError: not numeric.
        ValueError: wrong shapes, NaN/Inf, a non-rigid 4x4 (bad last row, not a rotation) or a
            quaternion that is not unit.
    """
    if isinstance(pose, (tuple, list)) and len(pose) == 2:
        position = as_float_tensor(pose[0], f"{name}[0] (position)", dtype=torch.float64)
        quaternion = as_float_tensor(pose[1], f"{name}[1] (quaternion)", dtype=torch.float64)
        check_last_dim(position, f"{name}[0] (position)", 3)
        quaternion = check_unit_quaternion(quaternion, f"{name}[1] (quaternion)")
        position = position.reshape(-1, 3)
        quaternion = quaternion.reshape(-1, 4)
        if position.shape[0] != quaternion.shape[0]:
            raise ValueError(
                f"{name}: position and quaternion must hold the same number of poses, "
                f"got {position.shape[0]} and {quaternion.shape[0]}"
            )
        return quaternion_to_matrix(quaternion), position.clone()
    matrix = as_float_tensor(pose, name, dtype=torch.float64)
    if matrix.dim() == 2:
        matrix = matrix.unsqueeze(0)
    if matrix.dim() != 3 or matrix.shape[-2:] != (4, 4):
        raise ValueError(
            f"{name} must be (4, 4) or (N, 4, 4) transforms, or a (position, quaternion) pair; "
            f"got shape {tuple(matrix.shape)}"
        )
    bottom = matrix.new_tensor([0.0, 0.0, 0.0, 1.0])
    if not torch.allclose(matrix[:, 3], bottom.expand(matrix.shape[0], 4), atol=1e-9):
        raise ValueError(f"{name}: the last row of a homogeneous transform must be [0, 0, 0, 1]")
    rotation = matrix[:, :3, :3]
    eye = torch.eye(3, dtype=torch.float64, device=rotation.device).expand_as(rotation)
    if not torch.allclose(rotation @ rotation.transpose(-1, -2), eye, atol=1e-5) or (
        torch.linalg.det(rotation) <= 0
    ).any():
        raise ValueError(f"{name}: the upper-left 3x3 block must be a rotation matrix (orthonormal, det +1)")
    return rotation.clone(), matrix[:, :3, 3].clone()


def check_camera(camera_matrix: Any, dist_coeffs: Any = None) -> tuple[np.ndarray, np.ndarray]:
    """Check intrinsics; returns float64 numpy ``K (3, 3)`` and ``dist (k,)`` (new arrays).

    Raises:
        ValueError: ``camera_matrix`` is not `(3, 3)` with positive focal lengths and last row
            ``[0, 0, 1]``; ``dist_coeffs`` is not 0, 4, 5, 8, 12 or 14 finite numbers.
    """
    K = as_float_tensor(camera_matrix, "camera_matrix", dtype=torch.float64)
    if K.shape != (3, 3):
        raise ValueError(f"camera_matrix must be (3, 3), got shape {tuple(K.shape)}")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError("camera_matrix must have positive focal lengths fx = K[0, 0] and fy = K[1, 1] (pixels)")
    if not torch.equal(K[2], K.new_tensor([0.0, 0.0, 1.0])) or K[1, 0] != 0:
        raise ValueError("camera_matrix must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]]")
    if dist_coeffs is None:
        dist = K.new_zeros(0)
    else:
        dist = as_float_tensor(dist_coeffs, "dist_coeffs", dtype=torch.float64).reshape(-1)
    if dist.numel() not in _DIST_COEFF_COUNTS:
        raise ValueError(f"dist_coeffs must hold one of {_DIST_COEFF_COUNTS} coefficients, got {dist.numel()}")
    return K.numpy().copy(), dist.numpy().copy()


def check_marker_length(marker_length: Any) -> float:
    if isinstance(marker_length, bool) or not isinstance(marker_length, (int, float, np.floating, np.integer)):
        raise TypeError(f"marker_length must be a number (metres), got {type(marker_length).__name__}")
    length = float(marker_length)
    if not np.isfinite(length) or length <= 0:
        raise ValueError(f"marker_length must be a positive length in metres, got {marker_length}")
    return length


def as_gray_image(image: Any) -> np.ndarray:
    """`(H, W)`, `(H, W, 1)`, `(H, W, 3)` BGR or `(H, W, 4)` BGRA uint8 -> `(H, W)` uint8 (new array).

    Raises:
        TypeError: not a numpy array / torch tensor, or not uint8.
        ValueError: another shape, or an empty image.
    """
    cv2 = _cv2()
    if isinstance(image, torch.Tensor):
        image = image.detach().cpu().numpy()
    if not isinstance(image, np.ndarray):
        raise TypeError(f"image must be a numpy array or torch tensor, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise TypeError(f"image must be uint8 (0-255 grey levels), got dtype {image.dtype}")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim == 2:
        gray = np.array(image, copy=True, order="C")
    elif image.ndim == 3 and image.shape[2] == 3:
        gray = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_BGR2GRAY)
    elif image.ndim == 3 and image.shape[2] == 4:
        gray = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_BGRA2GRAY)
    else:
        raise ValueError(
            f"image must be (H, W) grey, (H, W, 3) BGR or (H, W, 4) BGRA, got shape {tuple(image.shape)}"
        )
    if gray.size == 0:
        raise ValueError(f"image is empty, shape {tuple(image.shape)}")
    return gray


# --------------------------------------------------------------------------------------------
# Detection
# --------------------------------------------------------------------------------------------


@functools.lru_cache(maxsize=None)
def marker_dictionary(dictionary: str = "DICT_4X4_50"):
    """The predefined ``cv2.aruco.Dictionary`` called ``dictionary`` (e.g. ``"DICT_4X4_50"``).

    Raises:
        TypeError: ``dictionary`` is not a string.
        ValueError: no such predefined dictionary (the message lists them).
    """
    cv2 = _cv2()
    if not isinstance(dictionary, str):
        raise TypeError(f"dictionary must be a name such as 'DICT_4X4_50', got {type(dictionary).__name__}")
    names = sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_"))
    if dictionary not in names:
        raise ValueError(f"dictionary {dictionary!r} is not an OpenCV ArUco dictionary; one of {names}")
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))


@dataclass(frozen=True, eq=False)
class MarkerObservation:
    """One detected marker, its pose in the camera frame.

    Unpacks as the 3-tuple of the public contract: ``marker_id, position, quaternion = obs``.

    Attributes:
        id: the marker's id in its dictionary.
        position: `(3,)` marker centre in the camera frame, metres (float64).
        quaternion: `(4,)` unit xyzw, rotation of the marker frame in the camera frame.
        corners: `(4, 2)` refined image corners, pixels, clockwise from the top-left.
        reprojection_error: RMS distance in pixels between ``corners`` and the corners of the
            estimated pose projected back into the image.
    """

    id: int
    position: torch.Tensor
    quaternion: torch.Tensor
    corners: torch.Tensor
    reprojection_error: float

    def __iter__(self) -> Iterator[Any]:
        return iter((self.id, self.position, self.quaternion))

    def transform(self) -> torch.Tensor:
        """`(4, 4)` float64 homogeneous transform camera <- marker."""
        T = torch.eye(4, dtype=torch.float64, device=self.position.device)
        T[:3, :3] = quaternion_to_matrix(self.quaternion)
        T[:3, 3] = self.position
        return T


class MarkerDetector:
    """ArUco detection and marker pose estimation for one calibrated camera.

    Building the OpenCV detector once and reusing it is what a real-time loop wants;
    :func:`detect_markers` is the one-call form.

    Args:
        camera_matrix: `(3, 3)` intrinsics ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]``, pixels.
        dist_coeffs: OpenCV distortion coefficients (0, 4, 5, 8, 12 or 14 numbers) or ``None``
            for none.
        marker_length: side of a marker's black square, metres (all markers the same size).
        dictionary: name of an OpenCV predefined dictionary.
        corner_refinement_window: half size in pixels of the sub-pixel corner search window.
        max_reprojection_error: markers whose best pose reprojects their corners worse than
            this (RMS, pixels) are dropped (a partly hidden marker gives a non-square quad);
            ``None`` keeps all.
        adaptive_threshold_window: one window size (odd, pixels, >= 3) of the adaptive threshold
            the candidates are found in, instead of OpenCV's sweep over 3, 13 and 23: one
            thresholding pass instead of three, about half the detection time. Fit for markers
            whose cells span roughly the window or more (23 px finds 10-15 cm markers 0.7-1 m from
            a 640x480, 60 degree camera, as in the online benchmark); the sweep finds a wider
            range of sizes. ``None``: the sweep.

    Raises:
        ValueError / TypeError: bad intrinsics, marker length or dictionary (naming the argument).
    """

    def __init__(
        self,
        camera_matrix: Any,
        dist_coeffs: Any,
        marker_length: float,
        dictionary: str = "DICT_4X4_50",
        *,
        corner_refinement_window: int = 5,
        max_reprojection_error: float | None = 1.5,
        adaptive_threshold_window: int | None = None,
    ):
        cv2 = _cv2()
        self.camera_matrix, self.dist_coeffs = check_camera(camera_matrix, dist_coeffs)
        self.marker_length = check_marker_length(marker_length)
        if isinstance(corner_refinement_window, bool) or not isinstance(corner_refinement_window, int) or corner_refinement_window < 1:
            raise ValueError(f"corner_refinement_window must be a positive int (pixels), got {corner_refinement_window!r}")
        if max_reprojection_error is not None and not (float(max_reprojection_error) > 0):
            raise ValueError(f"max_reprojection_error must be positive (pixels) or None, got {max_reprojection_error!r}")
        self.max_reprojection_error = None if max_reprojection_error is None else float(max_reprojection_error)
        self.dictionary = dictionary
        parameters = cv2.aruco.DetectorParameters()
        parameters.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        parameters.cornerRefinementWinSize = corner_refinement_window
        parameters.cornerRefinementMaxIterations = 50
        parameters.cornerRefinementMinAccuracy = 0.01
        # OpenCV drops the smaller of two candidates whose corners lie within this fraction of
        # the perimeter; its default (0.125) drops a close marker in favour of the outline of its
        # own white quiet zone, which is then rejected as not a marker.
        parameters.minMarkerDistanceRate = 0.05
        if adaptive_threshold_window is not None:
            window = adaptive_threshold_window
            if isinstance(window, bool) or not isinstance(window, int) or window < 3 or window % 2 == 0:
                raise ValueError(f"adaptive_threshold_window must be an odd int >= 3 (pixels) or None, got {window!r}")
            parameters.adaptiveThreshWinSizeMin = parameters.adaptiveThreshWinSizeMax = window
        self._detector = cv2.aruco.ArucoDetector(marker_dictionary(dictionary), parameters)
        half = self.marker_length / 2
        self._object_points = np.array(
            [[-half, half, 0.0], [half, half, 0.0], [half, -half, 0.0], [-half, -half, 0.0]], dtype=np.float64
        )

    def __call__(self, image: Any) -> list[MarkerObservation]:
        """Detect the markers in ``image`` and estimate their poses.

        Args:
            image: `(H, W)` grey, `(H, W, 3)` BGR or `(H, W, 4)` BGRA uint8 image (numpy or torch);
                not modified.

        Returns:
            One :class:`MarkerObservation` per detected marker, sorted by id; an empty list when no
            marker is found (never an exception for that).

        Raises:
            TypeError: ``image`` is not uint8 array-like.
            ValueError: ``image`` has another shape.
        """
        gray = as_gray_image(image)
        corners, ids, _ = self._detector.detectMarkers(gray)
        if ids is None or len(ids) == 0:
            return []
        return self._observe(list(corners), ids.reshape(-1))

    def _observe(self, corners: list[np.ndarray], ids: np.ndarray) -> list[MarkerObservation]:
        """Poses of the detected quads `(1, 4, 2)` with ids `(K,)`: IPPE, the better of its two
        solutions, dropped above ``max_reprojection_error``; sorted by id."""
        cv2 = _cv2()
        kept = []
        for marker_corners, marker_id in _drop_nested_duplicates(corners, ids):
            image_points = np.ascontiguousarray(marker_corners.reshape(4, 2), dtype=np.float64)
            count, rvecs, tvecs, errors = cv2.solvePnPGeneric(
                self._object_points,
                image_points,
                self.camera_matrix,
                self.dist_coeffs,
                flags=cv2.SOLVEPNP_IPPE_SQUARE,
            )
            if count == 0:
                logger.debug("solvePnP found no pose for marker %d", int(marker_id))
                continue
            errors = np.asarray(errors, dtype=np.float64).reshape(-1)
            best = int(np.argmin(errors))
            if self.max_reprojection_error is not None and errors[best] > self.max_reprojection_error:
                logger.debug("marker %d dropped: reprojection error %.2f px", int(marker_id), errors[best])
                continue
            rotation, _ = cv2.Rodrigues(rvecs[best])
            kept.append((int(marker_id), np.asarray(tvecs[best], dtype=np.float64).reshape(3), rotation, image_points,
                         float(errors[best])))
        if not kept:
            return []
        # one conversion for all markers: the quaternion conversion costs as much as a PnP solve
        quaternions = matrix_to_quaternion(torch.from_numpy(np.stack([item[2] for item in kept])))
        observations = [
            MarkerObservation(id=marker_id, position=torch.from_numpy(position.copy()), quaternion=quaternion.clone(),
                              corners=torch.from_numpy(points.copy()), reprojection_error=error)
            for (marker_id, position, _, points, error), quaternion in zip(kept, quaternions)
        ]
        observations.sort(key=lambda obs: obs.id)
        return observations


def _drop_nested_duplicates(corners: Sequence[np.ndarray], ids: np.ndarray) -> list[tuple[np.ndarray, int]]:
    """Keep the outermost of same-id quadrilaterals that overlap.

    The contour just inside a marker's black border can survive OpenCV's candidate filter and
    decode to the same id; its corners sit a few pixels inside the true ones. Two markers with the
    same id far apart are both kept.
    """
    quads = [np.asarray(c, dtype=np.float64).reshape(4, 2) for c in corners]
    def area(q: np.ndarray) -> float:  # half the cross product of the diagonals
        d1, d2 = q[2] - q[0], q[3] - q[1]
        return 0.5 * abs(float(d1[0] * d2[1] - d1[1] * d2[0]))

    areas = [area(q) for q in quads]
    keep = []
    for i in sorted(range(len(quads)), key=lambda j: -areas[j]):
        centre = quads[i].mean(axis=0)
        nested = any(
            int(ids[j]) == int(ids[i]) and np.linalg.norm(quads[j].mean(axis=0) - centre) < 0.5 * np.sqrt(areas[j])
            for j in keep
        )
        if not nested:
            keep.append(i)
    return [(corners[i], int(ids[i])) for i in keep]


def detect_markers(
    image: Any,
    camera_matrix: Any,
    dist_coeffs: Any,
    marker_length: float,
    dictionary: str = "DICT_4X4_50",
) -> list[MarkerObservation]:
    """Detect ArUco markers in an image and estimate each marker's pose in the camera frame.

    Args:
        image: `(H, W)` grey, `(H, W, 3)` BGR or `(H, W, 4)` BGRA uint8 (numpy or torch); not modified.
        camera_matrix: `(3, 3)` intrinsics, pixels.
        dist_coeffs: OpenCV distortion coefficients, or ``None``.
        marker_length: side of the markers' black square, metres.
        dictionary: OpenCV predefined dictionary name.

    Returns:
        ``list[MarkerObservation]`` sorted by id, each unpacking as ``(id, position (3,) m,
        quaternion (4,) xyzw)``; ``[]`` when the image shows no marker.

    Raises:
        TypeError / ValueError: bad image dtype or shape, intrinsics, marker length or dictionary.
    """
    return _cached_detector(image, camera_matrix, dist_coeffs, marker_length, dictionary)(image)


_DETECTOR_CACHE: dict[tuple, MarkerDetector] = {}


def _cached_detector(image, camera_matrix, dist_coeffs, marker_length, dictionary) -> MarkerDetector:
    K, dist = check_camera(camera_matrix, dist_coeffs)
    key = (K.tobytes(), dist.tobytes(), check_marker_length(marker_length), dictionary)
    detector = _DETECTOR_CACHE.get(key)
    if detector is None:
        if len(_DETECTOR_CACHE) >= 16:
            _DETECTOR_CACHE.clear()
        detector = MarkerDetector(K, dist, marker_length, dictionary)
        _DETECTOR_CACHE[key] = detector
    return detector


# --------------------------------------------------------------------------------------------
# Markers -> via-points in the robot base frame
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class MarkerViaPoints:
    """Via-points read from markers, in the robot base frame.

    Attributes:
        t: `(M,)` via times, seconds.
        position: `(M, 3)` metres; a row of NaN where the marker was not seen (NaN = free).
        quaternion: `(M, 4)` unit xyzw; a row of NaN where the marker was not seen.
        mask: `(M,)` bool, True where the via-point was observed.
        marker_ids: `(M,)` int64, the marker giving each via-point.
    """

    t: torch.Tensor
    position: torch.Tensor
    quaternion: torch.Tensor
    mask: torch.Tensor
    marker_ids: torch.Tensor

    def to_pose_via_points(self):
        """The same via-points as a :class:`torchpwlfd.PoseViaPoints` (NaN rows stay free).

        Raises:
            ImportError: this installation has no ``torchpwlfd.pose``.
        """
        if importlib.util.find_spec("torchpwlfd.pose") is None:
            raise ImportError("torchpwlfd.pose (PoseViaPoints) is not available in this installation")
        from torchpwlfd.pose import PoseViaPoints

        return PoseViaPoints(t=self.t, position=self.position, quaternion=self.quaternion)


class MarkerViaPointMapper:
    """Turn marker observations in the camera frame into pose via-points in the robot base frame.

    Via-point ``i`` is given by marker ``marker_ids[i]`` at time ``t[i]``. Its pose is

        T_base_via = T_base_camera @ T_camera_marker @ T_marker_via

    with ``T_base_camera`` the known extrinsic and ``T_marker_via`` a fixed offset (identity by
    default; e.g. a 180 degree turn about x so the tool's z axis points into the marker, and a
    stand-off along it).

    Args:
        marker_ids: `(M,)` marker id per via-point (an id may serve several via-points).
        t: `(M,)` via times, seconds.
        camera_pose: pose of the camera in the robot base frame, ``T_base_camera``: a `(4, 4)`
            transform or ``(position (3,) m, quaternion (4,) xyzw)``.
        marker_to_via: ``T_marker_via``, one `(4, 4)` / pair for all via-points or `(M, 4, 4)` /
            ``(position (M, 3), quaternion (M, 4))`` one per via-point; ``None`` = identity.

    Raises:
        TypeError / ValueError: non-integer or negative ids, lengths that do not agree, non-rigid
            transforms, non-finite times.
    """

    def __init__(self, marker_ids: Sequence[int], t: Any, camera_pose: Any, marker_to_via: Any = None):
        ids = np.asarray(marker_ids)
        if ids.ndim != 1 or ids.size == 0:
            raise ValueError(f"marker_ids must be a non-empty 1-D sequence of ints, got shape {ids.shape}")
        if ids.dtype.kind not in "iu":
            raise TypeError(f"marker_ids must be integers, got dtype {ids.dtype}")
        if (ids < 0).any():
            raise ValueError("marker_ids must be non-negative")
        self.marker_ids = torch.from_numpy(ids.astype(np.int64))  # a new array, on the CPU as numpy's
        t = as_float_tensor(t, "t", dtype=torch.float64).reshape(-1)
        if t.numel() != ids.size:
            raise ValueError(f"t has {t.numel()} via times but marker_ids has {ids.size} ids")
        self.t = t.clone()
        rotation, translation = as_rigid_transforms(camera_pose, "camera_pose")
        if rotation.shape[0] != 1:
            raise ValueError("camera_pose must be a single transform")
        self.camera_rotation, self.camera_position = rotation[0], translation[0]
        m = ids.size
        if marker_to_via is None:
            offset_rotation = torch.eye(3, dtype=torch.float64, device=rotation.device).expand(m, 3, 3).clone()
            offset_translation = translation.new_zeros(m, 3)
        else:
            offset_rotation, offset_translation = as_rigid_transforms(marker_to_via, "marker_to_via")
            if offset_rotation.shape[0] == 1:
                offset_rotation = offset_rotation.expand(m, 3, 3).clone()
                offset_translation = offset_translation.expand(m, 3).clone()
            elif offset_rotation.shape[0] != m:
                raise ValueError(
                    f"marker_to_via must be one transform or one per via-point ({m}), got {offset_rotation.shape[0]}"
                )
        self.offset_rotation, self.offset_translation = offset_rotation, offset_translation

    @property
    def n_points(self) -> int:
        return int(self.marker_ids.numel())

    def camera_to_base(self, position: torch.Tensor, rotation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Camera-frame poses ``(position (..., 3), rotation (..., 3, 3))`` -> base frame (new tensors)."""
        return (
            position @ self.camera_rotation.T + self.camera_position,
            self.camera_rotation @ rotation,
        )

    def __call__(self, observations: Sequence[Any]) -> MarkerViaPoints:
        """Map one frame's observations to via-points.

        Args:
            observations: :class:`MarkerObservation` objects or ``(id, position (3,), quaternion
                (4,))`` triples in the camera frame. Ids not in ``marker_ids`` are ignored; an id
                seen twice uses the observation with the lower reprojection error (or the first).
                An observation holding NaN is treated as not seen.

        Returns:
            :class:`MarkerViaPoints` with NaN rows and ``mask`` False for markers not seen.
        """
        m = self.n_points
        by_id: dict[int, tuple[torch.Tensor, torch.Tensor, float]] = {}
        for index, observation in enumerate(observations):
            try:
                marker_id, position, quaternion = tuple(observation)[:3]
            except (TypeError, ValueError):
                raise TypeError(
                    f"observations[{index}] must be a MarkerObservation or an (id, position, quaternion) triple"
                ) from None
            position = as_float_tensor(position, f"observations[{index}].position", dtype=torch.float64, allow_nan=True).reshape(-1)
            quaternion = as_float_tensor(quaternion, f"observations[{index}].quaternion", dtype=torch.float64, allow_nan=True).reshape(-1)
            if position.numel() != 3 or quaternion.numel() != 4:
                raise ValueError(f"observations[{index}] must have a (3,) position and a (4,) quaternion")
            if torch.isnan(position).any() or torch.isnan(quaternion).any():
                logger.debug("marker %s observation holds NaN; treated as not seen", marker_id)
                continue
            quaternion = check_unit_quaternion(quaternion, f"observations[{index}].quaternion")
            error = float(getattr(observation, "reprojection_error", 0.0))
            key = int(marker_id)
            if key in by_id and by_id[key][2] <= error:
                continue
            by_id[key] = (position, quaternion, error)

        mask = torch.tensor([int(i) in by_id for i in self.marker_ids.tolist()], dtype=torch.bool, device=self.marker_ids.device)
        position = self.camera_position.new_full((m, 3), float("nan"))
        quaternion = self.camera_position.new_full((m, 4), float("nan"))
        if mask.any():
            seen = torch.nonzero(mask).reshape(-1)
            marker_position = torch.stack([by_id[int(self.marker_ids[i])][0] for i in seen.tolist()])
            marker_rotation = quaternion_to_matrix(torch.stack([by_id[int(self.marker_ids[i])][1] for i in seen.tolist()]))
            base_position, base_rotation = self.camera_to_base(marker_position, marker_rotation)
            # T_base_via = T_base_marker @ T_marker_via
            via_position = base_position + (base_rotation @ self.offset_translation[seen].unsqueeze(-1)).squeeze(-1)
            via_rotation = base_rotation @ self.offset_rotation[seen]
            position[seen] = via_position
            quaternion[seen] = matrix_to_quaternion(via_rotation)
        return MarkerViaPoints(
            t=self.t.clone(), position=position, quaternion=quaternion, mask=mask, marker_ids=self.marker_ids.clone()
        )

    def marker_poses_in_camera(self, position: Any, quaternion: Any) -> tuple[torch.Tensor, torch.Tensor]:
        """Inverse map for simulation: via poses in the base frame -> marker poses in the camera frame.

        Args:
            position: `(M, 3)` via positions in the base frame, metres.
            quaternion: `(M, 4)` via orientations, unit xyzw.

        Returns:
            ``(position (M, 3), quaternion (M, 4))`` of ``T_camera_marker = T_base_camera^-1
            T_base_via T_marker_via^-1``, the poses at which to render the markers.
        """
        p = as_float_tensor(position, "position", dtype=torch.float64)
        q = as_float_tensor(quaternion, "quaternion", dtype=torch.float64)
        check_last_dim(p, "position", 3)
        q = check_unit_quaternion(q, "quaternion")
        if p.shape != (self.n_points, 3) or q.shape != (self.n_points, 4):
            raise ValueError(f"position and quaternion must be ({self.n_points}, 3) and ({self.n_points}, 4)")
        via_rotation = quaternion_to_matrix(q)
        marker_rotation = via_rotation @ self.offset_rotation.transpose(-1, -2)
        marker_position = p - (marker_rotation @ self.offset_translation.unsqueeze(-1)).squeeze(-1)
        camera_rotation_inv = self.camera_rotation.T
        cam_position = (marker_position - self.camera_position) @ camera_rotation_inv.T
        cam_rotation = camera_rotation_inv @ marker_rotation
        return cam_position, matrix_to_quaternion(cam_rotation)

    def __repr__(self) -> str:
        return f"MarkerViaPointMapper(marker_ids={self.marker_ids.tolist()}, t={self.t.tolist()})"

