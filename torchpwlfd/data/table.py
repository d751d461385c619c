"""Numeric text tables as recorders write them: the shared reader of the CSV loaders.

One place decides the delimiter (``,``, ``;``, tab or runs of spaces), whether there is a header,
which column is which (by name, case-insensitively, or by 0-based position), which column holds
the time (``time``, ``t``, ``timestamp``, ``stamp`` in any case, or the one named), and turns the
time column or a sampling rate into strictly increasing seconds. Written on Python's :mod:`csv`
module because numpy's and pandas' readers neither name the offending line in their errors nor
accept a per-file delimiter guess limited to the few a recorder uses.
"""

from __future__ import annotations

import csv
import logging
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

__all__ = [
    "TIME_NAMES",
    "TIME_UNITS",
    "Table",
    "check_dtype_and_unit",
    "check_rate",
    "column_index",
    "detected_time_column",
    "drop_repeated_rows",
    "parse_columns",
    "read_table",
    "read_times_and_values",
    "sample_times",
    "time_column_index",
]

#: Header names recognised as the time column (compared case-insensitively), in order of preference.
TIME_NAMES = ("time", "t", "timestamp", "stamp")

#: Seconds per unit of a time column.
TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}

_WHITESPACE = "whitespace"

_logger = logging.getLogger("torchpwlfd.data")


@dataclass(frozen=True)
class Table:
    """A text table split into fields (strings, not yet parsed).

    Attributes:
        path: the file read.
        header: the column names (stripped), or ``None`` for a file without a header.
        rows: the non-blank data rows, each a list of fields.
        lines: the 1-based line number of each row in ``rows``.
        width: the number of fields every row must have.
    """

    path: Path
    header: list[str] | None
    rows: list[list[str]]
    lines: list[int]
    width: int

    def where(self, line: int | None = None) -> str:
        """``path 'p'`` or ``path 'p', line n``: the prefix of every error about this file."""
        return f"path {str(self.path)!r}" + ("" if line is None else f", line {line}")


def _detect_delimiter(line: str) -> str:
    # A ';' file may use ',' as its decimal mark (European spreadsheets), so ';' wins over ','.
    for candidate in ("\t", ";", ","):
        if candidate in line:
            return candidate
    return _WHITESPACE


def _split(lines: list[str], delimiter: str) -> list[list[str]]:
    if delimiter == _WHITESPACE:
        return [line.split() for line in lines]
    return list(csv.reader(lines, delimiter=delimiter))


def read_table(
    path: str | os.PathLike, *, delimiter: str | None = None, header: bool = True, expected: str = ""
) -> Table:
    """Read a text table.

    Args:
        path: the file.
        delimiter: one character (``","``, ``";"``, ``"\\t"``, ...), ``" "`` for runs of
            whitespace, or ``None``: taken from the first non-blank line (tab if it holds one,
            else ``;``, else ``,``, else whitespace).
        header: the first non-blank line names the columns.
        expected: what the header should hold, quoted in the message for an empty file.

    Returns:
        A :class:`Table`.

    Raises:
        FileNotFoundError: ``path`` does not exist.
        ValueError: an empty file, a header without samples, a row whose field count differs
            from the header's (or, without a header, from the first row's), a bad ``delimiter``.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"path {str(path)!r} does not exist or is not a file")
    if delimiter is not None and (not isinstance(delimiter, str) or len(delimiter) != 1):
        raise ValueError(f"delimiter must be one character (or None to detect it), got {delimiter!r}")
    text = path.read_text().splitlines()
    numbered = [(number, line) for number, line in enumerate(text, start=1) if line.strip()]
    if not numbered:
        hint = f" (expected a header {expected})" if expected and header else ""
        raise ValueError(f"path {str(path)!r} is empty{hint}")
    if delimiter is None:
        delimiter = _detect_delimiter(numbered[0][1])
    elif delimiter == " ":
        delimiter = _WHITESPACE
    fields = _split([line for _, line in numbered], delimiter)
    lines = [number for number, _ in numbered]
    names = None
    if header:
        names = [name.strip() for name in fields[0]]
        fields, lines = fields[1:], lines[1:]
        if not fields:
            raise ValueError(f"path {str(path)!r} holds a header but no samples")
    width = len(names) if names is not None else len(fields[0])
    for number, row in zip(lines, fields):
        if len(row) != width:
            reference = "the header has" if names is not None else f"line {lines[0]} has"
            raise ValueError(f"path {str(path)!r}, line {number}: {len(row)} fields, {reference} {width}")
    return Table(path, names, fields, lines, width)


def column_index(table: Table, column: str | int, argument: str) -> int:
    """The 0-based index of ``column``: a header name (an exact match first, else the one
    case-insensitive match) or a position.

    Raises:
        ValueError: no such column (the header is listed), an ambiguous case-insensitive name, a
            name for a file without a header, a position outside the row.
        TypeError: ``column`` is neither a string nor an integer.
    """
    if isinstance(column, bool) or not isinstance(column, (str, int, np.integer)):
        raise TypeError(f"{argument} must name a column (str) or give its 0-based position (int), got {column!r}")
    if not isinstance(column, str):
        if not 0 <= int(column) < table.width:
            raise ValueError(f"{argument}: column {int(column)} is outside the {table.width} columns of {table.where()}")
        return int(column)
    if table.header is None:
        raise ValueError(f"{argument}: {table.where()} has no header (header=False), so give positions, not names")
    found = _find_name(table.header, column)
    if found is None:
        raise ValueError(f"{argument}: {table.where()} has no column {column!r} (found {','.join(table.header)})")
    if found < 0:
        raise ValueError(f"{argument}: {table.where()} has several columns named {column!r} (case-insensitively)")
    return found


def _find_name(header: list[str], name: str) -> int | None:
    """The index of ``name`` in ``header``; ``None`` when absent, ``-1`` when ambiguous."""
    exact = [j for j, field in enumerate(header) if field == name]
    if len(exact) == 1:
        return exact[0]
    folded = [j for j, field in enumerate(header) if field.casefold() == name.casefold()]
    if len(exact) > 1 or len(folded) > 1:
        return -1
    return folded[0] if folded else None


def time_column_index(table: Table, time_column: str | int | None) -> int | None:
    """The time column: ``time_column`` if given, else the first of :data:`TIME_NAMES` in the
    header (case-insensitively); ``None`` when the file has none."""
    if time_column is not None:
        return column_index(table, time_column, "time_column")
    if table.header is None:
        return None
    for name in TIME_NAMES:
        found = _find_name(table.header, name)
        if found is not None and found >= 0:
            return found
        if found == -1:
            raise ValueError(
                f"{table.where()} has several columns named {name!r} (case-insensitively); "
                "pass time_column= to say which is the time"
            )
    return None


def parse_columns(table: Table, indices: Sequence[int], *, decimal: str = ".") -> tuple[np.ndarray, np.ndarray]:
    """Parse the chosen columns as float64.

    Args:
        table: from :func:`read_table`.
        indices: the columns to parse, in the order wanted.
        decimal: the decimal mark, ``"."`` or ``","``.

    Returns:
        ``values (N, len(indices))`` float64 and ``lines (N,)`` their line numbers.

    Raises:
        ValueError: a non-numeric, NaN or Inf value (its line is named), a bad ``decimal``.
    """
    if decimal not in (".", ","):
        raise ValueError(f"decimal must be '.' or ',', got {decimal!r}")
    values = []
    for number, row in zip(table.lines, table.rows):
        try:
            if decimal == ",":
                sample = [float(row[c].replace(",", ".")) for c in indices]
            else:
                sample = [float(row[c]) for c in indices]
        except ValueError as error:
            hint = " (a decimal comma? pass decimal=',')" if decimal == "." and "," in ",".join(row[c] for c in indices) else ""
            raise ValueError(f"{table.where(number)}: non-numeric value ({error}){hint}") from None
        if not all(math.isfinite(v) for v in sample):
            raise ValueError(f"{table.where(number)}: NaN or Inf value")
        values.append(sample)
    return np.asarray(values, dtype=np.float64).reshape(len(values), len(indices)), np.asarray(table.lines)


def sample_times(
    table: Table,
    time: np.ndarray | None,
    lines: np.ndarray,
    *,
    rate_hz: float | None,
    time_unit: str = "s",
    shift_time: bool = True,
) -> np.ndarray:
    """Seconds of each row, strictly increasing: from the time column, or ``j / rate_hz``.

    Args:
        table: the table (for messages).
        time: `(N,)` the time column's values in ``time_unit``, or ``None`` for a file without one.
        lines: `(N,)` the rows' line numbers.
        rate_hz: the sampling rate for a file without a time column (rows ``1 / rate_hz`` apart).
        time_unit: the time column's unit, one of :data:`TIME_UNITS`.
        shift_time: subtract the first time, so the result starts at 0.

    Raises:
        ValueError: a repeated or decreasing time (its line is named), a bad ``rate_hz`` or
            ``time_unit``.
    """
    if time is None:
        return np.arange(lines.shape[0], dtype=np.float64) / float(rate_hz)
    if time_unit not in TIME_UNITS:
        raise ValueError(f"time_unit must be one of {', '.join(TIME_UNITS)}, got {time_unit!r}")
    steps = np.diff(time)
    bad = np.nonzero(steps <= 0)[0]
    if bad.size:
        j = int(bad[0])
        what = "repeats" if steps[j] == 0 else "is earlier than"
        hint = " (drop_duplicates=True drops exactly repeated rows)" if steps[j] == 0 else ""
        raise ValueError(
            f"{table.where(int(lines[j + 1]))}: time {time[j + 1]!r} s {what} the "
            f"previous row's {time[j]!r} s (line {int(lines[j])}); timestamps must be strictly "
            f"increasing{hint}"
        )
    if shift_time:
        time = time - time[0]
    if time_unit != "s":
        time = time * TIME_UNITS[time_unit]
    return time


def check_rate(rate_hz: float | None) -> float | None:
    """``rate_hz`` as a positive finite float (or ``None``).

    Raises:
        TypeError: not a number.
        ValueError: not positive and finite.
    """
    if rate_hz is None:
        return None
    if isinstance(rate_hz, bool) or not isinstance(rate_hz, (int, float, np.integer, np.floating)):
        raise TypeError(f"rate_hz must be a number (samples per second), got {type(rate_hz).__name__}")
    if not (math.isfinite(float(rate_hz)) and float(rate_hz) > 0):
        raise ValueError(f"rate_hz must be positive and finite, got {rate_hz!r}")
    return float(rate_hz)


def drop_repeated_rows(values: np.ndarray, lines: np.ndarray, path: Path, logger) -> tuple[np.ndarray, np.ndarray]:
    """Drop rows equal to the previous row in every parsed column (time included)."""
    if values.shape[0] < 2:
        return values, lines
    repeated = np.all(values[1:] == values[:-1], axis=1)
    if repeated.any():
        logger.info("%s: dropped %d exactly repeated row(s)", path, int(repeated.sum()))
        keep = np.concatenate([[True], ~repeated])
        values, lines = values[keep], lines[keep]
    return values, lines


def check_dtype_and_unit(dtype: Any, time_unit: Any) -> None:
    """Raise for a non-floating ``dtype`` or an unknown ``time_unit``."""
    if not isinstance(dtype, torch.dtype) or not dtype.is_floating_point:
        raise TypeError(f"dtype must be a floating torch.dtype, got {dtype!r}")
    if time_unit not in TIME_UNITS:
        raise ValueError(f"time_unit must be one of {', '.join(TIME_UNITS)}, got {time_unit!r}")


def read_times_and_values(
    table: Table,
    indices: list[int],
    time_index: int | None,
    *,
    rate_hz: float | None,
    time_unit: str,
    decimal: str,
    shift_time: bool,
    drop_duplicates: bool,
) -> tuple[np.ndarray, np.ndarray]:
    """Parse ``indices`` (and the time column), drop repeated rows if asked, and give
    ``(t (N,) seconds strictly increasing, values (N, len(indices)))``."""
    if drop_duplicates and time_index is None:
        raise ValueError("drop_duplicates needs a time column: without one every row is its own tick at rate_hz")
    values, lines = parse_columns(table, indices + ([] if time_index is None else [time_index]), decimal=decimal)
    if drop_duplicates:
        values, lines = drop_repeated_rows(values, lines, table.path, _logger)
    time = None if time_index is None else values[:, -1]
    t = sample_times(table, time, lines, rate_hz=rate_hz, time_unit=time_unit, shift_time=shift_time)
    return t, values[:, : len(indices)]


def detected_time_column(table: Table) -> int | None:
    """The time column a file has by name, or ``None`` (also when the names are ambiguous)."""
    try:
        return time_column_index(table, None)
    except ValueError:
        return None
