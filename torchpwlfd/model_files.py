"""The old path of :mod:`torchpwlfd.primitives.model_files`; it keeps working."""

from __future__ import annotations

from torchpwlfd.primitives.model_files import (
    GP_DERIVED,
    GP_PERSISTENT,
    GP_READABLE_VERSIONS,
    GP_VERSION,
    JOINT_VERSION,
    factorize,
    gp_extra_state,
    joint_state,
    load_gp,
    load_gp_state,
    load_joint,
    load_pose,
    load_pose_state,
    read,
    write,
)

__all__ = ["factorize", "read", "write", "gp_extra_state", "load_gp_state", "load_pose_state", "joint_state",
           "load_joint", "load_gp", "load_pose", "GP_VERSION", "GP_READABLE_VERSIONS", "JOINT_VERSION",
           "GP_PERSISTENT", "GP_DERIVED"]
