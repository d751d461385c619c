"""Demonstrations: time-stamped samples of a movement.

``Demonstration`` holds positions (or any `D`-dimensional signal); ``PoseDemonstration`` holds
end-effector poses (position in metres and unit quaternion, **xyzw**). Both validate on
construction and keep their own copies, so the caller's arrays are never aliased or modified.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from torchpwlfd._validation import as_float_tensor, check_times, check_unit_quaternion


@dataclass(frozen=True, eq=False)
class Demonstration:
    """One demonstration: samples ``(t_j, y_j)``.

    Args:
        t: `(N,)` times in seconds, strictly increasing, finite.
        y: `(N, D)` samples (a `(N,)` vector is read as `D = 1`).
        names: optional names of the `D` output dimensions (e.g. the joint names of a joint-space
            recording, in the order of ``y``'s columns); kept as a tuple of strings, ``None``
            when the data has none.

    Raises:
        ValueError: NaN/Inf, unsorted or duplicate times, empty data, ``len(t) != len(y)``, or
            ``names`` whose length is not `D` or which repeat a name.
        TypeError: non-numeric input, or ``names`` that are not strings.
    """

    t: torch.Tensor
    y: torch.Tensor
    names: tuple[str, ...] | None = None

    def __init__(self, t: Any, y: Any, names: Any = None):
        y = as_float_tensor(y, "y")
        t = as_float_tensor(t, "t", dtype=y.dtype, device=y.device)
        check_times(t, "t")
        if y.dim() == 1:
            y = y.unsqueeze(-1)
        if y.dim() != 2:
            raise ValueError(f"y must have shape (N, D), got {tuple(y.shape)}")
        if y.shape[0] != t.shape[0]:
            raise ValueError(f"t and y must have the same length N, got t {t.shape[0]} and y {y.shape[0]}")
        if y.shape[1] == 0:
            raise ValueError("y must have at least one output dimension (D >= 1)")
        object.__setattr__(self, "t", t.detach().clone())
        object.__setattr__(self, "y", y.detach().clone())
        object.__setattr__(self, "names", _check_names(names, int(y.shape[1])))

    @property
    def n_samples(self) -> int:
        return int(self.t.shape[0])

    @property
    def dim(self) -> int:
        return int(self.y.shape[1])

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])

    def to(self, *args: Any, **kwargs: Any) -> "Demonstration":
        return Demonstration(self.t.to(*args, **kwargs), self.y.to(*args, **kwargs), names=self.names)

    def __repr__(self) -> str:
        named = "" if self.names is None else f", names={list(self.names)}"
        return (
            f"Demonstration(N={self.n_samples}, D={self.dim}, "
            f"t=[{float(self.t[0]):.3f}, {float(self.t[-1]):.3f}] s, dtype={self.y.dtype}{named})"
        )


def _check_names(names: Any, dim: int) -> tuple[str, ...] | None:
    if names is None:
        return None
    if isinstance(names, str) or not hasattr(names, "__iter__"):
        raise TypeError(f"names must be a sequence of strings (one per output dimension), got {names!r}")
    names = tuple(names)
    if not all(isinstance(name, str) for name in names):
        raise TypeError(f"names must be strings, got {names!r}")
    if len(names) != dim:
        raise ValueError(f"names must hold one name per output dimension (D = {dim}), got {len(names)}: {list(names)}")
    repeated = sorted({name for name in names if names.count(name) > 1})
    if repeated:
        raise ValueError(f"names repeats {', '.join(repr(n) for n in repeated)}")
    return names


@dataclass(frozen=True, eq=False)
class PoseDemonstration:
    """One demonstration of end-effector poses.

    Args:
        t: `(N,)` times in seconds, strictly increasing.
        position: `(N, 3)` metres.
        quaternion: `(N, 4)` unit quaternions, xyzw. Made sign-continuous on construction
            (``q_j`` is flipped where ``<q_j, q_{j-1}> < 0``), since ``q`` and ``-q`` are the same
            rotation and a jump between them would be learned as a full turn.

    Raises:
        ValueError: NaN/Inf, zero or non-unit quaternions (norm off by more than 1e-3), bad times,
            mismatched lengths.
    """

    t: torch.Tensor
    position: torch.Tensor
    quaternion: torch.Tensor

    def __init__(self, t: Any, position: Any, quaternion: Any):
        from torchpwlfd.orientation import make_sign_continuous

        position = as_float_tensor(position, "position")
        quaternion = as_float_tensor(quaternion, "quaternion", dtype=position.dtype, device=position.device)
        t = as_float_tensor(t, "t", dtype=position.dtype, device=position.device)
        check_times(t, "t")
        if position.dim() != 2 or position.shape[1] != 3:
            raise ValueError(f"position must have shape (N, 3), got {tuple(position.shape)}")
        if quaternion.dim() != 2 or quaternion.shape[1] != 4:
            raise ValueError(f"quaternion must have shape (N, 4) xyzw, got {tuple(quaternion.shape)}")
        if not (t.shape[0] == position.shape[0] == quaternion.shape[0]):
            raise ValueError(
                "t, position and quaternion must have the same length N, got "
                f"{t.shape[0]}, {position.shape[0]} and {quaternion.shape[0]}"
            )
        quaternion = make_sign_continuous(check_unit_quaternion(quaternion, "quaternion"))
        object.__setattr__(self, "t", t.detach().clone())
        object.__setattr__(self, "position", position.detach().clone())
        object.__setattr__(self, "quaternion", quaternion.detach().clone())

    @property
    def n_samples(self) -> int:
        return int(self.t.shape[0])

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])

    def positions(self) -> Demonstration:
        """The position part as a `D = 3` :class:`Demonstration`."""
        return Demonstration(self.t, self.position)

    def to(self, *args: Any, **kwargs: Any) -> "PoseDemonstration":
        return PoseDemonstration(
            self.t.to(*args, **kwargs), self.position.to(*args, **kwargs), self.quaternion.to(*args, **kwargs)
        )

    def __repr__(self) -> str:
        return (
            f"PoseDemonstration(N={self.n_samples}, t=[{float(self.t[0]):.3f}, {float(self.t[-1]):.3f}] s, "
            f"dtype={self.position.dtype})"
        )
