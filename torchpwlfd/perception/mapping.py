"""Marker poses in the camera frame -> pose via-points in the robot base frame.

Frames and conventions: :mod:`torchpwlfd.perception.aruco`.
"""

from __future__ import annotations

import importlib.util
import logging
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
import torch

from torchpwlfd._validation import as_float_tensor, check_last_dim, check_unit_quaternion
from torchpwlfd.orientation import matrix_to_quaternion, quaternion_to_matrix
from torchpwlfd.perception.checks import as_rigid_transforms

__all__ = ["MarkerViaPoints", "MarkerViaPointMapper"]

logger = logging.getLogger(__name__)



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

