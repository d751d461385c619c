"""The comparison of methods across scenarios (:func:`plot_method_comparison`): grouped bars per
metric and a table of the means, from the rows of ``torchpwlfd table1 --json``."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from torchpwlfd.viz.plots_common import TAB10, new_figure, save_figure

__all__ = ["plot_method_comparison", "COMPARISON_KEYS"]

COMPARISON_KEYS = ("method", "scenario", "shape", "start_cos", "end_cos", "end_dist", "extent", "time_s")
"""Keys of a row of the comparison of methods (``torchpwlfd table1 --json``)."""

_METRIC_TITLES = {
    "start_cos": "Start Cos (1 is best)",
    "end_cos": "End Cos (1 is best)",
    "end_dist": "End Dist (0 is best)",
    "extent": "Extent",
    "time_s": "Time [s] (lower is better)",
}


def _metric_value(row: Mapping[str, Any], key: str, index: int) -> float:
    value = row[key]
    if value is None:
        return math.nan
    try:
        return float(value)
    except (TypeError, ValueError):
        raise ValueError(f"rows[{index}][{key!r}] must be a number or None, got {value!r}") from None


def plot_method_comparison(
    rows: Sequence[Mapping[str, Any]],
    *,
    metrics: Sequence[str] = ("start_cos", "end_cos", "end_dist", "time_s"),
    table: bool = True,
    title: str | None = None,
    path: str | Path | None = None,
):
    """Comparison of methods across scenarios: grouped bars per metric and a table of means.

    Rows with the same method and scenario (several shapes, repeats) are averaged; the error bar
    is their standard deviation. ``None``/NaN values (a method that failed) are left out. Time is
    drawn on a log scale.

    Args:
        rows: dicts with keys ``method, scenario, shape, start_cos, end_cos, end_dist, extent,
            time_s`` (:data:`COMPARISON_KEYS`), as printed by ``torchpwlfd table1 --json``.
        metrics: which numeric keys get a bar axis, in order.
        table: add a table of the means (one row per method and scenario).
        title: figure title.
        path: also write the figure there.

    Returns:
        The ``matplotlib.figure.Figure``: ``len(metrics)`` bar axes (one ``BarContainer`` per
        method in each), then the table axes when ``table``.

    Raises:
        ValueError: no rows, a row missing a key, a non-numeric metric, an unknown metric.
    """
    rows, metrics = _check_comparison_rows(rows, metrics)
    methods = list(dict.fromkeys(str(r["method"]) for r in rows))
    scenarios = list(dict.fromkeys(str(r["scenario"]) for r in rows))
    values, shapes = _group_rows(rows)
    fig, grid = _comparison_figure(len(metrics), len(values), table)
    for j, metric in enumerate(metrics):
        _draw_metric_bars(fig.add_subplot(grid[0, j]), metric, methods, scenarios, values)
    handles, labels = fig.axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncols=min(len(methods), 6), fontsize="small")
    if table:
        _draw_means_table(fig.add_subplot(grid[1, :]), values, shapes)
    if title is not None:
        fig.suptitle(title)
    if path is not None:
        save_figure(fig, path)
    return fig


def _check_comparison_rows(
    rows: Sequence[Mapping[str, Any]], metrics: Sequence[str]
) -> tuple[list[Mapping[str, Any]], list[str]]:
    rows = list(rows)
    if not rows:
        raise ValueError("rows must hold at least one row")
    metrics = list(metrics)
    for metric in metrics:
        if metric not in COMPARISON_KEYS[3:]:
            raise ValueError(f"metrics entries must be among {COMPARISON_KEYS[3:]}, got {metric!r}")
    for index, row in enumerate(rows):
        if not isinstance(row, Mapping):
            raise TypeError(f"rows[{index}] must be a mapping, got {type(row).__name__}")
        missing = [k for k in COMPARISON_KEYS if k not in row]
        if missing:
            raise ValueError(f"rows[{index}] is missing the key(s) {missing}")
    return rows, metrics


def _group_rows(
    rows: list[Mapping[str, Any]],
) -> tuple[dict[tuple[str, str], dict[str, list[float]]], dict[tuple[str, str], list[str]]]:
    """Per (method, scenario): every numeric metric's values, and the shapes seen, in row order."""
    numeric = COMPARISON_KEYS[3:]
    values: dict[tuple[str, str], dict[str, list[float]]] = {}
    shapes: dict[tuple[str, str], list[str]] = {}
    for index, row in enumerate(rows):
        key = (str(row["method"]), str(row["scenario"]))
        bucket = values.setdefault(key, {m: [] for m in numeric})
        for metric in numeric:
            bucket[metric].append(_metric_value(row, metric, index))
        shapes.setdefault(key, [])
        if str(row["shape"]) not in shapes[key]:
            shapes[key].append(str(row["shape"]))
    return values, shapes


def _stat(
    values: dict[tuple[str, str], dict[str, list[float]]], method: str, scenario: str, metric: str
) -> tuple[float, float]:
    """Mean and standard deviation of the finite values (NaN, 0 when there are none)."""
    data = np.array(values.get((method, scenario), {}).get(metric, []), dtype=float)
    data = data[np.isfinite(data)]
    if data.size == 0:
        return math.nan, 0.0
    return float(data.mean()), float(data.std()) if data.size > 1 else 0.0


def _comparison_figure(n_metrics: int, n_table_rows: int, table: bool):
    """The figure and its grid: a row of bar axes, and a row for the table when ``table``."""
    table_height = 0.28 * (n_table_rows + 1) + 0.4 if table else 0.0
    fig = new_figure((max(8.0, 3.2 * n_metrics), 3.4 + table_height))
    if table:
        grid = fig.add_gridspec(2, n_metrics, height_ratios=[3.4, table_height])
    else:
        grid = fig.add_gridspec(1, n_metrics)
    return fig, grid


def _draw_metric_bars(
    ax: Any,
    metric: str,
    methods: list[str],
    scenarios: list[str],
    values: dict[tuple[str, str], dict[str, list[float]]],
) -> None:
    """One metric: a group of bars per scenario, one bar per method."""
    x = np.arange(len(scenarios))
    width = 0.8 / len(methods)
    for i, method in enumerate(methods):
        stats = [_stat(values, method, s, metric) for s in scenarios]
        means = np.array([s[0] for s in stats])
        errors = np.array([s[1] for s in stats])
        ax.bar(x + (i - (len(methods) - 1) / 2) * width, means, width,
               yerr=errors if errors.any() else None, color=TAB10[i % len(TAB10)], label=method,
               capsize=2)
    if metric == "time_s":
        positive = [v for bucket in values.values() for v in bucket["time_s"] if math.isfinite(v) and v > 0]
        if positive:
            ax.set_yscale("log")
    ax.set_xticks(x, scenarios, rotation=20, ha="right", fontsize="small")
    ax.set_title(_METRIC_TITLES.get(metric, metric), fontsize="medium")
    if metric in ("start_cos", "end_cos"):
        ax.axhline(1.0, color="0.5", lw=0.8, ls=":")


def _draw_means_table(
    ax: Any, values: dict[tuple[str, str], dict[str, list[float]]], shapes: dict[tuple[str, str], list[str]]
) -> None:
    ax.axis("off")
    numeric = COMPARISON_KEYS[3:]
    header = ["method", "scenario", "shape", *numeric]
    cells = []
    for (method, scenario), _ in values.items():
        cells.append([method, scenario, ", ".join(shapes[(method, scenario)]),
                      *(_format(_stat(values, method, scenario, m)[0], m) for m in numeric)])
    tab = ax.table(cellText=cells, colLabels=header, loc="center", cellLoc="center")
    tab.auto_set_font_size(False)
    tab.set_fontsize(8)


def _format(value: float, metric: str) -> str:
    if not math.isfinite(value):
        return "-"
    return f"{value:.3g}" if metric == "extent" else f"{value:.4f}"
