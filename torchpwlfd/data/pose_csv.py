"""Pose demonstrations in CSV files, as robots and spreadsheets write them.

One row per sample, columns ``x,y,z`` (metres), ``qx,qy,qz,qw`` (unit quaternion, **xyzw**) and
a time column (seconds), in any order, names compared case-insensitively; other columns are
ignored. A file may instead lack a header (columns by position), use ``;``, tab or spaces as
delimiter, a decimal comma, a time column called ``t``, ``timestamp`` or ``stamp`` (or any name
given), or no time column at all (``rate_hz=`` then gives the clock).
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any, Mapping, Sequence

import torch

from torchpwlfd.data.demonstration import Demonstration, PoseDemonstration
from torchpwlfd.data.table import (
    TIME_NAMES,
    Table,
    check_dtype_and_unit,
    check_rate,
    column_index,
    detected_time_column,
    read_table,
    read_times_and_values,
    time_column_index,
)

__all__ = ["POSE_CSV_COLUMNS", "load_pose_csv", "save_pose_csv"]

logger = logging.getLogger(__name__)

#: The columns of a pose CSV file, in the order :func:`save_pose_csv` writes them.
POSE_CSV_COLUMNS = ("x", "y", "z", "qx", "qy", "qz", "qw", "time")

_POSITION = ("x", "y", "z")
_QUATERNION = ("qx", "qy", "qz", "qw")
_ORDERS = {"xyzw": ("qx", "qy", "qz", "qw"), "wxyz": ("qw", "qx", "qy", "qz")}


def _expand_pose_columns(columns: Mapping[str, Any] | None, quaternion_order: str) -> dict[str, Any]:
    """``columns`` with the group keys ``position`` / ``quaternion`` spread over their fields."""
    if columns is None:
        return {}
    if not isinstance(columns, Mapping):
        raise TypeError(f"columns must map field names ({', '.join(POSE_CSV_COLUMNS)}) to file columns, got {columns!r}")
    allowed = (*POSE_CSV_COLUMNS, "position", "quaternion")
    unknown = [key for key in columns if key not in allowed]
    if unknown:
        raise ValueError(f"columns has unknown key(s) {', '.join(map(repr, unknown))} (allowed: {', '.join(allowed)})")
    mapping = {key: value for key, value in columns.items() if key not in ("position", "quaternion")}
    for group, fields in (("position", _POSITION), ("quaternion", _ORDERS[quaternion_order])):
        if group not in columns:
            continue
        value = columns[group]
        if isinstance(value, (str, int)) or len(value) != len(fields):
            raise ValueError(f"columns[{group!r}] must list {len(fields)} columns ({', '.join(fields)}), got {value!r}")
        clash = [field for field in fields if field in mapping]
        if clash:
            raise ValueError(f"columns gives {', '.join(clash)} both by name and inside {group!r}")
        mapping.update(zip(fields, value))
    return mapping


def _positional_layout(table: Table, wanted: Sequence[str], quaternion_order: str, has_rate: bool) -> dict[str, int]:
    """Columns of a header-less file in the order :func:`save_pose_csv` writes them."""
    fields = [*_POSITION, *(_ORDERS[quaternion_order] if len(wanted) > 3 else ())]
    if not has_rate:
        fields.append("time")
    if table.width != len(fields):
        raise ValueError(
            f"{table.where()} has no header and {table.width} columns; the default layout is "
            f"{','.join(fields)} ({len(fields)} columns): pass columns={{'x': 0, ...}} with the positions"
        )
    return {field: j for j, field in enumerate(fields)}


def _pose_indices(
    table: Table,
    columns: Mapping[str, Any] | None,
    time_column: Any,
    rate_hz: float | None,
    quaternion_order: str,
    position_only: bool,
) -> tuple[list[int], int | None]:
    """The file columns of ``x, y, z[, qx, qy, qz, qw]`` and of the time (``None``: use the rate)."""
    mapping = _expand_pose_columns(columns, quaternion_order)
    if "time" in mapping:
        if time_column is not None:
            raise ValueError("give the time column once: columns['time'] or time_column=, not both")
        time_column = mapping.pop("time")
    if rate_hz is not None and time_column is not None:
        raise ValueError("rate_hz and a time column exclude each other: pass one of them")
    wanted = list(_POSITION) if position_only else [*_POSITION, *_QUATERNION]
    if table.header is None and not mapping and time_column is None:
        layout = _positional_layout(table, wanted, quaternion_order, rate_hz is not None)
        return [layout[field] for field in wanted], layout.get("time")
    indices, missing = {}, []
    for field in wanted:
        if field in mapping:
            indices[field] = column_index(table, mapping[field], f"columns[{field!r}]")
        elif table.header is not None:
            found = _header_index(table, field)
            if found is None:
                missing.append(field)
            else:
                indices[field] = found
        else:
            missing.append(field)
    time_index = None
    if rate_hz is None:
        time_index = time_column_index(table, time_column)
        if time_index is None:
            missing.append("time")
    if missing:
        raise ValueError(_missing_message(table, missing, position_only))
    chosen = [indices[field] for field in wanted] + ([] if time_index is None else [time_index])
    if len(set(chosen)) != len(chosen):
        raise ValueError(f"columns: {table.where()}: one file column is used for two fields ({chosen})")
    return [indices[field] for field in wanted], time_index


def _header_index(table: Table, field: str) -> int | None:
    try:
        return column_index(table, field, "columns")
    except ValueError as error:
        if "several columns" in str(error):
            raise ValueError(f"{table.where()}: the header repeats the column(s) {field}") from None
        return None


def _missing_message(table: Table, missing: list[str], position_only: bool) -> str:
    found = ",".join(table.header) if table.header is not None else f"{table.width} unnamed columns"
    message = (
        f"{table.where()}: the header lacks the column(s) {', '.join(missing)} "
        f"(found {found}; expected {','.join(POSE_CSV_COLUMNS)})"
    )
    hints = []
    if "time" in missing:
        hints.append(
            f"a file without a time column ({', '.join(TIME_NAMES)}, any case) needs rate_hz= or time_column="
        )
    if all(field in missing for field in _QUATERNION) and not position_only:
        hints.append("a position-only file loads with position_only=True")
    if any(field in missing for field in (*_POSITION, *_QUATERNION)):
        hints.append("columns={'x': 'pos_x', ...} maps other names")
    return message + ("; " + "; ".join(hints) if hints else "")


def load_pose_csv(
    path: str | os.PathLike,
    *,
    columns: Mapping[str, Any] | None = None,
    delimiter: str | None = None,
    header: bool = True,
    time_column: str | int | None = None,
    rate_hz: float | None = None,
    time_unit: str = "s",
    quaternion_order: str = "xyzw",
    position_only: bool = False,
    decimal: str = ".",
    shift_time: bool = True,
    drop_duplicates: bool = False,
    dtype: torch.dtype = torch.float64,
) -> PoseDemonstration | Demonstration:
    """Load one pose demonstration from a CSV file.

    By default the header names the columns ``x, y, z`` (metres), ``qx, qy, qz, qw`` (unit
    quaternion, xyzw) and the time (seconds: ``time``, ``t``, ``timestamp`` or ``stamp``), in any
    order and any letter case; other columns are ignored. Timestamps may be non-uniform
    (kinesthetic recordings are). Quaternion sign flips (``q_j`` followed by ``-q_j``, the same
    rotation) are removed by :class:`~torchpwlfd.data.PoseDemonstration`; quaternions are
    renormalised.

    Args:
        path: the CSV file.
        columns: where each field is, when the names differ: a mapping from ``"x"``, ``"y"``,
            ``"z"``, ``"qx"``, ``"qy"``, ``"qz"``, ``"qw"``, ``"time"`` to a header name or a
            0-based position, or the groups ``"position": [3 columns]`` and
            ``"quaternion": [4 columns in quaternion_order]``. Fields not given are looked up by
            their own names.
        delimiter: ``","``, ``";"``, ``"\\t"``, ``" "`` (runs of spaces), ...; ``None`` detects it
            from the first line.
        header: ``False`` for a file without a header: then ``columns`` gives positions, or the
            columns are ``x,y,z,<quaternion in quaternion_order>,time`` (without ``time`` when
            ``rate_hz`` is given, without the quaternion when ``position_only``).
        time_column: the name or position of the time column, when it is not one of the names
            above.
        rate_hz: the sampling rate, for a file without a time column: row ``j`` is at
            ``j / rate_hz`` seconds. Excludes a time column (any present is then ignored).
        time_unit: the unit of the time column: ``"s"``, ``"ms"``, ``"us"`` or ``"ns"``.
        quaternion_order: ``"xyzw"`` or ``"wxyz"``: the order of the quaternion columns where
            their names do not say it (``columns["quaternion"]``, a file without header). Named
            ``qx..qw`` columns are read by name whatever this says.
        position_only: read only ``x, y, z`` and return a position
            :class:`~torchpwlfd.data.Demonstration` (`D = 3`, ``names == ("x", "y", "z")``). A
            file without quaternion columns needs it: an orientation is never invented (an
            identity orientation would be learned as if it had been demonstrated).
        decimal: the decimal mark, ``"."`` or ``","`` (spreadsheets with ``;`` delimiters).
        shift_time: subtract the first timestamp, so ``t[0] == 0`` (recordings often start at a
            clock value such as 0.003 s or 0.1 s; the primitive's time axis starts at 0).
        drop_duplicates: drop a row that repeats the previous row exactly (every read column,
            time included), as some loggers write when they miss a tick. Off by default: a
            repeated timestamp is an error unless asked for. Needs a time column.
        dtype: floating dtype of the returned tensors.

    Returns:
        A :class:`~torchpwlfd.data.PoseDemonstration` with ``t (N,)`` s, ``position (N, 3)`` m,
        ``quaternion (N, 4)`` unit xyzw, sign-continuous; with ``position_only`` a
        :class:`~torchpwlfd.data.Demonstration` with ``t (N,)`` and ``y (N, 3)``.

    Raises:
        ValueError: missing columns (named, with what would supply them), an empty file, a row
            with the wrong number of fields or a non-numeric, NaN or Inf value (its line is
            named), a repeated or decreasing timestamp (its line is named), non-unit quaternions,
            neither a time column nor ``rate_hz``, conflicting options.
        TypeError: ``dtype`` is not a floating dtype, ``columns`` is not a mapping.
        FileNotFoundError: ``path`` does not exist.
    """
    check_dtype_and_unit(dtype, time_unit)
    if quaternion_order not in _ORDERS:
        raise ValueError(f"quaternion_order must be 'xyzw' or 'wxyz', got {quaternion_order!r}")
    rate_hz = check_rate(rate_hz)
    table = read_table(path, delimiter=delimiter, header=header, expected=",".join(POSE_CSV_COLUMNS))
    indices, time_index = _pose_indices(table, columns, time_column, rate_hz, quaternion_order, position_only)
    if rate_hz is not None and detected_time_column(table) is not None:
        logger.info("%s: rate_hz=%g given, so the file's time column is not used", table.path, rate_hz)
    t, values = read_times_and_values(
        table,
        indices,
        time_index,
        rate_hz=rate_hz,
        time_unit=time_unit,
        decimal=decimal,
        shift_time=shift_time,
        drop_duplicates=drop_duplicates,
    )
    t = torch.from_numpy(t.copy()).to(dtype)
    position = torch.from_numpy(values[:, 0:3].copy()).to(dtype)
    if position_only:
        return Demonstration(t, position, names=_POSITION)
    return PoseDemonstration(t, position, torch.from_numpy(values[:, 3:7].copy()).to(dtype))


def save_pose_csv(demo: PoseDemonstration, path: str | os.PathLike) -> None:
    """Write a pose demonstration as CSV with the header ``x,y,z,qx,qy,qz,qw,time``.

    Values are written with Python's shortest round-trip ``repr``, so :func:`load_pose_csv` with
    ``shift_time=False`` reads back exactly the same float64 numbers (a float32 demonstration is
    written through float64, which is also exact).

    Args:
        demo: the demonstration to write.
        path: the file to create (overwritten if it exists).

    Raises:
        TypeError: ``demo`` is not a :class:`~torchpwlfd.data.PoseDemonstration`.
    """
    if not isinstance(demo, PoseDemonstration):
        raise TypeError(f"demo must be a PoseDemonstration, got {type(demo).__name__}")
    table = torch.cat([demo.position, demo.quaternion, demo.t.unsqueeze(-1)], dim=-1)
    table = table.detach().to(device="cpu", dtype=torch.float64).tolist()
    text = [",".join(POSE_CSV_COLUMNS)]
    text.extend(",".join(repr(v) for v in row) for row in table)
    Path(path).write_text("\n".join(text) + "\n")
