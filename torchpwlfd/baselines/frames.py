"""Frames of reference (task parameters) and the interface every baseline shares.

A *frame* ``(A, b)`` is a coordinate system attached to an object of the task: ``b`` `(D,)` its
origin and ``A`` `(D, D)` its axes as columns, in world coordinates. A world point ``x`` has local
coordinates ``A^-1 (x - b)`` and a local point ``u`` is ``A u + b`` in the world. In the benchmark
a frame is a position plus a heading; its first axis is the direction of travel there (the
"U-shaped" frames of the paper: the start frame's entry direction, the end frame's exit direction).

Every task-parameterized method here implements :class:`TaskParameterizedMethod`:

    method.fit(positions, t, frames)       # (N, D) one demo, or (K, N, D) several, on times t (N,)
    trajectory = method.adapt(frames, t)   # new frames -> (T, D) the reproduced trajectory
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass
from typing import Any, ClassVar

import torch

from torchpwlfd._validation import as_float_tensor, check_times

__all__ = [
    "Frame",
    "as_frame",
    "as_frames",
    "rotation_matrix_2d",
    "gaussian_product",
    "endpoint_frames",
    "TaskParameterizedMethod",
]

_DTYPE = torch.float64


def rotation_matrix_2d(angle: Any) -> torch.Tensor:
    """Counter-clockwise rotation by ``angle`` radians: `(...)` -> `(..., 2, 2)`."""
    angle = as_float_tensor(angle, "angle", dtype=_DTYPE)
    c, s = torch.cos(angle), torch.sin(angle)
    return torch.stack([torch.stack([c, -s], -1), torch.stack([s, c], -1)], -2)


@dataclass(frozen=True, eq=False)
class Frame:
    """A frame of reference ``(A, b)`` (a task parameter of TP-GMM / TP-ProMP / TP-GPR).

    Args:
        origin: `(D,)` the frame's origin ``b`` in world coordinates (units of the data).
        rotation: `(D, D)` the frame's axes ``A`` as columns, or, for ``D = 2``, a float angle in
            radians (counter-clockwise from the world x axis). Any invertible matrix is accepted
            (task-parameterized models allow scaled or sheared frames); the benchmark uses
            rotations.

    Raises:
        ValueError: shapes that disagree, NaN/Inf, or a singular ``rotation``.
        TypeError: non-numeric input.
    """

    origin: torch.Tensor
    rotation: torch.Tensor

    def __init__(self, origin: Any, rotation: Any):
        origin = as_float_tensor(origin, "origin", dtype=_DTYPE).detach().clone()
        if origin.dim() != 1 or origin.numel() == 0:
            raise ValueError(f"origin must have shape (D,), got {tuple(origin.shape)}")
        matrix = as_float_tensor(rotation, "rotation", dtype=_DTYPE)
        if matrix.dim() == 0 or (matrix.dim() == 1 and matrix.numel() == 1):
            if origin.numel() != 2:
                raise ValueError(f"rotation given as an angle needs a 2-D origin, got D = {origin.numel()}")
            matrix = rotation_matrix_2d(matrix.reshape(()))
        d = origin.numel()
        if matrix.shape != (d, d):
            raise ValueError(f"rotation must have shape ({d}, {d}) or be an angle, got {tuple(matrix.shape)}")
        singular = torch.linalg.svdvals(matrix)
        if singular[-1] <= 1e-12 * max(float(singular[0]), 1e-300):
            raise ValueError("rotation must be an invertible matrix (its columns are the frame's axes)")
        object.__setattr__(self, "origin", origin)
        object.__setattr__(self, "rotation", matrix.detach().clone())

    @classmethod
    def from_direction(cls, origin: Any, direction: Any) -> "Frame":
        """2-D frame at ``origin`` `(2,)` whose first axis points along ``direction`` `(2,)`."""
        direction = as_float_tensor(direction, "direction", dtype=_DTYPE)
        if direction.shape != (2,):
            raise ValueError(f"direction must have shape (2,), got {tuple(direction.shape)}")
        if float(direction.norm()) == 0.0:
            raise ValueError("direction must be non-zero")
        return cls(origin, torch.atan2(direction[1], direction[0]))

    @property
    def dim(self) -> int:
        return int(self.origin.numel())

    @property
    def direction(self) -> torch.Tensor:
        """`(D,)` the unit first axis: the direction of travel the frame prescribes."""
        axis = self.rotation[:, 0]
        return axis / axis.norm()

    @property
    def angle(self) -> float:
        """Heading of the first axis in radians (2-D frames only)."""
        if self.dim != 2:
            raise ValueError("angle is defined for 2-D frames only")
        return math.atan2(float(self.rotation[1, 0]), float(self.rotation[0, 0]))

    def to_local(self, x: torch.Tensor) -> torch.Tensor:
        """World points `(..., D)` -> local coordinates ``A^-1 (x - b)`` `(..., D)`."""
        return torch.linalg.solve(self.rotation, (x - self.origin).unsqueeze(-1)).squeeze(-1)

    def to_global(self, u: torch.Tensor) -> torch.Tensor:
        """Local coordinates `(..., D)` -> world points ``A u + b`` `(..., D)`."""
        return u @ self.rotation.T + self.origin

    def moved(self, offset: Any = None, angle: float = 0.0) -> "Frame":
        """This frame translated by ``offset`` `(D,)` and turned by ``angle`` radians about its
        own origin (2-D only for a non-zero angle)."""
        origin = self.origin if offset is None else self.origin + as_float_tensor(offset, "offset", dtype=_DTYPE)
        rotation = self.rotation
        if angle != 0.0:
            if self.dim != 2:
                raise ValueError("angle is defined for 2-D frames only")
            rotation = rotation_matrix_2d(rotation.new_tensor(float(angle))) @ rotation
        return Frame(origin, rotation)

    def __repr__(self) -> str:
        origin = ", ".join(f"{float(v):.4g}" for v in self.origin)
        if self.dim == 2:
            return f"Frame(origin=({origin}), angle={self.angle:.4f} rad)"
        return f"Frame(origin=({origin}), D={self.dim})"


def as_frame(value: Any, name: str = "frame") -> Frame:
    """A :class:`Frame`, or a pair ``(origin, rotation_or_angle)`` made into one."""
    if isinstance(value, Frame):
        return value
    if isinstance(value, (tuple, list)) and len(value) == 2:
        try:
            return Frame(value[0], value[1])
        except (TypeError, ValueError) as error:
            raise type(error)(f"{name}: {error}") from None
    raise TypeError(f"{name} must be a Frame or a pair (origin, rotation or angle), got {type(value).__name__}")


def as_frames(frames: Any, name: str = "frames") -> list[Frame]:
    """A non-empty sequence of frames (see :func:`as_frame`) as a list of :class:`Frame`."""
    if isinstance(frames, Frame) or not isinstance(frames, (tuple, list)) or len(frames) == 0:
        raise TypeError(f"{name} must be a non-empty sequence of frames, got {type(frames).__name__}")
    result = [as_frame(f, f"{name}[{i}]") for i, f in enumerate(frames)]
    if len({f.dim for f in result}) != 1:
        raise ValueError(f"{name} must all have the same dimension, got {[f.dim for f in result]}")
    return result


def gaussian_product(means: torch.Tensor, covariances: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Product of `P` Gaussians (renormalised), batched.

    ``Sigma = (sum_j Sigma_j^-1)^-1``, ``mu = Sigma sum_j Sigma_j^-1 mu_j``.

    Args:
        means: `(P, *batch, E)`.
        covariances: `(P, *batch, E, E)` symmetric positive definite (for `P = 1` they are
            returned as they are, singular or not).

    Returns:
        ``(mean, covariance)``: `(*batch, E)` and `(*batch, E, E)`.
    """
    if means.shape[0] == 1:  # the product of one Gaussian is itself (it may be singular)
        return means[0], covariances[0]
    precisions = torch.cholesky_inverse(torch.linalg.cholesky(covariances))
    precision = precisions.sum(0)
    information = (precisions @ means.unsqueeze(-1)).sum(0)
    chol = torch.linalg.cholesky(precision)
    covariance = torch.cholesky_inverse(chol)
    covariance = 0.5 * (covariance + covariance.transpose(-1, -2))
    mean = torch.cholesky_solve(information, chol).squeeze(-1)
    return mean, covariance


def endpoint_frames(positions: Any, fraction: float = 0.02) -> tuple[Frame, Frame]:
    """The U-shaped frames of a 2-D path: at its first point heading along its initial direction,
    and at its last point heading along its final direction (both measured as chords over
    ``fraction`` of the arc length, see :mod:`torchpwlfd.metrics`).

    Args:
        positions: `(N, 2)` the path.
        fraction: arc-length share of the direction chords.

    Returns:
        ``(start_frame, end_frame)``.
    """
    from torchpwlfd.metrics import end_direction, start_direction

    path = as_float_tensor(positions, "positions", dtype=_DTYPE)
    if path.dim() != 2 or path.shape[1] != 2:
        raise ValueError(f"positions must have shape (N, 2), got {tuple(path.shape)}")
    start = Frame.from_direction(path[0], start_direction(path, fraction))
    end = Frame.from_direction(path[-1], end_direction(path, fraction))
    return start, end


class TaskParameterizedMethod(abc.ABC):
    """Learn from demonstrations observed together with their frames; reproduce in new frames.

    Subclasses implement :meth:`_fit` and :meth:`_adapt` on validated float64 tensors; the
    public :meth:`fit` / :meth:`adapt` check the input and keep the time range.
    """

    name: ClassVar[str] = "task-parameterized"

    def __init__(self) -> None:
        self._fitted = False
        self._dim = 0
        self._n_frames = 0
        self._t_range = (0.0, 1.0)

    def fit(self, positions: Any, t: Any, frames: Any) -> "TaskParameterizedMethod":
        """Learn from `K` demonstrations sampled on common times.

        Args:
            positions: `(N, D)` one demonstration or `(K, N, D)` several (units of the data).
            t: `(N,)` times in seconds, strictly increasing, shared by every demonstration.
            frames: for one demonstration a sequence of `P` frames (:class:`Frame` or
                ``(origin, rotation_or_angle)``); for several, `K` such sequences (same `P`).

        Returns:
            ``self``.

        Raises:
            ValueError: shapes that disagree, bad times, different frame counts.
            TypeError: non-numeric input or frames of the wrong kind.
        """
        y = as_float_tensor(positions, "positions", dtype=_DTYPE)
        if y.dim() == 2:
            y = y.unsqueeze(0)
            if not isinstance(frames, (tuple, list)):
                raise TypeError("frames must be a sequence of frames")
            frames = [frames]
        elif y.dim() != 3:
            raise ValueError(f"positions must have shape (N, D) or (K, N, D), got {tuple(y.shape)}")
        times = check_times(as_float_tensor(t, "t", dtype=_DTYPE), "t", min_length=2)
        if y.shape[1] != times.shape[0]:
            raise ValueError(f"positions has N = {y.shape[1]} samples but t has {times.shape[0]}")
        if not isinstance(frames, (tuple, list)) or len(frames) != y.shape[0]:
            raise ValueError(f"frames must hold one sequence of frames per demonstration (K = {y.shape[0]})")
        demo_frames = [as_frames(f, f"frames[{k}]") for k, f in enumerate(frames)]
        counts = {len(f) for f in demo_frames}
        if len(counts) != 1:
            raise ValueError(f"every demonstration must have the same number of frames, got {sorted(counts)}")
        dims = {f[0].dim for f in demo_frames}
        if dims != {y.shape[2]}:
            raise ValueError(f"frames have dimension {sorted(dims)} but positions have D = {y.shape[2]}")
        self._dim = int(y.shape[2])
        self._n_frames = counts.pop()
        self._t_range = (float(times[0]), float(times[-1]))
        self._fit(y, times, demo_frames)
        self._fitted = True
        return self

    def adapt(self, frames: Any, t: Any) -> torch.Tensor:
        """Reproduce the movement for new frames.

        Args:
            frames: `P` frames (as in :meth:`fit`), in the same order as in training.
            t: `(T,)` times in seconds at which to evaluate.

        Returns:
            `(T, D)` the reproduced trajectory (float64, units of the data).

        Raises:
            ValueError: before :meth:`fit`, or frames/times that do not match the training.
        """
        return self._adapt(*self._check_adapt(frames, t))

    def _check_adapt(self, frames: Any, t: Any) -> tuple[list[Frame], torch.Tensor]:
        if not self._fitted:
            raise ValueError(f"{type(self).__name__} must be fitted before adapt")
        new_frames = as_frames(frames, "frames")
        if len(new_frames) != self._n_frames or new_frames[0].dim != self._dim:
            raise ValueError(
                f"frames must be {self._n_frames} frames of dimension {self._dim}, "
                f"got {len(new_frames)} of dimension {new_frames[0].dim}"
            )
        times = as_float_tensor(t, "t", dtype=_DTYPE)
        if times.dim() != 1 or times.numel() == 0:
            raise ValueError(f"t must have shape (T,), got {tuple(times.shape)}")
        return new_frames, times

    @abc.abstractmethod
    def _fit(self, positions: torch.Tensor, t: torch.Tensor, frames: list[list[Frame]]) -> None:
        """``positions (K, N, D)``, ``t (N,)``, ``frames`` `K` lists of `P` frames."""

    @abc.abstractmethod
    def _adapt(self, frames: list[Frame], t: torch.Tensor) -> torch.Tensor:
        """``frames`` `P` frames, ``t (T,)`` -> `(T, D)`."""

    @staticmethod
    def _local_data(positions: torch.Tensor, frames: list[list[Frame]]) -> torch.Tensor:
        """`(P, K, N, D)` each demonstration in each of its frames' local coordinates."""
        n_frames = len(frames[0])
        return torch.stack(
            [torch.stack([frames[k][j].to_local(positions[k]) for k in range(positions.shape[0])]) for j in range(n_frames)]
        )

    def _phase(self, t: torch.Tensor) -> torch.Tensor:
        t0, t1 = self._t_range
        return (t - t0) / (t1 - t0)
