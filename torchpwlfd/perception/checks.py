"""Input checks shared by the perception modules: intrinsics, marker length, images, rigid transforms.

OpenCV is imported on first use (:func:`_cv2`); frames and conventions are those of
:mod:`torchpwlfd.perception.aruco`.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from torchpwlfd._validation import as_float_tensor, check_last_dim, check_unit_quaternion
from torchpwlfd.orientation import quaternion_to_matrix

__all__ = ["as_rigid_transforms", "check_camera", "check_marker_length", "as_gray_image"]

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

