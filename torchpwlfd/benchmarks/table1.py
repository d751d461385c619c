"""The paper's Table I: adapting one 2-D demonstration to moved start/end frames.

Protocol (what :func:`run_table1` does, per LASA shape):

1. **Demonstration.** The first LASA demonstration of the shape (positions in mm, times in s),
   subsampled to ``n_points`` samples evenly spaced in time (both ends kept). The default shape is
   ``"Sshape"``: of the 30 LASA shapes it is the one closest to the paper's S-curve (a single
   stroke, two opposite turns, start and end far apart).
2. **Frames.** U-shaped frames at the endpoints: the start frame sits at the first point and heads
   along the demonstration's initial direction, the end frame at the last point heading along its
   final direction (chords over 2 % of the arc length of the full-resolution demonstration,
   :func:`torchpwlfd.metrics.start_direction`). Every method learns from the demonstration in
   these frames (training is excluded from the timing).
3. **Scenarios.** Each frame is moved *sideways* in its own coordinates (the start frame to its
   right, the end frame to its left) by a fraction of the demonstration's extent ``E`` (bounding-box
   diagonal) and turned about its origin (start clockwise, end counter-clockwise):

   ============  ======================  =====================
   scenario      start frame             end frame
   ============  ======================  =====================
   final near    unchanged               0.12 E, +30 deg
   final far     unchanged               0.50 E, +75 deg
   both near     0.12 E, -30 deg         0.12 E, +30 deg
   both far      0.50 E, -75 deg         0.50 E, +75 deg
   ============  ======================  =====================

   The moved frames' origins are the targets ``P_s``, ``P_e``; their first axes the prescribed
   entry/exit directions.
4. **Methods.** ``"pathwise"`` (ours: ``GPMovementPrimitive`` + ``adapt`` with via-points at the
   first and last demonstrated times, value = frame origin, direction = frame heading),
   ``"tp-gpr"``, ``"tp-gmm"``, ``"tp-promp"``, ``"tp-gmm-synthetic"`` (see
   :mod:`torchpwlfd.baselines`).
5. **Metrics** on a dense grid of ``n_eval`` times over the demonstrated interval
   (:mod:`torchpwlfd.metrics`): Start Cos, End Cos, End Dist (mm), the demonstration's extent
   (mm; End Dist / extent is the scale-free figure), and Time: the median wall time of
   ``repeats`` adaptations (new frames -> trajectory on the grid) after one untimed call whose
   output gives the metrics; training is excluded.

The paper's numbers are kept in :data:`PUBLISHED_TABLE1` as the *published reference only*;
:func:`format_table1` prints them beside the measured ones, never in their place.
"""

from __future__ import annotations

import logging
import math
import statistics
import time
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Sequence

import torch

from torchpwlfd import metrics
from torchpwlfd._validation import check_num_threads, torch_threads
from torchpwlfd.baselines import (
    Frame,
    SyntheticTaskParameterizedGMM,
    TaskParameterizedGMM,
    TaskParameterizedGPR,
    TaskParameterizedMethod,
    TaskParameterizedProMP,
    endpoint_frames,
)

__all__ = [
    "DEFAULT_SHAPE",
    "METHODS",
    "SCENARIOS",
    "PUBLISHED_TABLE1",
    "ROW_KEYS",
    "Scenario",
    "PathwiseMethod",
    "make_method",
    "load_demonstration",
    "scenario_frames",
    "run_table1",
    "summarize",
    "target_failures",
    "format_table1",
]

logger = logging.getLogger(__name__)

DEFAULT_SHAPE = "Sshape"
METHODS = ("pathwise", "tp-gpr", "tp-gmm", "tp-promp", "tp-gmm-synthetic")
ROW_KEYS = ("method", "scenario", "shape", "start_cos", "end_cos", "end_dist", "extent", "time_s")

#: Targets the pathwise method must meet on every scenario and shape.
TARGET_COS = 0.999
TARGET_END_DIST_RELATIVE = 1e-4


@dataclass(frozen=True)
class Scenario:
    """How the frames move: sideways offsets as fractions of the extent, turns in radians.

    Positive offsets move the start frame to its right and the end frame to its left; angles are
    counter-clockwise about the frame's origin.
    """

    name: str
    start_offset: float
    start_rotation: float
    end_offset: float
    end_rotation: float


_NEAR, _FAR = 0.12, 0.50
_NEAR_TURN, _FAR_TURN = math.radians(30.0), math.radians(75.0)
SCENARIOS = (
    Scenario("final near", 0.0, 0.0, _NEAR, _NEAR_TURN),
    Scenario("final far", 0.0, 0.0, _FAR, _FAR_TURN),
    Scenario("both near", _NEAR, -_NEAR_TURN, _NEAR, _NEAR_TURN),
    Scenario("both far", _FAR, -_FAR_TURN, _FAR, _FAR_TURN),
)

#: Published reference (the paper's Table I): Start Cos, End Cos, End Dist, Time (s). The paper
#: reports the baselines for "both far" only. Its End Dist unit is not stated (it is not mm).
PUBLISHED_TABLE1: dict[tuple[str, str], dict[str, float]] = {
    ("pathwise", "final near"): dict(start_cos=0.9899, end_cos=0.9996, end_dist=0.0002, time_s=0.0261),
    ("pathwise", "final far"): dict(start_cos=0.9973, end_cos=0.9997, end_dist=0.0002, time_s=0.0277),
    ("pathwise", "both near"): dict(start_cos=0.9999, end_cos=0.9998, end_dist=0.0002, time_s=0.0249),
    ("pathwise", "both far"): dict(start_cos=0.9997, end_cos=0.9999, end_dist=0.0001, time_s=0.0280),
    ("tp-gpr", "both far"): dict(start_cos=-0.9012, end_cos=0.6987, end_dist=0.4698, time_s=0.4781),
    ("tp-gmm", "both far"): dict(start_cos=0.9125, end_cos=0.513, end_dist=0.7769, time_s=0.0509),
    ("tp-promp", "both far"): dict(start_cos=0.2048, end_cos=0.8799, end_dist=0.4125, time_s=0.0476),
    ("tp-gmm-synthetic", "both far"): dict(start_cos=0.9224, end_cos=0.9012, end_dist=0.0008, time_s=2.0190),
}


class PathwiseMethod(TaskParameterizedMethod):
    """Ours in the benchmark's interface: a GP movement primitive adapted by pathwise conditioning.

    ``fit`` learns ``GPMovementPrimitive(**primitive_options).fit(demonstrations)`` (the frames are
    not needed to learn the shape). ``adapt((start, end), t)`` builds
    ``ViaPoints(t=[t_0, t_1], y=[P_s, P_e], direction=[d_s, d_e])`` from the frames' origins and
    first axes at the first and last demonstrated times and returns ``model.adapt(vias)(t)``.

    Args:
        seed: seed of the primitive's kernel selection.
        **primitive_options: passed to :class:`torchpwlfd.GPMovementPrimitive`.
    """

    name = "pathwise"

    def __init__(self, seed: int = 0, **primitive_options: Any):
        super().__init__()
        self.seed = int(seed)
        self.primitive_options = primitive_options

    def _fit(self, positions: torch.Tensor, t: torch.Tensor, frames: list[list[Frame]]) -> None:
        from torchpwlfd import GPMovementPrimitive
        from torchpwlfd.data import Demonstration

        if len(frames[0]) != 2:
            raise ValueError("PathwiseMethod needs two frames (start, end)")
        demos = [Demonstration(t, y) for y in positions]
        self.model_ = GPMovementPrimitive(seed=self.seed, **self.primitive_options).fit(demos)
        self._via_t = torch.tensor(self._t_range, dtype=torch.float64)

    def _adapt(self, frames: list[Frame], t: torch.Tensor) -> torch.Tensor:
        from torchpwlfd.viapoints import ViaPoints

        vias = ViaPoints(
            t=self._via_t,
            y=torch.stack([frames[0].origin, frames[1].origin]),
            direction=torch.stack([frames[0].direction, frames[1].direction]),
        )
        return self.model_.adapt(vias)(t)


def make_method(name: str, seed: int = 0) -> TaskParameterizedMethod:
    """The benchmark's configuration of each method (unfitted).

    Args:
        name: one of :data:`METHODS`.
        seed: seeds the randomness a method has (the synthetic demonstrations, our kernel
            selection).

    Returns:
        A :class:`~torchpwlfd.baselines.TaskParameterizedMethod`.
    """
    if name == "pathwise":
        return PathwiseMethod(seed=seed)
    if name == "tp-gmm":
        return TaskParameterizedGMM(n_components=10)
    if name == "tp-promp":
        return TaskParameterizedProMP(n_basis=20)
    if name == "tp-gpr":
        return TaskParameterizedGPR(n_components=10)
    if name == "tp-gmm-synthetic":
        return SyntheticTaskParameterizedGMM(
            n_synthetic=30,
            max_offset=0.6,
            max_rotation=math.pi / 2,
            generator=torch.Generator().manual_seed(int(seed)),
            n_components=10,
        )
    raise ValueError(f"method {name!r} is not one of {', '.join(METHODS)}")


def _lasa_demonstration(shape: str):
    from torchpwlfd.data import load_lasa

    return load_lasa(shape, n_demos=1)[0]


def load_demonstration(shape: str = DEFAULT_SHAPE) -> tuple[torch.Tensor, torch.Tensor]:
    """The first LASA demonstration of ``shape`` at full resolution.

    Returns:
        ``(t (N,) seconds, y (N, 2) mm)``.
    """
    demo = _lasa_demonstration(shape)
    return demo.t.to(torch.float64), demo.y.to(torch.float64)


def _subsample(t: torch.Tensor, y: torch.Tensor, n_points: int) -> tuple[torch.Tensor, torch.Tensor]:
    if n_points >= t.shape[0]:
        return t, y
    index = torch.linspace(0, t.shape[0] - 1, n_points, dtype=torch.float64).round().long()
    return t[index], y[index]


def scenario_frames(frames: Sequence[Frame], scenario: Scenario, extent: float) -> tuple[Frame, Frame]:
    """The moved ``(start, end)`` frames of a scenario (see the module docstring).

    Args:
        frames: the demonstration's ``(start, end)`` frames.
        scenario: offsets (fractions of ``extent``) and turns (radians).
        extent: the demonstration's extent (units of the data).

    Returns:
        ``(start, end)`` moved frames.
    """
    start, end = frames
    right = -torch.stack([-start.direction[1], start.direction[0]])
    left = torch.stack([-end.direction[1], end.direction[0]])
    moved_start = start.moved(scenario.start_offset * extent * right, scenario.start_rotation)
    moved_end = end.moved(scenario.end_offset * extent * left, scenario.end_rotation)
    return moved_start, moved_end


def _median_time(call: Callable[[], Any], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        begin = time.perf_counter()
        call()
        times.append(time.perf_counter() - begin)
    return float(statistics.median(times))


def _resolve_shapes(shapes: str | Iterable[str]) -> list[str]:
    from torchpwlfd.data import lasa_shapes

    if isinstance(shapes, str):
        shapes = [shapes]
    shapes = list(shapes)
    if not shapes:
        raise ValueError("shapes must name at least one LASA shape (or 'all')")
    if "all" in shapes:
        return lasa_shapes()
    known = set(lasa_shapes())
    for shape in shapes:
        if not isinstance(shape, str):
            raise TypeError(f"shapes must be strings, got {type(shape).__name__}")
        if shape not in known:
            raise ValueError(f"shapes: {shape!r} is not a LASA shape (see tp.data.lasa_shapes())")
    return shapes


def run_table1(
    shapes: str | Iterable[str] = (DEFAULT_SHAPE,),
    methods: Iterable[str] | None = None,
    repeats: int = 5,
    seed: int = 0,
    *,
    scenarios: Sequence[Scenario] = SCENARIOS,
    n_points: int = 200,
    n_eval: int = 1000,
    num_threads: int | None = None,
) -> list[dict[str, Any]]:
    """Run the Table I protocol (module docstring) and return one row per shape, method, scenario.

    Args:
        shapes: LASA shape names, or ``"all"`` (all 30).
        methods: names from :data:`METHODS`; ``None`` runs all five.
        repeats: timed adaptations per row (the median is reported), >= 1.
        seed: seeds every random choice (synthetic demonstrations, kernel selection): the metrics
            are reproducible for a fixed seed; only ``time_s`` varies between runs.
        scenarios: the frame motions (default :data:`SCENARIOS`).
        n_points: samples of the (subsampled) demonstration the methods learn from.
        n_eval: size of the dense evaluation grid.
        num_threads: torch intra-op threads during the run (restored afterwards); ``None`` leaves
            the setting alone. ``1`` gives steadier timings on a loaded machine.

    Returns:
        JSON-serialisable rows with exactly the keys :data:`ROW_KEYS`: ``method``, ``scenario``,
        ``shape`` (str), ``start_cos``, ``end_cos`` (1 is best), ``end_dist`` (mm, 0 is best),
        ``extent`` (mm, the demonstration's bounding-box diagonal), ``time_s`` (s).

    Raises:
        ValueError / TypeError: unknown shapes or methods, bad counts.
    """
    shape_list = _resolve_shapes(shapes)
    method_list = list(METHODS if methods is None else ([methods] if isinstance(methods, str) else methods))
    if not method_list:
        raise ValueError("methods must name at least one method (or be None for all)")
    for name in method_list:
        if name not in METHODS:
            raise ValueError(f"methods: {name!r} is not one of {', '.join(METHODS)}")
    for name, value, low in (("repeats", repeats, 1), ("n_points", n_points, 10), ("n_eval", n_eval, 10), ("seed", seed, 0)):
        if isinstance(value, bool) or not isinstance(value, int):
            raise TypeError(f"{name} must be an int, got {type(value).__name__}")
        if value < low:
            raise ValueError(f"{name} must be >= {low}, got {value}")
    check_num_threads(num_threads)
    with torch_threads(num_threads):
        rows: list[dict[str, Any]] = []
        for shape in shape_list:
            rows.extend(_run_shape(shape, method_list, scenarios, repeats, seed, n_points, n_eval))
        return rows


def _run_shape(
    shape: str,
    method_list: list[str],
    scenarios: Sequence[Scenario],
    repeats: int,
    seed: int,
    n_points: int,
    n_eval: int,
) -> list[dict[str, Any]]:
    t_full, y_full = load_demonstration(shape)
    frames = endpoint_frames(y_full)
    extent = float(metrics.trajectory_extent(y_full))
    t_train, y_train = _subsample(t_full, y_full, n_points)
    t_eval = torch.linspace(float(t_full[0]), float(t_full[-1]), n_eval, dtype=torch.float64)
    targets = [(scenario, scenario_frames(frames, scenario, extent)) for scenario in scenarios]
    rows = []
    for name in method_list:
        method = make_method(name, seed)
        begin = time.perf_counter()
        method.fit(y_train, t_train, list(frames))
        logger.info("%s on %s: fitted in %.3f s", name, shape, time.perf_counter() - begin)
        for scenario, (start, end) in targets:
            new_frames = [start, end]
            trajectory = method.adapt(new_frames, t_eval).detach().to(torch.float64)
            elapsed = _median_time(lambda: method.adapt(new_frames, t_eval), repeats)
            rows.append(
                {
                    "method": name,
                    "scenario": scenario.name,
                    "shape": shape,
                    "start_cos": float(metrics.start_cos(trajectory, start.direction)),
                    "end_cos": float(metrics.end_cos(trajectory, end.direction)),
                    "end_dist": float(metrics.end_dist(trajectory, start.origin, end.origin)),
                    "extent": extent,
                    "time_s": elapsed,
                }
            )
    return rows


def _check_rows(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    rows = list(rows)
    if not rows:
        raise ValueError("rows is empty")
    for i, row in enumerate(rows):
        if not isinstance(row, dict) or set(row) != set(ROW_KEYS):
            raise ValueError(f"rows[{i}] must be a dict with keys {ROW_KEYS}")
    return rows


def _ordered(values: Iterable[str], order: Sequence[str]) -> list[str]:
    present = list(dict.fromkeys(values))
    return sorted(present, key=lambda v: (order.index(v) if v in order else len(order), v))


_SUMMARY_METRICS = (
    # name, value of a row, worst is the smallest (True) or largest (False)
    ("start_cos", lambda r: r["start_cos"], True),
    ("end_cos", lambda r: r["end_cos"], True),
    ("end_dist_relative", lambda r: r["end_dist"] / r["extent"], False),
    ("time_s", lambda r: r["time_s"], False),
)


def summarize(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """The distribution over shapes, per method and scenario.

    Args:
        rows: rows of :func:`run_table1`.

    Returns:
        One JSON-serialisable dict per (method, scenario) with ``method``, ``scenario``,
        ``n_shapes`` and, for each of ``start_cos``, ``end_cos``, ``end_dist_relative``
        (End Dist / extent) and ``time_s``: ``<metric>_median``, ``<metric>_worst`` (the smallest
        cosine, the largest distance or time) and ``<metric>_worst_shape``.
    """
    rows = _check_rows(rows)
    scenario_order = [s.name for s in SCENARIOS]
    summary = []
    for scenario in _ordered((r["scenario"] for r in rows), scenario_order):
        for method in _ordered((r["method"] for r in rows), METHODS):
            group = [r for r in rows if r["method"] == method and r["scenario"] == scenario]
            if not group:
                continue
            entry: dict[str, Any] = {"method": method, "scenario": scenario, "n_shapes": len({r["shape"] for r in group})}
            for key, value, smallest_is_worst in _SUMMARY_METRICS:
                values = [value(r) for r in group]
                pick = min if smallest_is_worst else max
                worst = pick(range(len(group)), key=lambda i: values[i])
                entry[f"{key}_median"] = float(statistics.median(values))
                entry[f"{key}_worst"] = float(values[worst])
                entry[f"{key}_worst_shape"] = group[worst]["shape"]
            summary.append(entry)
    return summary


def target_failures(rows: Sequence[dict[str, Any]], method: str = "pathwise") -> list[dict[str, Any]]:
    """Rows of ``method`` missing the targets Start/End Cos >= 0.999 or End Dist <= 1e-4 extent."""
    rows = _check_rows(rows)
    return [
        r
        for r in rows
        if r["method"] == method
        and not (
            r["start_cos"] >= TARGET_COS
            and r["end_cos"] >= TARGET_COS
            and r["end_dist"] <= TARGET_END_DIST_RELATIVE * r["extent"]
        )
    ]


def _published_cells(method: str, scenario: str) -> str:
    ref = PUBLISHED_TABLE1.get((method, scenario))
    if ref is None:
        return f"{'-':>8} {'-':>8} {'-':>8} {'-':>8}"
    return f"{ref['start_cos']:8.4f} {ref['end_cos']:8.4f} {ref['end_dist']:8.4f} {ref['time_s']:8.4f}"


def format_table1(rows: Sequence[dict[str, Any]]) -> str:
    """Table I as text: measured numbers, with the paper's published numbers beside them.

    One shape: a row per scenario and method. Several shapes: the distribution over shapes
    (median and worst with its shape, from :func:`summarize`). Pathwise rows missing the targets
    are listed at the end.

    Args:
        rows: rows of :func:`run_table1`.

    Returns:
        The table as a string (the caller prints it).
    """
    rows = _check_rows(rows)
    shapes = list(dict.fromkeys(r["shape"] for r in rows))
    scenario_order = [s.name for s in SCENARIOS]
    lines = []
    published_header = "| published (paper, reference only): StartCos EndCos EndDist Time[s]"
    if len(shapes) == 1:
        lines.append(f"Table I - measured on LASA {shapes[0]!r} (End Dist in mm; extent {rows[0]['extent']:.2f} mm)")
        lines.append(
            f"{'scenario':<11} {'method':<17} {'StartCos':>9} {'EndCos':>9} {'EndDist':>10} "
            f"{'Dist/ext':>9} {'Time[ms]':>9} {published_header}"
        )
        for scenario in _ordered((r["scenario"] for r in rows), scenario_order):
            for method in _ordered((r["method"] for r in rows), METHODS):
                for r in (r for r in rows if r["scenario"] == scenario and r["method"] == method):
                    lines.append(
                        f"{scenario:<11} {method:<17} {r['start_cos']:9.4f} {r['end_cos']:9.4f} {r['end_dist']:10.3g} "
                        f"{r['end_dist'] / r['extent']:9.2g} {1e3 * r['time_s']:9.2f} | {_published_cells(method, scenario)}"
                    )
    else:
        lines.append(f"Table I - distribution over {len(shapes)} LASA shapes: median / worst (shape)")
        width = 19 + max(len(s) for s in shapes)
        lines.append(
            f"{'scenario':<11} {'method':<17} {'StartCos med / worst (shape)':<{width}} "
            f"{'EndCos med / worst (shape)':<{width}} {'EndDist/extent med / worst (shape)':<{width + 2}} "
            f"{'Time[ms] med':>12} {published_header}"
        )
        for entry in summarize(rows):
            cells = []
            for key, fmt, extra in (("start_cos", "7.4f", 0), ("end_cos", "7.4f", 0), ("end_dist_relative", "8.2g", 2)):
                text = (
                    f"{format(entry[key + '_median'], fmt)} / {format(entry[key + '_worst'], fmt)} "
                    f"({entry[key + '_worst_shape']})"
                )
                cells.append(f"{text:<{width + extra}}")
            lines.append(
                f"{entry['scenario']:<11} {entry['method']:<17} {' '.join(cells)} {1e3 * entry['time_s_median']:12.2f} "
                f"| {_published_cells(entry['method'], entry['scenario'])}"
            )
    if any(r["method"] == "pathwise" for r in rows):
        failures = target_failures(rows)
        if failures:
            lines.append(
                f"pathwise misses the targets (cos >= {TARGET_COS}, End Dist <= {TARGET_END_DIST_RELATIVE:g} extent) in "
                f"{len(failures)} case(s):"
            )
            for r in failures:
                lines.append(
                    f"  {r['shape']} / {r['scenario']}: start_cos {r['start_cos']:.6f}, end_cos {r['end_cos']:.6f}, "
                    f"end_dist/extent {r['end_dist'] / r['extent']:.3g}"
                )
        else:
            lines.append(
                f"pathwise meets the targets (cos >= {TARGET_COS}, End Dist <= {TARGET_END_DIST_RELATIVE:g} extent) in every case."
            )
    return "\n".join(lines)
