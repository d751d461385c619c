"""KUKA LBR iiwa 7: the :class:`~torchpwlfd.robots.Arm` preset of ``pybullet_data``'s ``kuka_iiwa/model.urdf``.

The chain is built from the very file :mod:`torchpwlfd.sim` loads into PyBullet, so the two sides
agree to machine precision. The end effector is the frame of ``lbr_iiwa_link_7`` (the flange),
optionally moved by a fixed tool offset; the robot's base frame (the URDF's ``lbr_iiwa_link_0``)
may sit anywhere in the world.
"""

from __future__ import annotations

import os
from typing import Any

import torch

from torchpwlfd.robots.arm import Arm
from torchpwlfd.robots.ik import IKResult

__all__ = ["IIWA", "IKResult", "default_urdf_path", "pybullet_data_path"]

END_EFFECTOR_LINK = "lbr_iiwa_link_7"
N_JOINTS = 7


def pybullet_data_path(*parts: str) -> str:
    """A path inside ``pybullet_data`` (ships with the ``pybullet`` wheel).

    Raises:
        ImportError: ``pybullet`` (which provides ``pybullet_data``) is not installed.
    """
    try:
        import pybullet_data
    except ImportError as error:  # pragma: no cover - depends on the environment
        raise ImportError(
            "the preset URDFs come from pybullet_data, which ships with pybullet: pip install 'torchpwlfd[sim]'"
        ) from error
    return os.path.join(pybullet_data.getDataPath(), *parts)


def default_urdf_path() -> str:
    """Path of ``pybullet_data``'s ``kuka_iiwa/model.urdf``.

    Raises:
        ImportError: ``pybullet`` (which provides ``pybullet_data``) is not installed.
    """
    return pybullet_data_path("kuka_iiwa", "model.urdf")


class IIWA(Arm):
    """The KUKA LBR iiwa 7 of ``pybullet_data`` (``kuka_iiwa/model.urdf``), end effector ``lbr_iiwa_link_7``.

    An :class:`~torchpwlfd.robots.Arm` with seven revolute joints; everything of ``Arm`` applies.

    Args:
        base_position: `(3,)` position (m) of the robot's base frame (``lbr_iiwa_link_0``) in the
            world; default the origin.
        base_quaternion: `(4,)` xyzw orientation of the base frame in the world; default identity.
        tool_position: `(3,)` position (m) of the tool frame in the ``lbr_iiwa_link_7`` frame;
            default zero (the flange).
        tool_quaternion: `(4,)` xyzw orientation of the tool frame in the link-7 frame; default identity.
        velocity_limit: `(7,)` joint velocity limits (rad/s) replacing the URDF's, which are
            10 rad/s for every joint in pybullet_data's model (a real iiwa 7 allows 1.7-3.1 rad/s).
        urdf_path: the URDF to load; default :func:`default_urdf_path`. It must contain the link
            ``lbr_iiwa_link_7`` with seven joints before it.
        dtype: dtype of the buffers (default float64).

    Raises:
        ValueError: bad shapes, NaN, or non-unit quaternions in the poses; a URDF without the
            7-joint chain.
    """

    def __init__(
        self,
        base_position: Any = None,
        base_quaternion: Any = None,
        tool_position: Any = None,
        tool_quaternion: Any = None,
        *,
        velocity_limit: Any = None,
        urdf_path: str | os.PathLike | None = None,
        dtype: torch.dtype = torch.float64,
    ):
        path = urdf_path if urdf_path is not None else default_urdf_path()
        super().__init__(
            path,
            END_EFFECTOR_LINK,
            base_position=base_position,
            base_quaternion=base_quaternion,
            tool_position=tool_position,
            tool_quaternion=tool_quaternion,
            velocity_limit=velocity_limit,
            dtype=dtype,
        )
        if self.n_joints != N_JOINTS:
            raise ValueError(f"urdf_path must describe a 7-joint arm up to {END_EFFECTOR_LINK}, got {self.joint_names}")

