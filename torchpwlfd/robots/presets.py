"""Arm presets beside :class:`~torchpwlfd.robots.IIWA`: the Franka Panda and the paper's ADAM robot.

| preset | URDF | chain | joints |
| ``IIWA()`` | pybullet_data ``kuka_iiwa/model.urdf`` | ``lbr_iiwa_link_0`` -> ``lbr_iiwa_link_7`` | 7 revolute |
| ``panda()`` | pybullet_data ``franka_panda/panda.urdf`` | ``panda_link0`` -> ``panda_grasptarget`` | 7 revolute |
| ``adam(arm)`` | the authors' ``robotDummy.urdf`` (not shipped) | ``rb1_base_footprint`` -> ``{L,R}_dummy_link`` | 6 revolute (UR3) |
"""

from __future__ import annotations

import os
from typing import Any, Mapping

import torch

from torchpwlfd.robots.arm import Arm
from torchpwlfd.robots.iiwa import IIWA, pybullet_data_path

__all__ = ["panda", "adam", "panda_urdf_path", "PRESETS", "PANDA_REST", "ADAM_TOOL_LINKS"]

# The Panda's "ready" posture (Franka's documentation): elbow up, hand pointing down.
PANDA_REST = (0.0, -0.785398163397, 0.0, -2.35619449019, 0.0, 1.57079632679, 0.785398163397)
ADAM_TOOL_LINKS = {"left": "L_dummy_link", "right": "R_dummy_link"}
ADAM_SOURCE = (
    "the ADAM model (robotDummy.urdf of the pathwise-conditioning paper's authors) cannot ship with "
    "torchpwlfd (it has no stated licence); pass urdf_path= the path of your copy of robotDummy.urdf "
    "(its meshes are not needed)"
)


def panda_urdf_path() -> str:
    """Path of ``pybullet_data``'s ``franka_panda/panda.urdf``.

    Raises:
        ImportError: ``pybullet`` (which provides ``pybullet_data``) is not installed.
    """
    return pybullet_data_path("franka_panda", "panda.urdf")


def panda(
    base_position: Any = None,
    base_quaternion: Any = None,
    tool_position: Any = None,
    tool_quaternion: Any = None,
    *,
    urdf_path: str | os.PathLike | None = None,
    rest_posture: Any = PANDA_REST,
    dtype: torch.dtype = torch.float64,
) -> Arm:
    """The Franka Emika Panda of ``pybullet_data``: 7 joints from ``panda_link0`` to ``panda_grasptarget``
    (the point between the fingertips, 0.105 m beyond the hand flange).

    Args:
        base_position, base_quaternion: `(3,)` m, `(4,)` xyzw world pose of ``panda_link0``.
        tool_position, tool_quaternion: further offset from ``panda_grasptarget``.
        urdf_path: default :func:`panda_urdf_path`.
        rest_posture: `(7,)` target of the null-space pull; default Franka's ready posture.
        dtype: dtype of the buffers.

    Returns:
        An :class:`~torchpwlfd.robots.Arm` (the fingers are not part of the chain; PyBullet holds them closed).
    """
    return Arm.from_urdf(
        urdf_path if urdf_path is not None else panda_urdf_path(),
        "panda_grasptarget",
        base_position=base_position,
        base_quaternion=base_quaternion,
        tool_position=tool_position,
        tool_quaternion=tool_quaternion,
        rest_posture=rest_posture,
        dtype=dtype,
    )


def adam(
    arm: str = "right",
    urdf_path: str | os.PathLike | None = None,
    *,
    base_position: Any = None,
    base_quaternion: Any = None,
    tool_position: Any = None,
    tool_quaternion: Any = None,
    package_dirs: Mapping[str, str | os.PathLike] | None = None,
    dtype: torch.dtype = torch.float64,
) -> Arm:
    """One UR3 arm of ADAM (a Robotnik RB-1 base with a torso and two UR3 arms), the paper's second robot.

    The chain runs from the fixed base ``rb1_base_footprint`` through the torso to the hand's
    reference point (``L_dummy_link`` / ``R_dummy_link``): six revolute joints
    ``rb1_{left,right}_arm_*``. The model ships without mesh files; kinematics does not need them and
    PyBullet drops them (pass ``package_dirs`` where you have the packages).

    Args:
        arm: ``"left"`` or ``"right"``.
        urdf_path: the ``robotDummy.urdf`` file (required: it cannot ship with the package).
        base_position, base_quaternion: world pose of ``rb1_base_footprint`` (default the origin).
        tool_position, tool_quaternion: offset from the dummy link.
        package_dirs: ``{package: directory}`` for ``package://`` meshes
            (``rb1_base_description``, ``ur_description``, ``inspire_hands``, ``robotnik_sensors``).
        dtype: dtype of the buffers.

    Returns:
        An :class:`~torchpwlfd.robots.Arm` with 6 joints.

    Raises:
        ValueError: ``arm`` not "left"/"right"; ``urdf_path`` missing (the message says where to get it)
            or not the ADAM model.
    """
    if arm not in ADAM_TOOL_LINKS:
        raise ValueError(f"arm must be 'left' or 'right', got {arm!r}")
    if urdf_path is None:
        raise ValueError(f"urdf_path is required: {ADAM_SOURCE}")
    result = Arm.from_urdf(
        urdf_path,
        ADAM_TOOL_LINKS[arm],
        base_position=base_position,
        base_quaternion=base_quaternion,
        tool_position=tool_position,
        tool_quaternion=tool_quaternion,
        package_dirs=package_dirs,
        dtype=dtype,
    )
    prefix = f"rb1_{arm}_arm_"
    if result.n_joints != 6 or not all(name.startswith(prefix) for name in result.joint_names):
        raise ValueError(f"urdf_path: expected the six {prefix}* joints of ADAM, got {result.joint_names}")
    return result


# Name -> constructor, for benchmarks and the CLI (ADAM needs its urdf_path).
PRESETS = {"iiwa": IIWA, "panda": panda, "adam": adam}
