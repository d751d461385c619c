"""The demo's figures, now in :mod:`torchpwlfd.apps.demo.figures` (this path keeps working)."""

from torchpwlfd.apps.demo.figures import _DPI, _recolour, _samples_in_their_set_colour, _save, _u_frames  # noqa: F401
from torchpwlfd.apps.demo.figures import lasa_figures, robot_figures

__all__ = ["lasa_figures", "robot_figures"]
