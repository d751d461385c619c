"""Via-points: where (and how) an adapted trajectory must pass.

A via-point set has `M` times and, per time, any of: a value `y (D,)`, a direction of travel, a
full velocity. NaN marks what is free: a NaN coordinate of ``y`` leaves that coordinate free, a
NaN row of ``direction``/``velocity`` sets no derivative constraint. Sets of different sizes are
batched by padding with all-NaN rows (the padding constrains nothing).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from torchpwlfd._validation import all_finite, as_float_tensor


@dataclass(frozen=True, eq=False)
class ViaPoints:
    """`B` sets of `M` via-points for a `D`-dimensional primitive.

    Args:
        t: `(M,)` times shared by every set, or `(*B, M)` one row of times per set (seconds).
        y: `(*B, M, D)` values; NaN = that coordinate is free at that via-point.
        direction: `(*B, M, D)` prescribed direction of travel (any non-zero length; normalised).
            The velocity there becomes ``speed * direction / |direction|`` and the acceleration
            zero, so the path runs straight along it for a while. NaN rows: no constraint.
        velocity: `(*B, M, D)` prescribed velocity (units of ``y`` per second), acceleration left
            free unless ``zero_acceleration=True``. NaN entries: that coordinate's velocity is free. A via-point may not
            carry both a direction and a velocity.
        speed: speed along ``direction``: a float or `(*B, M)`; ``None`` lets the primitive choose
            a multiple (``speed_factor``, default 2) of its mean speed over the demonstration.
        noise: observation noise variance of the values, a float or `(*B, M, D)` (0 = exact).
        zero_acceleration: constrain the acceleration to zero at via-points with a derivative
            constraint; default True for ``direction``, False for ``velocity``.

    Raises:
        ValueError: Inf anywhere, NaN times, shapes that do not agree, zero directions, negative
            noise, a via-point with both direction and velocity, or nothing given at all.
    """

    t: torch.Tensor
    y: torch.Tensor | None = None
    direction: torch.Tensor | None = None
    velocity: torch.Tensor | None = None
    speed: torch.Tensor | None = None
    noise: torch.Tensor | None = None
    zero_acceleration: bool | None = None

    def __init__(
        self,
        t: Any,
        y: Any = None,
        direction: Any = None,
        velocity: Any = None,
        speed: Any = None,
        noise: Any = None,
        zero_acceleration: bool | None = None,
    ):
        if y is None and direction is None and velocity is None:
            raise ValueError("ViaPoints needs at least one of y, direction or velocity")
        fields, shape, kw, complete = _check_fields(y, direction, velocity)
        batch_shape, m = shape[:-2], shape[-2]
        t = _check_times(t, batch_shape, m, kw)
        _check_derivatives(fields["direction"], fields["velocity"])
        speed = _check_speed(speed, batch_shape, m, fields["direction"] is not None, kw)
        noise = _check_noise(noise, shape, kw)

        object.__setattr__(self, "t", t)
        object.__setattr__(self, "y", fields["y"])
        object.__setattr__(self, "direction", fields["direction"])
        object.__setattr__(self, "velocity", fields["velocity"])
        object.__setattr__(self, "speed", speed)
        object.__setattr__(self, "noise", noise)
        object.__setattr__(self, "zero_acceleration", zero_acceleration)
        # the fast path of adaptation needs to know, without another pass, that no value is free
        object.__setattr__(self, "_complete", complete)
        object.__setattr__(self, "_first", next(v for v in (self.y, self.direction, self.velocity) if v is not None))

    @property
    def batch_shape(self) -> torch.Size:
        return self._field.shape[:-2]

    @property
    def n_points(self) -> int:
        return int(self._field.shape[-2])

    @property
    def dim(self) -> int:
        return int(self._field.shape[-1])

    @property
    def dtype(self) -> torch.dtype:
        return self._field.dtype

    @property
    def device(self) -> torch.device:
        return self._field.device

    @property
    def _field(self) -> torch.Tensor:
        return self._first  # the first given of y, direction, velocity (set once, at construction)

    def to(self, *args: Any, **kwargs: Any) -> "ViaPoints":
        def move(x):
            return None if x is None else x.to(*args, **kwargs)

        return ViaPoints(
            move(self.t), move(self.y), move(self.direction), move(self.velocity),
            move(self.speed), move(self.noise), self.zero_acceleration,
        )

    def __repr__(self) -> str:
        parts = [f"B={tuple(self.batch_shape)}", f"M={self.n_points}", f"D={self.dim}"]
        for name in ("y", "direction", "velocity"):
            if getattr(self, name) is not None:
                parts.append(name)
        return "ViaPoints(" + ", ".join(parts) + ")"


def _check_fields(y: Any, direction: Any, velocity: Any) -> tuple[dict, torch.Size, dict, bool]:
    """Convert the value/derivative fields; return them with their common shape, dtype/device
    keywords and whether none has a NaN (free) entry."""
    kw: dict = {}
    fields: dict[str, torch.Tensor | None] = {}
    shape = None
    complete = True
    for name, value in (("y", y), ("direction", direction), ("velocity", velocity)):
        if value is None:
            fields[name] = None
            continue
        tensor = as_float_tensor(value, name, check=False, **kw)
        if not all_finite(tensor):
            if bool(torch.isinf(tensor).any()):
                raise ValueError(f"{name} contains Inf values")
            complete = False  # NaN: something is left free
        kw = dict(dtype=tensor.dtype, device=tensor.device)  # the first field sets dtype and device
        if tensor.dim() < 2:
            raise ValueError(f"{name} must have shape (*B, M, D), got {tuple(tensor.shape)}")
        if shape is None:
            shape = tensor.shape
        elif tensor.shape != shape:
            raise ValueError(
                f"{name} has shape {tuple(tensor.shape)} but the other via-point fields have {tuple(shape)}"
            )
        fields[name] = (tensor.detach() if tensor.requires_grad else tensor).clone()
    assert shape is not None
    m, d = shape[-2], shape[-1]
    if d == 0:
        raise ValueError("via-points must have at least one output dimension (D >= 1)")
    if m == 0:
        raise ValueError("y/direction/velocity hold no via-points (M = 0); give at least one, or NaN rows for none")
    return fields, shape, kw, complete


def _check_times(t: Any, batch_shape: torch.Size, m: int, kw: dict) -> torch.Tensor:
    """The via-point times as a detached `(M,)` or `(*B, M)` tensor."""
    t = as_float_tensor(t, "t", **kw)
    if t.dim() == 0:
        t = t.reshape(1)
    if t.shape[-1] != m:
        raise ValueError(f"t has {t.shape[-1]} via-point times but y/direction/velocity have M = {m}")
    if t.dim() > 1:
        try:
            if torch.broadcast_shapes(t.shape[:-1], batch_shape) != batch_shape:
                raise RuntimeError("t has batch dimensions the via-point fields lack")
        except RuntimeError:
            raise ValueError(
                f"t with shape {tuple(t.shape)} does not broadcast against the via-point batch {tuple(batch_shape)}"
            ) from None
        if t.shape[:-1] != batch_shape:
            t = t.expand(*batch_shape, m)
    return (t.detach() if t.requires_grad else t).clone()


def _check_derivatives(direction: torch.Tensor | None, velocity: torch.Tensor | None) -> None:
    if direction is not None:
        nan = torch.isnan(direction)
        if bool(nan.any()):
            if bool((nan.any(-1) & ~nan.all(-1)).any()):
                raise ValueError("direction rows must be all finite or all NaN; got a partly NaN row")
        # NaN rows have a NaN norm, which fails no comparison
        if bool((direction.norm(dim=-1) <= torch.finfo(direction.dtype).eps).any()):
            raise ValueError("direction has a zero-length row; give a non-zero direction or NaN for none")
    if direction is not None and velocity is not None:
        both = ~torch.isnan(direction[..., 0]) & ~torch.isnan(velocity).all(-1)
        if both.any():
            raise ValueError("a via-point may carry a direction or a velocity, not both")


def _check_speed(speed: Any, batch_shape: torch.Size, m: int, has_direction: bool, kw: dict) -> torch.Tensor | None:
    if speed is None:
        return None
    speed = as_float_tensor(speed, "speed", **kw)
    if (speed <= 0).any():
        raise ValueError("speed must be positive")
    try:
        speed = torch.broadcast_to(speed, (*batch_shape, m)).clone()
    except RuntimeError:
        raise ValueError(f"speed must broadcast to (*B, M) = {(*batch_shape, m)}, got {tuple(speed.shape)}") from None
    if not has_direction:
        raise ValueError("speed is given but no direction is")
    return speed


def _check_noise(noise: Any, shape: torch.Size, kw: dict) -> torch.Tensor | None:
    if noise is None:
        return None
    noise = as_float_tensor(noise, "noise", **kw)
    if (noise < 0).any():
        raise ValueError("noise must be non-negative (a variance)")
    try:
        return torch.broadcast_to(noise, shape).clone()
    except RuntimeError:
        raise ValueError(f"noise must broadcast to (*B, M, D) = {tuple(shape)}, got {tuple(noise.shape)}") from None
