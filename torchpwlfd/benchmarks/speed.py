"""Speed benchmark behind ``torchpwlfd bench``: learning and adaptation, medians of repetitions.

Sections (each returns a JSON-serialisable dict):

- ``fit``: :meth:`GPMovementPrimitive.fit` on one 500-sample, 7-dimensional pose demonstration
  (position + quaternion components as 7 outputs; ``iiwa/obstacle_1.csv`` of ``$TORCHPWLFD_DATA``
  (:mod:`torchpwlfd.benchmarks.recordings`) resampled where present, else the recording shipped in ``torchpwlfd/assets``) and on 7 LASA ``heee``
  demonstrations x 1000 samples x 2 dimensions, DTW alignment included.
- ``adapt``: one via-point set, 2D, `T = 1000`, `M = 3`: the real-time :class:`Adapter`, a
  repeated via-time layout (the model's factor cache), new via times on every call (everything
  from scratch) on the demonstration's clock, on another fixed grid and on a new grid every call
  (ProMP in alternating blocks with these), the first call in a fresh process, and in the same
  run two references on the same
  data and via-points: an exact re-fit of the GP posterior on demonstrations + via-points (same
  hyperparameters, one Cholesky of `N + M`) and ProMP via-point conditioning from the
  ``movement-primitives`` package (optional; skipped when it is not installed).
- ``batched``: `B = 4096` sets x `T = 500` x `D = 7`, `M = 3`: time, throughput and, as the
  memory floor, the time of writing an output tensor of that size.
- ``scaling``: from-scratch adaptation over `T`, `B`, `M`, `S`, float64 and float32.

- ``threads`` (:mod:`torchpwlfd.benchmarks.threads`): each latency path beside a concurrent
  process with torch's default threads (latency scope on and off) and with one thread.

Latency sections run with ``torch.set_num_threads(1)`` (a control loop's own thread; on two
cores intra-op threads cost more than they bring for `M x T` work); ``batched`` and ``fit`` use
torch's default threads. Both counts are in the output.
"""

from __future__ import annotations

import json
import logging
import statistics
import subprocess
import sys
import time
import warnings
from typing import Any, Callable

import torch

from torchpwlfd._validation import torch_threads

logger = logging.getLogger(__name__)

__all__ = ["run_speed_benchmark", "bench_fit", "bench_adapt", "bench_batched", "bench_scaling", "format_speed"]



def _median(call: Callable[[], Any], repeats: int, warmup: int = 2) -> tuple[float, float]:
    """(median, 99th percentile) wall seconds of ``call``."""
    for _ in range(warmup):
        call()
    times = []
    for _ in range(repeats):
        begin = time.perf_counter()
        call()
        times.append(time.perf_counter() - begin)
    times.sort()
    return float(statistics.median(times)), float(times[min(len(times) - 1, int(0.99 * len(times)))])


def _interleaved(calls: dict[str, Callable[[], Any]], repeats: int, block: int = 20) -> dict[str, tuple[float, float]]:
    """(median, 99th percentile) wall seconds of each call, measured in alternating blocks of
    ``block`` calls so that every contender sees the same phases of a noisy shared machine (a
    ratio of two medians taken minutes apart says more about the machine than the code)."""
    times: dict[str, list[float]] = {name: [] for name in calls}
    for call in calls.values():
        call(), call()  # warm-up
    done = 0
    while done < repeats:
        n = min(block, repeats - done)
        for name, call in calls.items():
            for _ in range(n):
                begin = time.perf_counter()
                call()
                times[name].append(time.perf_counter() - begin)
        done += n
    out = {}
    for name, values in times.items():
        values.sort()
        out[name] = (float(statistics.median(values)), float(values[min(len(values) - 1, int(0.99 * len(values)))]))
    return out


def pose_demonstration_7d(n_samples: int = 500):
    """One pose demonstration as a 7-output :class:`Demonstration` (position + xyzw), resampled."""
    import torchpwlfd as tp

    from torchpwlfd.benchmarks.recordings import data_dir

    root = data_dir()
    path = None if root is None else root / "iiwa" / "obstacle_1.csv"
    source = str(path) if path is not None and path.is_file() else "shipped recording"
    if path is not None and path.is_file():
        pose = tp.data.load_pose_csv(path)
    else:
        from torchpwlfd.sim.recorder import DEFAULT_DEMONSTRATION_CSV

        pose = tp.data.load_pose_csv(DEFAULT_DEMONSTRATION_CSV)
    t = torch.linspace(float(pose.t[0]), float(pose.t[-1]), n_samples, dtype=torch.float64)
    pose = tp.data.resample_pose(pose, t)
    return tp.Demonstration(pose.t, torch.cat([pose.position, pose.quaternion], -1)), source


def _exact_solve(model) -> Callable[[], Any]:
    """One exact solve of a fitted model's training problem, as a callable: the Cholesky factor of
    the `(D, N, N)` kernel matrix plus noise (formed once, outside the timing) and ``K^-1 y``."""
    gram = model.kernel_(model.train_t, model.train_t) + torch.diag_embed(model.train_noise)
    y = model.train_y.unsqueeze(-1)
    return lambda: torch.cholesky_solve(y, torch.linalg.cholesky(gram))


def _fit_and_solve(fit: Callable[[], Any], solve: Callable[[], Any], repeats: int, threads: int | None,
                   solves_per_fit: int = 3) -> tuple[float, float]:
    """Median seconds of ``fit`` and of ``solve`` (under ``threads``, as ``fit`` runs), measured
    alternately (one fit, then ``solves_per_fit`` solves) so that their ratio compares the same
    phases of a noisy shared machine."""
    fits: list[float] = []
    solves: list[float] = []
    fit()
    with torch_threads(threads):
        solve()
    for _ in range(repeats):
        begin = time.perf_counter()
        fit()
        fits.append(time.perf_counter() - begin)
        with torch_threads(threads):
            for _ in range(solves_per_fit):
                begin = time.perf_counter()
                solve()
                solves.append(time.perf_counter() - begin)
    return float(statistics.median(fits)), float(statistics.median(solves))


def bench_fit(repeats: int = 5, num_threads: int | None = 1) -> dict[str, Any]:
    """Median ``fit`` times (seconds) of the two reference learning problems.

    ``num_threads`` is the primitive's option (1 by default; None: torch's current setting). The
    pose fit is also given in units of one exact solve of its own `7 x 500 x 500` training problem
    (Cholesky + ``cholesky_solve``, same threads), measured alternately with it: the ratio is the
    machine-independent number (target <= 15).
    """
    import torchpwlfd as tp

    demo7, source = pose_demonstration_7d(500)
    lasa = tp.data.load_lasa("heee")
    make = lambda: tp.GPMovementPrimitive(num_threads=num_threads)  # noqa: E731
    model = make().fit([demo7])
    pose_median, solve_median = _fit_and_solve(lambda: make().fit([demo7]), _exact_solve(model), repeats, num_threads)
    lasa_median, _ = _median(lambda: make().fit(lasa), repeats, warmup=1)
    align_median, _ = _median(lambda: tp.data.align(lasa), repeats, warmup=0)
    lasa_model = make().fit(lasa)
    return {
        "torch_threads": num_threads or torch.get_num_threads(),
        "pose_500x7_s": pose_median,
        "pose_exact_solve_s": solve_median,
        "pose_fit_over_exact_solve": pose_median / solve_median,
        "pose_source": source,
        "pose_kernel": model.kernel_.spec,
        "lasa_7x1000x2_s": lasa_median,
        "lasa_dtw_align_s": align_median,
        "lasa_kernel": lasa_model.kernel_.spec,
        "targets": {"pose_500x7_s": 0.45, "lasa_7x1000x2_s": 2.0, "pose_fit_over_exact_solve": 15.0},
    }


_FRESH = r"""
import sys, time, torch
torch.set_num_threads(1)
import torchpwlfd as tp
demo = tp.data.load_lasa("heee", n_demos=1)[0]
model = tp.GPMovementPrimitive().fit([demo])
t = demo.t
vias = tp.ViaPoints(t=t[[0, 500, -1]], y=demo.y[[0, 500, -1]] + 5.0)
begin = time.perf_counter()
out = model.adapt(vias)(t)
elapsed = time.perf_counter() - begin
sys.stdout.write(repr(elapsed))
"""


def _refit_posterior_mean(model, t_via: torch.Tensor, y_via: torch.Tensor, grid: torch.Tensor) -> torch.Tensor:
    """Exact GP posterior mean given demonstrations + via-points, same hyperparameters (a reference)."""
    k = model.kernel_
    x = torch.cat([model.train_t, t_via])
    yv = ((y_via - model.y_offset) / model.y_scale).T
    y = torch.cat([model.train_y, yv], -1)
    noise = torch.cat([model.train_noise, torch.full_like(yv, 1e-10)], -1)
    chol = torch.linalg.cholesky(k(x, x) + torch.diag_embed(noise))
    alpha = torch.cholesky_solve(y.unsqueeze(-1), chol)
    return (k(grid, x) @ alpha).squeeze(-1).T * model.y_scale + model.y_offset


def bench_adapt(repeats: int = 300, fresh_process: bool = True) -> dict[str, Any]:
    """Latency of adapting one 2D primitive (`T = 1000`, `M = 3`) and of two references."""
    import torchpwlfd as tp

    out: dict[str, Any] = {}
    with torch_threads(1):
        case = _AdaptCase(tp)
        _time_adapters(case, repeats, out)
        _time_from_scratch(case, repeats, out)
        _time_references(case, repeats, out)
    if fresh_process:
        out["first_call_fresh_process_s"] = _first_call_fresh_process()
    ref = out.get("promp_p50_s")
    base = out["from_scratch_p50_s"]
    out["ratios"] = {
        "exact_refit_over_ours_from_scratch": out["exact_refit_p50_s"] / base,
        "promp_over_ours_from_scratch": (ref / base) if ref else None,
        "promp_over_ours_from_scratch_other_grid": (ref / out["from_scratch_other_grid_p50_s"]) if ref else None,
        "from_scratch_over_cached": base / out["cached_adapter_p50_s"],
    }
    out["torch_threads"] = 1
    out["targets"] = {"cached_adapter_p50_s": 1e-4, "from_scratch_p50_s": 5e-4, "first_call_fresh_process_s": 0.02}
    return out


class _AdaptCase:
    """What :func:`bench_adapt` times: one LASA ``heee`` primitive, three via-points, and the moved
    via values handed out one per call (``next_values``); ``g`` draws the benchmark's randomness."""

    def __init__(self, tp: Any):
        self.tp = tp
        self.demo = tp.data.load_lasa("heee", n_demos=1)[0]
        self.model = tp.GPMovementPrimitive().fit([self.demo])
        self.t = self.demo.t
        idx = [0, 500, len(self.t) - 1]
        self.t_via = self.t[idx].clone()
        self.y_via = self.demo.y[idx] + torch.tensor([[5.0, -3.0], [4.0, 6.0], [-6.0, 2.0]], dtype=torch.float64)
        self.g = torch.Generator().manual_seed(0)
        self.moves = [self.y_via + torch.randn(3, 2, generator=self.g, dtype=torch.float64) for _ in range(16)]
        self.i = 0

    def next_values(self) -> torch.Tensor:
        self.i += 1
        return self.moves[self.i % len(self.moves)]


def _time_adapters(case: _AdaptCase, repeats: int, out: dict[str, Any]) -> None:
    """The cached adapter, the sampled adapter (set-up and update) and ``adapt`` at repeated times."""
    tp, model, t, t_via, next_values = case.tp, case.model, case.t, case.t_via, case.next_values
    adapter = model.adapter(t_via, t)
    out["cached_adapter_p50_s"], out["cached_adapter_p99_s"] = _median(lambda: adapter.update(next_values()), repeats)
    begin = time.perf_counter()
    sampled = model.adapter(t_via, t, n_samples=16, generator=torch.Generator().manual_seed(0))
    out["sampled_adapter_setup_s"] = time.perf_counter() - begin
    out["sampled_adapter_p50_s"], out["sampled_adapter_p99_s"] = _median(lambda: sampled.update(next_values()), repeats)
    out["repeated_times_p50_s"], out["repeated_times_p99_s"] = _median(
        lambda: model.adapt(tp.ViaPoints(t=t_via, y=next_values()))(t), repeats)


def _time_from_scratch(case: _AdaptCase, repeats: int, out: dict[str, Any]) -> None:
    """``adapt`` at new via times on three kinds of grid, against ProMP conditioning where installed."""
    tp, model, t, next_values = case.tp, case.model, case.t, case.next_values
    lo, hi = float(t[0]), float(t[-1])
    new_times = [torch.sort(lo + (hi - lo) * torch.rand(3, generator=case.g, dtype=torch.float64)).values for _ in range(64)]

    # grids: the demonstration's clock (the training inputs: the cross-covariance comes with the
    # kernel call that gives the mean at the via times), one other fixed grid (prepared from the
    # last evaluation, as in a control loop), and a new grid on every call (nothing prepared)
    step = (hi - lo) / (len(t) - 1)
    other = torch.linspace(lo + 0.37 * step, hi - 0.37 * step, len(t), dtype=torch.float64)
    fresh_grids = [torch.linspace(lo, hi - (k + 1) * 1e-3 * step, len(t), dtype=torch.float64) for k in range(64)]

    def scratch(grid=None):
        case.i += 1
        if grid is None:
            grid = fresh_grids[case.i % 64]
        return model.adapt(tp.ViaPoints(t=new_times[case.i % 64], y=next_values()))(grid)

    contenders = {"from_scratch": lambda: scratch(t), "from_scratch_other_grid": lambda: scratch(other)}
    promp = _promp_condition(case.demo, case.t_via, case.y_via)
    if promp is not None:
        contenders["promp"] = promp
    for name, (p50, p99) in _interleaved(contenders, repeats).items():
        out[f"{name}_p50_s"], out[f"{name}_p99_s"] = p50, p99
    # apart from the others (it would push their grids out of the model's cache of 4): the
    # learned mean on a grid never seen before costs T x N kernel evaluations per dimension
    out["from_scratch_new_grid_p50_s"], out["from_scratch_new_grid_p99_s"] = _median(
        lambda: scratch(None), max(10, repeats // 10))
    fresh = fresh_grids[0] - 0.5e-3 * step
    out["learned_mean_new_grid_s"], _ = _median(lambda: model.posterior_state().mean(fresh), max(10, repeats // 10))
    if promp is None:
        out["promp_p50_s"], out["promp_note"] = None, "movement-primitives not installed"


def _time_references(case: _AdaptCase, repeats: int, out: dict[str, Any]) -> None:
    """The exact re-fit reference (and how far it is from ours) and ``adapt`` with direction via-points."""
    tp, model, t, t_via, y_via = case.tp, case.model, case.t, case.t_via, case.y_via
    # the same via-points with two references
    out["exact_refit_p50_s"], _ = _median(lambda: _refit_posterior_mean(model, t_via, case.next_values(), t), max(10, repeats // 10))
    # the re-fit equals our update with the posterior kernel (Matheron's rule)
    ours = model.adapt(tp.ViaPoints(t=t_via, y=y_via, noise=1e-10 * model.y_scale**2), kernel="posterior")(t)
    out["refit_max_difference"] = float((ours - _refit_posterior_mean(model, t_via, y_via, t)).abs().max())
    with_dir = tp.ViaPoints(t=t_via[[0, 2]], y=y_via[[0, 2]], direction=torch.tensor([[1.0, 0.0], [0.0, 1.0]], dtype=torch.float64))
    out["direction_repeated_times_p50_s"], _ = _median(lambda: model.adapt(with_dir)(t), repeats)


def _first_call_fresh_process() -> float:
    """Median over three fresh Python processes of the first adaptation (:data:`_FRESH`), s."""
    runs = []
    for _ in range(3):
        done = subprocess.run([sys.executable, "-c", _FRESH], capture_output=True, text=True, timeout=300)
        if done.returncode != 0:
            raise RuntimeError(f"fresh-process benchmark failed: {done.stderr[-2000:]}")
        runs.append(float(done.stdout.strip().splitlines()[-1]))
    return float(statistics.median(runs))


def _promp_condition(demo, t_via: torch.Tensor, y_via: torch.Tensor) -> Callable[[], Any] | None:
    """ProMP via-point conditioning (movement-primitives) on the same data, as a callable; None
    when the package is not installed."""
    try:
        from movement_primitives.promp import ProMP
    except ImportError:
        return None
    import numpy as np

    t = demo.t.numpy()
    y = demo.y.numpy()
    promp = ProMP(n_dims=2, n_weights_per_dim=30)
    promp.imitate([t.copy(), t.copy()], [y, y + 1e-3])  # two copies: ProMP needs a weight covariance
    t_v = t_via.numpy()
    y_v = y_via.numpy()

    def condition():
        p = promp
        for m in range(len(t_v)):
            p = p.condition_position(y_v[m], y_cov=np.eye(2) * 1e-6, t=float(t_v[m]), t_max=float(t[-1]))
        return p.mean_trajectory(t.copy())  # a copy: it normalises time arrays in place

    return condition


def bench_batched(B: int = 4096, T: int = 500, M: int = 3, repeats: int = 5) -> dict[str, Any]:
    """Adapting `B` via-point sets of a 7-output primitive on a `T` grid at once."""
    import torchpwlfd as tp

    demo7, _ = pose_demonstration_7d(500)
    model = tp.GPMovementPrimitive(kernel="matern52").fit([demo7])
    lo, hi = model.time_range
    t = torch.linspace(lo, hi, T, dtype=torch.float64)
    t_via = torch.linspace(lo, hi, M + 2, dtype=torch.float64)[1:-1]
    base = model.predict(t_via)[0]
    g = torch.Generator().manual_seed(1)
    y = base + 0.02 * torch.randn(B, M, 7, generator=g, dtype=torch.float64)
    vias = tp.ViaPoints(t=t_via, y=y)
    adapted_median, _ = _median(lambda: model.adapt(vias)(t), repeats, warmup=1)
    adapter = model.adapter(t_via, t)
    adapter_median, _ = _median(lambda: adapter.update(y), repeats, warmup=1)
    prior = model.predict(t)[0]
    out_buffer = torch.empty(B, T, 7, dtype=torch.float64)
    floor, _ = _median(lambda: out_buffer.copy_(prior.expand(B, T, 7)), repeats, warmup=1)
    return {
        "torch_threads": torch.get_num_threads(),
        "B": B, "T": T, "D": 7, "M": M,
        "adapt_s": adapted_median,
        "adapter_update_s": adapter_median,
        "adaptations_per_s": B / min(adapted_median, adapter_median),
        "output_write_floor_s": floor,
        "output_megabytes": B * T * 7 * 8 / 1e6,
        "target_s": 0.1,
    }


def bench_scaling(repeats: int = 20) -> list[dict[str, Any]]:
    """From-scratch adaptation time over grid size, batch, via-points and samples; both dtypes."""
    import torchpwlfd as tp

    rows = []
    demo = tp.data.load_lasa("heee", n_demos=1)[0]
    model64 = tp.GPMovementPrimitive().fit([demo])
    model32 = tp.GPMovementPrimitive().fit([demo]).to(torch.float32)
    lo, hi = model64.time_range
    cases = [dict(T=T, B=1, M=3, S=0) for T in (100, 1000, 10000)]
    cases += [dict(T=1000, B=B, M=3, S=0) for B in (64, 1024)]
    cases += [dict(T=1000, B=1, M=M, S=0) for M in (1, 10, 30)]
    cases += [dict(T=1000, B=1, M=3, S=S) for S in (16, 128)]
    g = torch.Generator().manual_seed(2)
    # timings only: float32 with many via-points warns that it misses them (tested elsewhere)
    with torch_threads(1), warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        for case in cases:
            for dtype, model in ((torch.float64, model64), (torch.float32, model32)):
                t = torch.linspace(lo, hi, case["T"], dtype=dtype)
                t_via = torch.linspace(lo, hi, case["M"] + 2, dtype=dtype)[1:-1]
                y = model64.predict(t_via.double())[0].to(dtype) + torch.randn(
                    case["B"], case["M"], 2, generator=g).to(dtype)
                vias = tp.ViaPoints(t=t_via, y=y if case["B"] > 1 else y[0])
                def call(model=model, vias=vias, t=t, s=case["S"]):
                    model.posterior_state().clear_factors()  # from scratch: no factors kept from the last call
                    if s:
                        return model.adapt(vias, n_samples=s, generator=torch.Generator().manual_seed(0), n_features=256)(t)
                    return model.adapt(vias)(t)
                median, _ = _median(call, max(3, repeats // (4 if case["S"] else 1)), warmup=1)
                rows.append({**case, "dtype": str(dtype).replace("torch.", ""), "p50_s": median})
    return rows


def run_speed_benchmark(sections: tuple[str, ...] = ("fit", "adapt", "batched", "scaling"), quick: bool = False) -> dict[str, Any]:
    """Run the named sections; ``quick`` shrinks repetitions and sizes (for smoke runs)."""
    out: dict[str, Any] = {"torch": torch.__version__, "cpu_threads_default": torch.get_num_threads()}
    for name in sections:
        begin = time.perf_counter()
        if name == "fit":
            out["fit"] = bench_fit(repeats=2 if quick else 5)
            out["fit_default_threads"] = bench_fit(repeats=2 if quick else 5, num_threads=None)
        elif name == "adapt":
            out["adapt"] = bench_adapt(repeats=30 if quick else 300, fresh_process=not quick)
        elif name == "batched":
            out["batched"] = bench_batched(B=256 if quick else 4096, repeats=2 if quick else 5)
        elif name == "scaling":
            out["scaling"] = bench_scaling(repeats=3 if quick else 20)
        elif name == "ik":
            from torchpwlfd.benchmarks.ik import run_ik_benchmark

            with torch_threads(1):
                out["ik"] = run_ik_benchmark(B=4 if quick else 32, T=50 if quick else 200, repeats=1 if quick else 3)
        elif name == "online":
            from torchpwlfd.benchmarks.online import run_online_benchmarks

            with torch_threads(1):
                out["online"] = run_online_benchmarks(quick=quick)
        elif name == "threads":
            from torchpwlfd.benchmarks.threads import run_thread_benchmark

            out["threads"] = run_thread_benchmark(quick=quick)
        elif name == "obstacles":
            from torchpwlfd.benchmarks.obstacles import run_obstacle_benchmark

            out["obstacles"] = run_obstacle_benchmark(quick=quick)
            from torchpwlfd.benchmarks.obstacles_arm import run_arm_obstacle_benchmark

            out["obstacles_arm"] = run_arm_obstacle_benchmark(quick=quick)
        else:
            raise ValueError(f"unknown benchmark section {name!r}; choose from fit, adapt, batched, scaling, ik, online, obstacles, threads")
        logger.info("benchmark section %s took %.1f s", name, time.perf_counter() - begin)
    return out


def _ms(x: float | None) -> str:
    return "n/a" if x is None else f"{1e3 * x:.3f} ms"


def _format_online(online: dict[str, Any]) -> list[str]:
    """Per preset: tick p50/p99 and the split; the iiwa's full result as JSON (the earlier format)."""
    lines = []
    for name, r in online.get("robots", {}).items():
        if "skipped" in r:
            lines.append(f"  {name}: skipped ({r['skipped']})")
            continue
        tick = r["tick_ms"]
        lines.append(
            f"  {name}: tick p50 {tick['p50']:.2f} / p90 {tick['p90']:.2f} / p99 {tick['p99']:.2f} / max {tick['max']:.2f} ms"
            f"   (target p99 <= 20 ms) over {r['ticks']} ticks at {r['control_hz']:g} Hz;"
            f" detection {r['detection_ms']['p50']:.2f}, adaptation {r['adaptation_ms']['p50']:.2f},"
            f" IK {r['ik_ms']['p50']:.2f} ms p50; IK failures {r['ik_failures']};"
            f" replay within 1 cm: {r.get('passes_final_markers_within_1cm', 'n/a')}")
    body = {key: value for key, value in online.items() if key != "robots"}
    if body:
        lines.append("  " + json.dumps(body, default=str)[:2000])
    return lines


def format_speed(result: dict[str, Any]) -> str:
    """A readable report of :func:`run_speed_benchmark`'s result."""
    lines = [f"torch {result['torch']}, default threads {result['cpu_threads_default']}"]
    if "obstacles" in result:
        from torchpwlfd.benchmarks.obstacles import format_obstacles

        lines += format_obstacles(result["obstacles"])
    if "obstacles_arm" in result:
        from torchpwlfd.benchmarks.obstacles_arm import format_arm_obstacles

        lines += format_arm_obstacles(result["obstacles_arm"])
    if "fit" in result:
        lines += _format_fit(result)
    if "adapt" in result:
        lines += _format_adapt(result["adapt"])
    if "batched" in result:
        b = result["batched"]
        lines += ["", f"batched: B = {b['B']} x T = {b['T']} x D = 7, M = {b['M']} ({b['torch_threads']} threads):",
                  f"  adapt: {b['adapt_s'] * 1e3:.1f} ms, Adapter.update: {b['adapter_update_s'] * 1e3:.1f} ms"
                  f"   ({b['adaptations_per_s']:.0f} adaptations/s; target <= 100 ms)",
                  f"  writing the {b['output_megabytes']:.0f} MB output alone: {b['output_write_floor_s'] * 1e3:.1f} ms"]
    if "scaling" in result:
        lines += ["", "scaling (from scratch: new factors every call; one thread, p50):", "  T      B     M   S    float64      float32"]
        rows = result["scaling"]
        for i in range(0, len(rows), 2):
            a, b = rows[i], rows[i + 1]
            lines.append(f"  {a['T']:<6} {a['B']:<5} {a['M']:<3} {a['S']:<4} {_ms(a['p50_s']):>11}  {_ms(b['p50_s']):>11}")
    if "ik" in result:
        lines += ["", "ik:", "  " + json.dumps(result["ik"], default=str)[:2000]]
    if "online" in result:
        lines += ["", "online:"] + _format_online(result["online"])
    if "threads" in result:
        from torchpwlfd.benchmarks.threads import format_threads

        lines += format_threads(result["threads"])
    return "\n".join(lines)


def _format_fit(result: dict[str, Any]) -> list[str]:
    """The fit section: one thread, then (where measured) the default threads."""
    lines: list[str] = []
    f = result["fit"]
    lines += ["", f"fit (median, {f['torch_threads']} thread):",
              f"  pose 500 x 7 ({f['pose_kernel']}): {f['pose_500x7_s']:.3f} s   (target <= 0.45 s)",
              f"    = {f['pose_fit_over_exact_solve']:.1f} exact 7 x 500 x 500 solves ({1e3 * f['pose_exact_solve_s']:.1f} ms each,"
              " measured alternately; target <= 15)",
              f"  LASA heee 7 x 1000 x 2, DTW included ({f['lasa_kernel']}): {f['lasa_7x1000x2_s']:.3f} s   (target <= 2 s;"
              f" DTW alone {f['lasa_dtw_align_s']:.3f} s)"]
    if "fit_default_threads" in result:
        f = result["fit_default_threads"]
        lines += [f"  with {f['torch_threads']} threads: pose {f['pose_500x7_s']:.3f} s"
                  f" ({f['pose_fit_over_exact_solve']:.1f} exact solves), LASA {f['lasa_7x1000x2_s']:.3f} s"]
    return lines


def _format_adapt(a: dict[str, Any]) -> list[str]:
    """The adapt section: our adaptations, the references and the ratios."""
    lines: list[str] = []
    lines += ["", "adapt, 2D, T = 1000, M = 3, one thread (p50 / p99):",
              f"  Adapter.update (cached weights): {_ms(a['cached_adapter_p50_s'])} / {_ms(a['cached_adapter_p99_s'])}   (target <= 0.1 ms)",
              f"    with 16 sample paths:          {_ms(a['sampled_adapter_p50_s'])} / {_ms(a['sampled_adapter_p99_s'])}"
              f"   (paths drawn once: {_ms(a['sampled_adapter_setup_s'])})",
              f"  adapt, repeated via times:       {_ms(a['repeated_times_p50_s'])} / {_ms(a['repeated_times_p99_s'])}",
              f"  adapt, new via times (scratch):  {_ms(a['from_scratch_p50_s'])} / {_ms(a['from_scratch_p99_s'])}   (target <= 0.5 ms;"
              " grid = the demonstration's clock)",
              f"    on another fixed grid:         {_ms(a['from_scratch_other_grid_p50_s'])} / {_ms(a['from_scratch_other_grid_p99_s'])}",
              f"    on a new grid every call:      {_ms(a['from_scratch_new_grid_p50_s'])} / {_ms(a['from_scratch_new_grid_p99_s'])}"
              f"   (the learned mean on a new grid alone: {_ms(a['learned_mean_new_grid_s'])})",
              f"  with 2 headings, repeated times: {_ms(a['direction_repeated_times_p50_s'])}",
              f"  exact GP re-fit (reference):     {_ms(a['exact_refit_p50_s'])}   (max difference {a['refit_max_difference']:.2e})",
              f"  ProMP conditioning (reference):  {_ms(a.get('promp_p50_s'))}"]
    if "first_call_fresh_process_s" in a:
        lines.append(f"  first call, fresh process:       {_ms(a['first_call_fresh_process_s'])}   (target <= 20 ms)")
    r = a["ratios"]
    lines.append("  ratios vs ours from scratch: re-fit x{:.1f}, ProMP {} (other fixed grid: {})".format(
        r["exact_refit_over_ours_from_scratch"],
        "n/a" if r["promp_over_ours_from_scratch"] is None else f"x{r['promp_over_ours_from_scratch']:.2f}",
        "n/a" if r["promp_over_ours_from_scratch_other_grid"] is None
        else f"x{r['promp_over_ours_from_scratch_other_grid']:.2f}"))
    lines.append("  (ours on both grids and ProMP measured in alternating blocks of 20 calls, same via-points)")
    return lines
