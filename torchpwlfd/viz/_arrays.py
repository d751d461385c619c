"""Inputs of the figures (torch tensors, numpy arrays, numbers) as float64 numpy arrays."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from torchpwlfd._validation import as_float_tensor

__all__ = ["numpy_of"]


def numpy_of(value: Any, name: str, *, allow_nan: bool = False) -> np.ndarray:
    """``value`` as a float64 numpy array (checked finite unless ``allow_nan``; a bare number stays 0-d)."""
    array = as_float_tensor(value, name, allow_nan=allow_nan).detach().cpu().to(torch.float64).numpy()
    if array.ndim == 1 and array.shape[0] == 1 and np.ndim(value) == 0:
        array = array.reshape(())  # as_float_tensor turns a bare number into shape (1,)
    return array
