"""Perception: ArUco markers as via-points (OpenCV, imported on first use).

- :func:`detect_markers` / :class:`MarkerDetector`: ArUco detection with sub-pixel corners and
  marker pose by ``solvePnP`` (``SOLVEPNP_IPPE_SQUARE``), in the camera frame.
- :class:`MarkerViaPointMapper`: marker poses -> pose via-points in the robot base frame through
  a known camera extrinsic, marker id -> via-point assignment and a fixed marker-to-via offset.
- :func:`render_markers`: synthetic camera images of markers at known poses, for tests and demos.
"""

from torchpwlfd.perception.aruco import (
    MarkerDetector,
    MarkerObservation,
    MarkerViaPointMapper,
    MarkerViaPoints,
    detect_markers,
    marker_dictionary,
)
from torchpwlfd.perception.synthetic import camera_matrix_from_fov, render_markers

__all__ = [
    "detect_markers",
    "MarkerDetector",
    "MarkerObservation",
    "MarkerViaPointMapper",
    "MarkerViaPoints",
    "marker_dictionary",
    "render_markers",
    "camera_matrix_from_fov",
]
