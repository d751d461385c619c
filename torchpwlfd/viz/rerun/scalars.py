"""Entity writer for any scalar signal (tracking error, loop latency ...) on ``time`` or ``step``."""

from __future__ import annotations

from typing import Any, Sequence

from torchpwlfd.viz._arrays import numpy_of
from torchpwlfd.viz.rerun.common import check_name, check_step, grid_times
from torchpwlfd.viz.rerun.world import World

__all__ = ["ScalarWriter"]


class ScalarWriter:
    """Logs scalar series into a :class:`~torchpwlfd.viz.rerun.world.World`."""

    def __init__(self, world: World):
        self.world = world

    def log_scalars(
        self,
        path: str,
        values: Any,
        *,
        t: Any = None,
        step: int | None = None,
        names: Sequence[str] | None = None,
    ) -> None:
        """Log any scalar signal (tracking error, loop latency ...) as time series.

        Exactly one of ``t`` and ``step``:

        - ``t`` `(T,)` seconds with ``values`` `(T,)` (entity ``path``) or `(T, K)` (entities
          ``path/{names[k]}``, default ``path/k``);
        - ``step`` (int tick) with ``values`` a number (``path``) or `(K,)` (``path/{names[k]}``).

        Raises:
            ValueError: both or neither of ``t``/``step``, shapes that do not agree, bad names.
        """
        rr = self.world.rr
        check_name(path, "path", allow_slash=True)
        if (t is None) == (step is None):
            raise ValueError("log_scalars needs exactly one of t (seconds) and step (tick)")
        values = numpy_of(values, "values")
        if step is not None:
            step = check_step(step)
            if values.ndim > 1:
                raise ValueError(f"values at one step must be a number or (K,), got {values.shape}")
            single = values.ndim == 0
            values = values.reshape(1, -1)
            index = rr.TimeColumn("step", sequence=[step])
        else:
            if values.ndim not in (1, 2):
                raise ValueError(f"values must have shape (T,) or (T, K), got {values.shape}")
            single = values.ndim == 1
            values = values.reshape(values.shape[0], -1)
            index = rr.TimeColumn("time", duration=grid_times(t, "t", values.shape[0]))
        if names is not None:
            names = [check_name(n, "names entries") for n in names]
            if len(names) != values.shape[1]:
                raise ValueError(f"names has {len(names)} entries but values have K = {values.shape[1]}")
            single = False
        for k in range(values.shape[1]):
            entity = path if single else f"{path}/{names[k] if names is not None else k}"
            self.world.stream.send_columns(entity, indexes=[index], columns=rr.Scalars.columns(scalars=values[:, k]))
            self.world.entities.add(entity)
        self.world.add_scalar_path(path)
