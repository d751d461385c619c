"""Robots: any serial arm of a URDF (pytorch-kinematics), presets (iiwa, Panda, ADAM), one IK core
and the solver object configured once (:class:`IKSolver`).

Loaded on first access of ``torchpwlfd.robots`` (pytorch-kinematics imports matplotlib at import
time, which ``import torchpwlfd`` must not pay for).
"""

from torchpwlfd.robots.arm import Arm
from torchpwlfd.robots.iiwa import IIWA, IKResult, default_urdf_path
from torchpwlfd.robots.ik_solver import IKOptions, IKSolver
from torchpwlfd.robots.presets import PRESETS, adam, panda, panda_urdf_path

__all__ = ["Arm", "IIWA", "IKOptions", "IKResult", "IKSolver", "PRESETS", "adam", "default_urdf_path", "panda", "panda_urdf_path"]
