"""Reading a ``.rrd`` file back: which entities it holds, static or on which timelines, at which times."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from torchpwlfd.viz.rerun.sink import load_rerun

__all__ = ["EntityIndex", "read_rrd"]


@dataclass(frozen=True)
class EntityIndex:
    """What a ``.rrd`` file holds for one entity (see :func:`read_rrd`).

    Attributes:
        path: entity path without the leading ``/`` (as logged, e.g. ``world/demos/0``).
        static: whether it has static data.
        times: timeline name -> sorted unique times: seconds (float) for duration timelines
            such as ``time``, integers for sequences such as ``step``.
        rows: timeline name -> number of temporal rows on that timeline (duplicates counted).
        components: component columns present, e.g. ``("LineStrips3D:strips",)``.
    """

    path: str
    static: bool
    times: dict[str, np.ndarray] = field(default_factory=dict)
    rows: dict[str, int] = field(default_factory=dict)
    components: tuple[str, ...] = ()

    def n_times(self, timeline: str = "time") -> int:
        """Number of distinct time points on ``timeline`` (0 if the entity is not on it)."""
        return int(self.times[timeline].shape[0]) if timeline in self.times else 0


def read_rrd(path: str | Path) -> dict[str, EntityIndex]:
    """Index a ``.rrd`` file with Rerun's own reader: which entities, which time points.

    Args:
        path: a file written by :meth:`~torchpwlfd.viz.rerun.Recording.save` (or any Rerun recording).

    Returns:
        Entity path (no leading ``/``) -> :class:`EntityIndex`, for the first recording store of
        the file; Rerun's internal entities (``__properties`` ...) are left out.

    Raises:
        FileNotFoundError: ``path`` does not exist.
        ImportError: the installed rerun-sdk has no ``rerun.chunk.RrdReader``.
    """
    import pyarrow as pa

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"path {str(path)!r} is not a file")
    load_rerun()
    try:
        from rerun.chunk import RrdReader
    except ImportError as error:  # pragma: no cover - depends on the environment
        raise ImportError("read_rrd needs rerun-sdk with rerun.chunk.RrdReader (0.41)") from error

    static: dict[str, bool] = {}
    times: dict[str, dict[str, list[np.ndarray]]] = {}
    components: dict[str, set[str]] = {}
    for chunk in RrdReader(path).stream():
        entity = chunk.entity_path.lstrip("/")
        if entity.startswith("__"):
            continue
        batch = chunk.to_record_batch()
        static[entity] = static.get(entity, False) or bool(chunk.is_static)
        entity_times = times.setdefault(entity, {})
        entity_components = components.setdefault(entity, set())
        for index, column_field in enumerate(batch.schema):
            kind = (column_field.metadata or {}).get(b"rerun:kind", b"").decode()
            if kind == "data":
                entity_components.add(column_field.name)
            elif kind == "index":
                column = batch.column(index)
                if pa.types.is_duration(column.type) or pa.types.is_timestamp(column.type):
                    values = column.cast(pa.int64()).to_numpy(zero_copy_only=False) / 1e9
                else:
                    values = column.to_numpy(zero_copy_only=False).astype(np.int64)
                entity_times.setdefault(column_field.name, []).append(values)
    return {
        entity: EntityIndex(
            path=entity,
            static=static[entity],
            times={name: np.unique(np.concatenate(parts)) for name, parts in times[entity].items()},
            rows={name: int(sum(p.shape[0] for p in parts)) for name, parts in times[entity].items()},
            components=tuple(sorted(components[entity])),
        )
        for entity in sorted(static)
    }


