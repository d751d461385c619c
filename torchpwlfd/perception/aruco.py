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

The code lives in :mod:`~torchpwlfd.perception.checks` (input checks),
:mod:`~torchpwlfd.perception.detection` (detection and marker pose) and
:mod:`~torchpwlfd.perception.mapping` (markers -> via-points); this module re-exports it.
"""

from torchpwlfd.perception.checks import as_gray_image, as_rigid_transforms, check_camera, check_marker_length
from torchpwlfd.perception.detection import MarkerDetector, MarkerObservation, detect_markers, marker_dictionary
from torchpwlfd.perception.mapping import MarkerViaPointMapper, MarkerViaPoints

__all__ = [
    "MarkerObservation",
    "MarkerDetector",
    "detect_markers",
    "marker_dictionary",
    "MarkerViaPointMapper",
    "MarkerViaPoints",
    "as_rigid_transforms",
    "check_camera",
    "check_marker_length",
    "as_gray_image",
]
