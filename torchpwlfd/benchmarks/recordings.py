"""Where the benchmarks find what cannot ship with the package: the larger robot recordings and
ADAM's model. Two environment variables name them; a section whose files are absent is skipped,
with a note in its result.

- ``$TORCHPWLFD_DATA`` (:data:`DATA_ENV`): a folder of recordings holding
  ``iiwa/obstacle_*.csv`` (iiwa tool-pose recordings, pose CSV) and
  ``joint/iiwa/joint_gaussian_{1,2,3}.csv`` (iiwa joint recordings at 100 Hz, no time column).
- ``$TORCHPWLFD_ADAM_URDF`` (:data:`ADAM_URDF_ENV`): ADAM's ``robotDummy.urdf`` (no stated
  licence, so it cannot ship).
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["DATA_ENV", "ADAM_URDF_ENV", "data_dir", "adam_urdf"]

DATA_ENV = "TORCHPWLFD_DATA"
ADAM_URDF_ENV = "TORCHPWLFD_ADAM_URDF"


def data_dir() -> Path | None:
    """The folder of recordings named by ``$TORCHPWLFD_DATA``; None where it is unset or not a folder."""
    value = os.environ.get(DATA_ENV)
    return Path(value) if value and Path(value).is_dir() else None


def adam_urdf(path: str | os.PathLike | None = None) -> Path | None:
    """ADAM's model: ``path``, else ``$TORCHPWLFD_ADAM_URDF``; None where neither is given."""
    for candidate in (path, os.environ.get(ADAM_URDF_ENV)):
        if candidate:
            return Path(candidate)
    return None
