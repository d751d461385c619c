"""Input checks shared by every public entry point.

Each check raises ``ValueError`` or ``TypeError`` whose message starts with the argument's name,
so a user sees at once which input was wrong and how. None of them modifies the caller's tensor:
conversions return new tensors (``torch.as_tensor`` may share memory, so nothing downstream writes
into what these functions return without cloning first).
"""

from __future__ import annotations

import math
import os
import sys
import warnings
from contextlib import contextmanager
from typing import Any, Iterator, Sequence

import numpy as np
import torch

_FLOAT_DTYPES = (torch.float64, torch.float32)


def as_float_tensor(
    value: Any,
    name: str,
    *,
    dtype: torch.dtype | None = None,
    device: torch.device | str | None = None,
    allow_nan: bool = False,
    check: bool = True,
) -> torch.Tensor:
    """Convert ``value`` to a floating tensor and check it is finite.

    Integer and boolean inputs are promoted to float64 (or ``dtype``). float16/bfloat16 are
    promoted to float32 with no loss; anything else non-floating raises ``TypeError``.

    Args:
        value: tensor, numpy array, or nested sequence of numbers.
        name: the argument's name, used in error messages.
        dtype: target dtype; default keeps float64/float32 and promotes the rest to float64.
        device: target device; default keeps the tensor's device (CPU for non-tensors).
        allow_nan: NaN entries are allowed (they mean "free" in via-points); Inf never is.
        check: False converts only: the caller checks the values itself.

    Returns:
        A floating tensor (possibly sharing memory with ``value``; never write into it).

    Raises:
        TypeError: ``value`` is not numeric (complex, strings, objects).
        ValueError: ``value`` holds Inf, or NaN while ``allow_nan`` is False.
    """
    if type(value) is torch.Tensor and value.dtype in _FLOAT_DTYPES and dtype in (None, value.dtype) \
            and not value.is_meta and (device is None or (isinstance(device, torch.device) and device == value.device)):
        # the common case, a float tensor kept as it is: no conversion to decide
        if not check or all_finite(value):
            return value
        tensor = value
    elif isinstance(value, torch.Tensor):
        tensor = value
    else:
        try:
            array = np.asarray(value)
        except Exception as error:  # ragged lists and the like
            raise TypeError(f"{name} must be numeric array-like, got {type(value).__name__}") from error
        if array.dtype == object or array.dtype.kind not in "biuf":
            raise TypeError(f"{name} must be a real numeric array, got dtype {array.dtype}")
        tensor = torch.from_numpy(array if array.flags.c_contiguous else np.ascontiguousarray(array)).reshape(array.shape)
    if tensor.is_complex():
        raise TypeError(f"{name} must be real, got dtype {tensor.dtype}")
    if tensor.device.type == "meta" or (device is not None and torch.device(device).type == "meta"):
        raise ValueError(f"{name} is on the 'meta' device, which holds no data; pass it on the model's device")
    if dtype is None:
        if tensor.dtype in _FLOAT_DTYPES:
            dtype = tensor.dtype
        elif tensor.dtype in (torch.float16, torch.bfloat16):
            dtype = torch.float32
        else:
            dtype = torch.float64
    tensor = tensor.to(device=device if device is not None else tensor.device, dtype=dtype)
    if not check or all_finite(tensor):
        return tensor
    if allow_nan:
        if torch.isinf(tensor).any():
            raise ValueError(f"{name} contains Inf values")
    elif not torch.isfinite(tensor).all():
        raise ValueError(f"{name} contains NaN or Inf values")
    return tensor


def all_finite(tensor: torch.Tensor) -> bool:
    """True when every entry is finite (no NaN, no Inf).

    A finite sum proves it in one reduction (any NaN or Inf makes the sum NaN or Inf), which is
    what the latency-critical entry points need; only a sum that overflowed, or real NaN/Inf, pays
    for the element-wise test.
    """
    if tensor.requires_grad:
        tensor = tensor.detach()
    return math.isfinite(tensor.sum().item()) or bool(torch.isfinite(tensor).all())


def check_times(t: torch.Tensor, name: str, *, min_length: int = 1) -> torch.Tensor:
    """Check a 1-D strictly increasing vector of times (seconds)."""
    if t.dim() != 1:
        raise ValueError(f"{name} must be 1-D (N,), got shape {tuple(t.shape)}")
    if t.numel() < min_length:
        raise ValueError(f"{name} must hold at least {min_length} time(s), got {t.numel()}")
    if t.numel() > 1:
        steps = t[1:] - t[:-1]
        if (steps == 0).any():
            index = int(torch.nonzero(steps == 0)[0])
            raise ValueError(f"{name} has duplicate times (index {index} and {index + 1}: {float(t[index])} s)")
        if (steps < 0).any():
            index = int(torch.nonzero(steps < 0)[0])
            raise ValueError(
                f"{name} must be strictly increasing; it decreases at index {index + 1} "
                f"({float(t[index])} -> {float(t[index + 1])} s)"
            )
    return t


def check_last_dim(x: torch.Tensor, name: str, size: int) -> torch.Tensor:
    if x.dim() == 0 or x.shape[-1] != size:
        raise ValueError(f"{name} must have last dimension {size}, got shape {tuple(x.shape)}")
    return x


def check_unit_quaternion(q: torch.Tensor, name: str, *, atol: float = 1e-3, allow_nan: bool = False) -> torch.Tensor:
    """Check that ``q (..., 4)`` holds unit quaternions (xyzw) and return them renormalised.

    Quaternions whose norm differs from 1 by more than ``atol`` (a zero quaternion, a typo) raise;
    small rounding errors in recorded data are renormalised away.
    """
    check_last_dim(q, name, 4)
    norm = q.norm(dim=-1)
    bad = (norm - 1).abs() > atol
    if allow_nan:
        bad = bad & ~torch.isnan(norm)
    if bad.any():
        index = tuple(int(i) for i in torch.nonzero(bad)[0])
        raise ValueError(
            f"{name} must hold unit quaternions (xyzw); entry {index} has norm {float(norm[index]):.6g}"
        )
    return q / norm.unsqueeze(-1)


def shape_str(shape: Sequence[int]) -> str:
    return "(" + ", ".join(str(s) for s in shape) + ")"


def check_num_threads(value: Any, name: str = "num_threads") -> int | None:
    """A positive int (torch intra-op threads) or None (leave torch's setting alone)."""
    if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
        raise ValueError(f"{name} must be a positive int or None, got {value!r}")
    return value


@contextmanager
def torch_threads(n: int | None) -> Iterator[None]:
    """Run the block with ``n`` torch intra-op threads and restore the previous count afterwards
    (``None``: change nothing). The setting is process-wide while the block runs."""
    before = torch.get_num_threads()
    if n is not None:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


_PACKAGE_DIR = os.path.dirname(os.path.abspath(__file__)) + os.sep
_TORCH_DIR = os.path.dirname(os.path.abspath(torch.__file__)) + os.sep


def warn_at_caller(message: str, category: type[Warning] = UserWarning) -> None:
    """``warnings.warn`` attributed to the first frame outside this package (and outside torch,
    whose ``nn.Module.__call__`` sits between a user and ``forward``): the user's own line, however
    deep the call that warns, so Python's once-per-location filter works per user call site."""
    frame, level = sys._getframe(1), 2
    while frame is not None and frame.f_code.co_filename.startswith((_PACKAGE_DIR, _TORCH_DIR)):
        frame, level = frame.f_back, level + 1
    warnings.warn(message, category, stacklevel=level)
