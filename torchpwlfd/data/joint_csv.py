"""Joint-space demonstrations in CSV files: one column per joint, a time column or a rate.

Read with the table reader of :mod:`torchpwlfd.data.table`: any of ``,``, ``;``, tab or spaces as
delimiter, with or without a header, a time column named ``time``, ``t``, ``timestamp`` or
``stamp`` (any case) or given by name, or no time column and ``rate_hz=``.
"""

from __future__ import annotations

import os
from typing import Sequence

import torch

from torchpwlfd.data.demonstration import Demonstration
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

__all__ = ["load_joint_csv"]


def _joint_indices(table: Table, columns: Sequence[str | int] | None, time_index: int | None) -> list[int]:
    if columns is None:
        indices = [j for j in range(table.width) if j != time_index]
        if not indices:
            raise ValueError(f"{table.where()} holds only a time column, no joint columns")
        return indices
    if isinstance(columns, (str, int)) or not isinstance(columns, Sequence) or not columns:
        raise TypeError(f"columns must be a non-empty list of joint column names or positions, got {columns!r}")
    indices = [column_index(table, column, "columns") for column in columns]
    if len(set(indices)) != len(indices) or time_index in indices:
        raise ValueError(f"columns: {table.where()}: a column is used twice (or is the time column): {list(columns)}")
    return indices


def load_joint_csv(
    path: str | os.PathLike,
    rate_hz: float | None = None,
    time_column: str | int | None = None,
    columns: Sequence[str | int] | None = None,
    *,
    names: Sequence[str] | None = None,
    delimiter: str | None = None,
    header: bool = True,
    time_unit: str = "s",
    decimal: str = ".",
    shift_time: bool = True,
    drop_duplicates: bool = False,
    dtype: torch.dtype = torch.float64,
) -> Demonstration:
    """Load one joint-space demonstration from a CSV file.

    Example: the joint-space demonstration that ships with the package has the header
    ``time,lbr_iiwa_joint_1,...,lbr_iiwa_joint_7``::

        demo = tp.data.load_joint_csv(tp.sim.DEFAULT_JOINT_DEMONSTRATION_CSV)
        demo.t, demo.y, demo.names      # (253,) s from 0, (253, 7) rad, the 7 joint names
        model = tp.JointMovementPrimitive(tp.robots.IIWA()).fit(demo)

    A file with the header ``joint_0,...,joint_6`` and no time column, recorded at 100 Hz:
    ``load_joint_csv(path, rate_hz=100.0)`` gives ``t (N,)`` 0, 0.01, ... s and ``y (N, 7)``.

    Args:
        path: the CSV file.
        rate_hz: the sampling rate, for a file without a time column: row ``j`` is at
            ``j / rate_hz`` seconds. Excludes ``time_column`` (a time column present is ignored).
        time_column: the name or position of the time column, when it is not ``time``, ``t``,
            ``timestamp`` or ``stamp`` (any case).
        columns: the joint columns, by header name or 0-based position, in the order wanted;
            ``None``: every column except the time column, in file order.
        names: the joint names to store (e.g. the URDF's, ``arm.joint_names``); ``None``: the
            header names of the chosen columns (none for a file without header).
        delimiter: ``","``, ``";"``, ``"\\t"``, ``" "``; ``None`` detects it from the first line.
        header: ``False`` for a file without a header (``columns`` then gives positions).
        time_unit: the unit of the time column: ``"s"``, ``"ms"``, ``"us"`` or ``"ns"``.
        decimal: the decimal mark, ``"."`` or ``","``.
        shift_time: subtract the first timestamp, so ``t[0] == 0``.
        drop_duplicates: drop a row that repeats the previous row exactly (time included).
            Needs a time column.
        dtype: floating dtype of the returned tensors.

    Returns:
        A :class:`~torchpwlfd.data.Demonstration` with ``t (N,)`` s, ``y (N, J)`` joint values
        and ``names`` (`J` joint names, or ``None``).

    Raises:
        ValueError: neither a time column nor ``rate_hz`` (the message lists the columns
            found), an unknown column, an empty file, a bad row (its line is named), repeated or
            decreasing times, both ``rate_hz`` and ``time_column``.
        TypeError: bad ``columns``, ``names`` or ``dtype``.
        FileNotFoundError: ``path`` does not exist.
    """
    check_dtype_and_unit(dtype, time_unit)
    rate_hz = check_rate(rate_hz)
    if rate_hz is not None and time_column is not None:
        raise ValueError("rate_hz and time_column exclude each other: pass one of them")
    table = read_table(path, delimiter=delimiter, header=header, expected="joint_0,joint_1,...")
    detected = detected_time_column(table) if rate_hz is not None else time_column_index(table, time_column)
    time_index = None if rate_hz is not None else detected
    if time_index is None and rate_hz is None:
        found = ",".join(table.header) if table.header is not None else f"{table.width} unnamed columns"
        raise ValueError(
            f"{table.where()} has no time column (looked for {', '.join(TIME_NAMES)} in any case; found "
            f"{found}): pass rate_hz= (the rate it was recorded at, in Hz) or time_column="
        )
    indices = _joint_indices(table, columns, detected)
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
    if names is None and table.header is not None:
        names = [table.header[j] for j in indices]
    return Demonstration(torch.from_numpy(t.copy()).to(dtype), torch.from_numpy(values.copy()).to(dtype), names=names)
