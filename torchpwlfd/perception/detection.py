"""ArUco detection and marker pose in the camera frame (OpenCV, imported on first use).

Frames, conventions and the measured accuracy: :mod:`torchpwlfd.perception.aruco`.
"""

from __future__ import annotations

import functools
import logging
from dataclasses import dataclass
from typing import Any, Iterator, Sequence

import numpy as np
import torch

from torchpwlfd.orientation import matrix_to_quaternion, quaternion_to_matrix
from torchpwlfd.perception.checks import _cv2, as_gray_image, check_camera, check_marker_length

__all__ = ["MarkerObservation", "MarkerDetector", "detect_markers", "marker_dictionary"]

logger = logging.getLogger(__name__)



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


def _cached_detector(image, camera_matrix, dist_coeffs, marker_length, dictionary) -> MarkerDetector:
    K, dist = check_camera(camera_matrix, dist_coeffs)
    return _detector_for(K.tobytes(), dist.tobytes(), check_marker_length(marker_length), dictionary)


@functools.lru_cache(maxsize=16)
def _detector_for(K_bytes: bytes, dist_bytes: bytes, marker_length: float, dictionary: str) -> MarkerDetector:
    """The :class:`MarkerDetector` of one camera, marker size and dictionary, built once: keyed by
    the float64 bytes of the checked intrinsics (so equal cameras share it, bit for bit)."""
    K = np.frombuffer(K_bytes, dtype=np.float64).reshape(3, 3).copy()
    dist = np.frombuffer(dist_bytes, dtype=np.float64).copy()
    return MarkerDetector(K, dist, marker_length, dictionary)
