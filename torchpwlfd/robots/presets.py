"""Arm presets beside :class:`~torchpwlfd.robots.IIWA`: the Franka Panda and the paper's ADAM robot.

| preset | URDF | chain | joints |
| ``IIWA()`` | pybullet_data ``kuka_iiwa/model.urdf`` | ``lbr_iiwa_link_0`` -> ``lbr_iiwa_link_7`` | 7 revolute |
| ``panda()`` | pybullet_data ``franka_panda/panda.urdf`` | ``panda_link0`` -> ``panda_grasptarget`` | 7 revolute |
| ``adam(arm)`` | the authors' ``robotDummy.urdf`` (not shipped) | ``rb1_base_footprint`` -> ``{L,R}_dummy_link`` | 6 revolute (UR3) |

Placements for the shipped data (used by ``torchpwlfd demo`` and the benchmarks): the Panda's base
and tool frame for the iiwa recording (:data:`PANDA_BASE_POSITION`, :data:`PANDA_TOOL_QUATERNION`)
and ADAM's generated right-arm demonstration (:data:`ADAM_JOINT_WAYPOINTS`,
:func:`adam_demonstration`).
"""

from __future__ import annotations

import math
import os
from typing import Any, Mapping

import torch

from torchpwlfd.robots.arm import Arm
from torchpwlfd.robots.iiwa import IIWA, pybullet_data_path

__all__ = ["panda", "adam", "panda_urdf_path", "PRESETS", "PANDA_REST", "ADAM_TOOL_LINKS", "PANDA_BASE_POSITION",
           "PANDA_TOOL_QUATERNION", "ADAM_JOINT_WAYPOINTS", "ADAM_DEMO_DURATION_S", "ADAM_DEMO_RATE_HZ",
           "adam_demonstration"]

# The Panda's "ready" posture (Franka's documentation): elbow up, hand pointing down.
PANDA_REST = (0.0, -0.785398163397, 0.0, -2.35619449019, 0.0, 1.57079632679, 0.785398163397)
ADAM_TOOL_LINKS = {"left": "L_dummy_link", "right": "R_dummy_link"}
ADAM_SOURCE = (
    "the ADAM model (robotDummy.urdf of the pathwise-conditioning paper's authors) cannot ship with "
    "torchpwlfd (it has no stated licence); pass urdf_path= the path of your copy of robotDummy.urdf "
    "(its meshes are not needed)"
)

#: World position (m) of the Panda's base (``panda_link0``) for the shipped iiwa recording. The
#: recording was made with the iiwa's base at the origin; its tool moves from (0.58, 0.00, 0.47) to
#: (0.61, 0.53, 0.47), pointing down. Where the tool points down the Panda reaches less far than the
#: iiwa, so its base goes 0.5 m behind the middle of the recorded positions, (0.55, 0.26), and
#: sideways under it: both ends (and the goals moved by up to 0.1 m) lie about equally far inside
#: its reach, every adapted pose is IK-reachable (the demo checks it) and joints 1-6 stay within
#: 35-60 % of their ranges.
PANDA_BASE_POSITION = (0.05, 0.26, 0.0)

#: Tool frame of the Panda: ``panda_grasptarget`` turned by -90 degrees about its z axis (xyzw).
#: The recording's tool orientations are the iiwa flange's; with the hand's own frame they need
#: the Panda's last joint within 1 % of its lower limit (-2.90 rad), a turn that the via-poses'
#: goal turns push past it. Turned, joint 7 works in the middle of its range (28-48 %).
PANDA_TOOL_QUATERNION = (0.0, 0.0, -math.sqrt(0.5), math.sqrt(0.5))

#: ADAM's generated demonstration: joint waypoints (rad) of the right arm for
#: :func:`torchpwlfd.sim.minimum_jerk_path`, around the posture (-2.82, -1.48, 1.86, -1.88, -1.17,
#: 1.36): the hand 0.27 m in front of and 0.25 m below the shoulder, with a Jacobian far from
#: singular (smallest singular value 0.14, near the best of 20000 random right-arm postures). The
#: ends are 0.2-0.35 rad from it per joint, far inside the +-2 pi limits; the hand rises by about
#: 0.18 m, inside the UR3's 0.5 m reach, so moved and turned goals stay reachable.
ADAM_JOINT_WAYPOINTS = (
    (-3.17, -1.23, 1.56, -1.68, -0.92, 1.06),
    (-2.73, -1.555, 1.80, -1.79, -1.245, 1.465),
    (-2.47, -1.73, 2.16, -2.08, -1.42, 1.66),
)
ADAM_DEMO_DURATION_S = 6.0
ADAM_DEMO_RATE_HZ = 30.0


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


def adam_demonstration(arm: Arm) -> tuple[Any, torch.Tensor]:
    """A pose demonstration of ADAM's right hand: :func:`torchpwlfd.sim.minimum_jerk_path` through
    :data:`ADAM_JOINT_WAYPOINTS` over :data:`ADAM_DEMO_DURATION_S`, sampled at
    :data:`ADAM_DEMO_RATE_HZ`, through forward kinematics (float64, on the arm's device).

    Args:
        arm: ``adam(arm="right", ...)`` (any tool offset).

    Returns:
        The :class:`~torchpwlfd.PoseDemonstration` (m, xyzw) and its joint trajectory `(N, 6)` rad.

    Raises:
        TypeError: ``arm`` is not an :class:`~torchpwlfd.robots.Arm`.
        ValueError: ``arm`` has not 6 joints, or the generated motion leaves its joint limits.
    """
    # the minimum-jerk path is numpy and scipy only: importing torchpwlfd.sim loads no PyBullet
    from torchpwlfd.data.demonstration import PoseDemonstration
    from torchpwlfd.sim.recorder import minimum_jerk_path

    if not isinstance(arm, Arm):
        raise TypeError(f"arm must be a torchpwlfd.robots.Arm (ADAM's right arm), got {type(arm).__name__}")
    if arm.n_joints != len(ADAM_JOINT_WAYPOINTS[0]):
        raise ValueError(f"arm: expected ADAM's right arm (6 joints), got {arm.n_joints} joints")
    device, dtype = arm.joint_lower.device, torch.float64
    path = minimum_jerk_path(ADAM_JOINT_WAYPOINTS, ADAM_DEMO_DURATION_S)
    n = int(round(ADAM_DEMO_DURATION_S * ADAM_DEMO_RATE_HZ)) + 1
    t = torch.linspace(0.0, ADAM_DEMO_DURATION_S, n, dtype=dtype, device=device)
    q = torch.stack([torch.as_tensor(path(float(s)), dtype=dtype, device=device) for s in t])
    if not bool(arm.within_limits(q).all()):
        raise ValueError("ADAM_JOINT_WAYPOINTS: the generated joint motion leaves ADAM's joint limits")
    position, quaternion = arm.forward_kinematics(q)
    return PoseDemonstration(t, position, quaternion), q
