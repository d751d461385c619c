"""The 2-D part of the obstacle benchmark: LASA scenes, the naive baseline, the per-method summary
and the batched run (the scenes and methods are described in :mod:`torchpwlfd.benchmarks.obstacles`)."""

from __future__ import annotations

import statistics
import time
from typing import Any

import torch

__all__ = ["lasa_model", "make_scene", "naive_loop", "bench_2d", "bench_batched"]


def lasa_model(shape: str):
    """(model, demonstration) for the first demonstration of a LASA shape."""
    import torchpwlfd as tp

    demo = tp.data.load_lasa(shape, n_demos=1)[0]
    return tp.GPMovementPrimitive().fit([demo]), demo


def make_scene(model, demo, n_obstacles: int, generator: torch.Generator, *, grid: torch.Tensor,
               clearance_fraction: float = 0.02, radius_range: tuple[float, float] = (0.04, 0.10),
               move_fraction: float = 0.10):
    """One random scene: ``(vias, obstacles (list of Sphere), clearance, extent)``.

    Obstacle centres are points of the obstacle-free adapted path, drawn among those farther than
    ``radius + 3 clearance`` from both via-points.
    """
    import torchpwlfd as tp
    from torchpwlfd.obstacles import Sphere

    y = demo.y
    extent = float((y.amax(0) - y.amin(0)).norm())
    clearance = clearance_fraction * extent
    kw = dict(dtype=y.dtype, device=y.device)
    offsets = (torch.rand((2, 2), generator=generator, **kw) * 2 - 1) * move_fraction * extent
    t_v = torch.stack([demo.t[0], demo.t[-1]])
    y_v = torch.stack([y[0], y[-1]]) + offsets
    vias = tp.ViaPoints(t=t_v, y=y_v)
    path = model.adapt(vias)(grid)  # (T, 2)
    obstacles = []
    for _ in range(n_obstacles):
        radius = (radius_range[0] + (radius_range[1] - radius_range[0]) * float(torch.rand((), generator=generator))) * extent
        far = ((path.unsqueeze(1) - y_v.unsqueeze(0)).norm(dim=-1) > radius + 3 * clearance).all(-1)
        candidates = torch.nonzero(far).reshape(-1)
        if candidates.numel() == 0:
            continue
        pick = candidates[int(torch.randint(candidates.numel(), (), generator=generator))]
        obstacles.append(Sphere(path[pick].clone(), radius))
    return vias, obstacles, clearance, extent


def naive_loop(model, vias, obstacles, clearance: float, grid: torch.Tensor, rounds: int = 40, margin: float = 0.05):
    """The reference: push the deepest penetration out radially as a value via-point, re-adapt.

    Returns ``(path (T, D), solved, rounds used)``.
    """
    import torchpwlfd as tp
    from torchpwlfd.obstacles import signed_distances

    t_v, y_v = vias.t, vias.y
    adapted = model.adapt(vias)
    for used in range(rounds + 1):
        path = adapted(grid)
        phi, grad = signed_distances(obstacles, path)  # (O, T), (O, T, D)
        worst = phi.min()
        if float(worst) >= clearance:
            return path, True, used
        if used == rounds:
            break
        flat = int(phi.argmin())
        o, i = divmod(flat, phi.shape[-1])
        if bool((t_v == grid[i]).any()):
            break  # pushed here already: the re-adaptation cannot move it
        pushed = path[i] + (clearance * (1 + margin) - phi[o, i]) * grad[o, i]
        order = torch.argsort(torch.cat([t_v, grid[i:i + 1]]))
        t_v = torch.cat([t_v, grid[i:i + 1]])[order]
        y_v = torch.cat([y_v, pushed.unsqueeze(0)])[order]
        try:
            adapted = model.adapt(tp.ViaPoints(t=t_v, y=y_v))
        except ValueError:
            break
    return path, False, used


def _percentile(values: list[float], q: float) -> float | None:
    if not values:
        return None
    values = sorted(values)
    return float(values[min(len(values) - 1, int(q * len(values)))])


def _accel(path: torch.Tensor) -> float:
    return float((path[2:] - 2 * path[1:-1] + path[:-2]).norm(dim=-1).max())


def bench_2d(n_obstacles: int, shapes: list[str], scenes_per_shape: int, seed: int = 0, models: dict | None = None) -> dict[str, Any]:
    """Plain, naive and ours on ``len(shapes) x scenes_per_shape`` scenes (one thread)."""
    from torchpwlfd.obstacles import adapt, signed_distances

    g = torch.Generator().manual_seed(seed + 1000 * n_obstacles)
    rows = {"plain": [], "naive": [], "ours": []}
    for shape in shapes:
        model, demo = models[shape] if models is not None and shape in models else lasa_model(shape)
        grid = torch.linspace(float(demo.t[0]), float(demo.t[-1]), 1000, dtype=demo.t.dtype)
        for _ in range(scenes_per_shape):
            vias, obstacles, clearance, extent = make_scene(model, demo, n_obstacles, g, grid=grid)
            begin = time.perf_counter()
            plain = model.adapt(vias)(grid)
            plain_s = time.perf_counter() - begin
            base_acc = _accel(plain)
            phi, _ = signed_distances(obstacles, plain)
            rows["plain"].append(dict(solved=bool(phi.min() >= clearance), time_s=plain_s, accel_ratio=1.0,
                                      deviation=0.0))
            begin = time.perf_counter()
            path, solved, _ = naive_loop(model, vias, obstacles, clearance, grid)
            naive_s = time.perf_counter() - begin
            rows["naive"].append(dict(solved=solved, time_s=naive_s, accel_ratio=_accel(path) / base_acc,
                                      deviation=float((path - plain).norm(dim=-1).max()) / extent))
            begin = time.perf_counter()
            result = adapt(model, vias, obstacles, clearance, t=grid, on_failure="flag")
            path = result(grid)
            ours_s = time.perf_counter() - begin
            rows["ours"].append(dict(solved=bool(result.report.solved), time_s=ours_s,
                                     accel_ratio=float(result.report.max_acceleration_ratio),
                                     deviation=float((path - plain).norm(dim=-1).max()) / extent,
                                     iterations=int(result.report.iterations)))
    return {name: _summarise(r) for name, r in rows.items()}


def _summarise(rows: list[dict]) -> dict[str, Any]:
    times = [r["time_s"] for r in rows]
    solved = [r for r in rows if r["solved"]]
    acc = [r["accel_ratio"] for r in solved]
    dev = [r["deviation"] for r in solved]
    out = dict(scenes=len(rows), solved_percent=100.0 * len(solved) / max(1, len(rows)),
               median_s=_percentile(times, 0.5), p99_s=_percentile(times, 0.99),
               accel_ratio_median=_percentile(acc, 0.5), accel_ratio_max=max(acc) if acc else None,
               deviation_median_extents=_percentile(dev, 0.5), deviation_max_extents=max(dev) if dev else None)
    if rows and "iterations" in rows[0]:
        out["iterations_max"] = max(r["iterations"] for r in rows)
    failed = [r for r in rows if not r["solved"]]
    if failed and "deviation" in failed[0]:
        out["failed_deviation_max_extents"] = max(r["deviation"] for r in failed)
        out["failed_accel_ratio_max"] = max(r["accel_ratio"] for r in failed)
    return out


def bench_batched(shape: str = "Sshape", n_scenes: int = 256, n_obstacles: int = 3, seed: int = 7,
                  models: dict | None = None, repeats: int = 3) -> dict[str, Any]:
    """``n_scenes`` scenes of one shape (same via times; via values and obstacles batched) in one
    call against a Python loop of the same public call over the same scenes, each timed
    ``repeats`` times, alternating, in this process: medians (evaluation on the grid included)."""
    import torchpwlfd as tp
    from torchpwlfd.obstacles import Sphere, adapt

    model, demo = models[shape] if models is not None and shape in models else lasa_model(shape)
    grid = torch.linspace(float(demo.t[0]), float(demo.t[-1]), 1000, dtype=demo.t.dtype)
    g = torch.Generator().manual_seed(seed)
    scenes = [make_scene(model, demo, n_obstacles, g, grid=grid) for _ in range(n_scenes)]
    scenes = [s for s in scenes if len(s[1]) == n_obstacles]
    clearance = scenes[0][2]
    vias = tp.ViaPoints(t=scenes[0][0].t, y=torch.stack([s[0].y for s in scenes]))
    obstacles = [Sphere(torch.stack([s[1][k].center for s in scenes]), torch.stack([s[1][k].radius for s in scenes]))
                 for k in range(n_obstacles)]

    def batched_call():
        result = adapt(model, vias, obstacles, clearance, t=grid, on_failure="flag")
        return result, result(grid)

    def loop_call():
        results = [adapt(model, s[0], s[1], clearance, t=grid, on_failure="flag") for s in scenes]
        return results, torch.stack([r(grid) for r in results])

    batch_times, loop_times = [], []
    for _ in range(max(1, repeats)):
        begin = time.perf_counter()
        batched, out_b = batched_call()
        batch_times.append(time.perf_counter() - begin)
        begin = time.perf_counter()
        loop, out_l = loop_call()
        loop_times.append(time.perf_counter() - begin)
    batch_s, loop_s = statistics.median(batch_times), statistics.median(loop_times)
    return dict(scenes=len(scenes), batched_s=batch_s, loop_s=loop_s, speedup=loop_s / batch_s, repeats=len(batch_times),
                batched_solved_percent=100.0 * float(batched.report.solved.double().mean()),
                loop_solved_percent=100.0 * sum(bool(r.report.solved) for r in loop) / len(loop),
                max_difference=float((out_b - out_l).abs().max()))
