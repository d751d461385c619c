"""Robots: the KUKA LBR iiwa 7 (pytorch-kinematics chain from pybullet_data's URDF), batched IK.

Loaded on first access of ``torchpwlfd.robots`` (pytorch-kinematics imports matplotlib at import
time, which ``import torchpwlfd`` must not pay for).
"""

from torchpwlfd.robots.iiwa import IIWA, IKResult, default_urdf_path

__all__ = ["IIWA", "IKResult", "default_urdf_path"]
