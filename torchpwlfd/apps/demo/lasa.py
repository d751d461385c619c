"""The demo's LASA part: 2-D handwriting (mm) learned from one and from all demonstrations, adapted
to the paper's four via-point scenarios with headings in one batched update, plus sample paths."""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import torch

from torchpwlfd.apps.demo.config import _DTYPE, _HEADING_CANDIDATES, LASA_SCENARIOS, _Sizes
from torchpwlfd.apps.demo.figures import lasa_figures
from torchpwlfd.apps.demo.recordings import _lasa_recording
from torchpwlfd.apps.demo.results import _LasaAdaptation
from torchpwlfd.apps.demo.steps import _Steps


def _frame_shift(position: torch.Tensor, direction: torch.Tensor, shift: float, turn_deg: float, side: float):
    """A frame (position, unit direction) moved sideways by ``shift`` and turned by ``turn_deg``."""
    normal = torch.stack([-direction[1], direction[0]])  # left of the heading
    angle = math.radians(turn_deg)
    c, s = math.cos(angle), math.sin(angle)
    turned = torch.stack([c * direction[0] - s * direction[1], s * direction[0] + c * direction[1]])
    return position + side * shift * normal, turned


def _lasa_part(tp, out: Path, sizes: _Sizes, shape: str, steps: _Steps, files: dict[str, str]) -> dict[str, Any]:
    # imported before the first step (the helpers import them again, from the module cache): a
    # missing plotting dependency stops the demo here, not inside the figures step
    from torchpwlfd import metrics as geometry  # noqa: F401
    from torchpwlfd.viz import plots  # noqa: F401

    result: dict[str, Any] = {"shape": shape, "unit": "mm"}
    with steps("lasa_load", f"LASA {shape}: loading {sizes.n_demos} demonstrations"):
        demos = tp.data.load_lasa(shape, n_demos=sizes.n_demos, dtype=_DTYPE)
        result["n_demos"] = len(demos)
        result["n_samples_per_demo"] = demos[0].n_samples

    with steps("lasa_fit_one", "LASA: learning from one demonstration (kernel selection)"):
        one, result["one_demo"] = _lasa_fit_one(tp, demos[0])

    with steps("lasa_align", f"LASA: DTW-aligning {len(demos)} demonstrations"):
        start = time.perf_counter()
        aligned = tp.data.align(demos)
        align_time = time.perf_counter() - start

    kernel = sizes.fixed_kernel or "auto"
    with steps("lasa_fit_all", f"LASA: learning from all {len(demos)} aligned demonstrations"):
        model, result["all_demos"] = _lasa_fit_all(tp, aligned, kernel, len(demos), align_time)

    with steps("lasa_adapt", f"LASA: adapting to {len(LASA_SCENARIOS)} via-point sets with headings, "
                             f"{sizes.n_samples} sample paths"):
        run = _lasa_adapt(tp, model, sizes, result)

    with steps("lasa_figures", "LASA: figures"):
        lasa_figures(out, files, run, [s[0] for s in LASA_SCENARIOS], shape=shape, aligned=aligned,
                     mean_one=one.predict(run.t)[0], n_samples=sizes.n_samples,
                     kernels=(result["one_demo"]["kernel"], result["all_demos"]["kernel"]))

    with steps("lasa_rerun", "LASA: Rerun recording lasa.rrd"):
        _lasa_recording(out, files, aligned, run)
    return result


def _lasa_fit_one(tp, demo) -> tuple[Any, dict[str, Any]]:
    """The model of one demonstration (kernel selection) and its summary."""
    start = time.perf_counter()
    one = tp.GPMovementPrimitive(candidates=_HEADING_CANDIDATES).fit(demo)
    fit_one = time.perf_counter() - start
    t_demo = demo.t
    mean_one, var_one = one.predict(t_demo)
    return one, {
        "fit_time_s": fit_one,
        "kernel": one.selection_summary_["kernel"],
        "kernel_probabilities": one.selection_summary_["probabilities"],
        "kernel_selection": one.selection_.summary() if one.selection_ is not None else None,
        "mean_error_mm": float((mean_one - demo.y).norm(dim=-1).max()),
        "noise_std_mm": float(one.noise_.sqrt().mean()),
    }


def _lasa_fit_all(tp, aligned, kernel: str, n_demos: int, align_time: float) -> tuple[Any, dict[str, Any]]:
    """The model of all aligned demonstrations and its summary."""
    start = time.perf_counter()
    model = tp.GPMovementPrimitive(kernel, candidates=_HEADING_CANDIDATES, align=False).fit(aligned)
    fit_all = time.perf_counter() - start
    noise_std = model.noise_.sqrt()  # (N, D) per-sample std of R(t)
    return model, {
        "n_demos": n_demos,
        "align_time_s": align_time,
        "fit_time_s": fit_all,
        "kernel": model.selection_summary_["kernel"],
        "kernel_probabilities": model.selection_summary_["probabilities"],
        "kernel_selection": model.selection_.summary() if model.selection_ is not None else None,
        "noise_std_mm": {"mean": float(noise_std.mean()), "min": float(noise_std.min()), "max": float(noise_std.max())},
    }


def _lasa_via_sets(mean: torch.Tensor, extent: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Start and end via positions and headings `(B, 2, 2)` of every LASA scenario."""
    from torchpwlfd import metrics as geometry

    start_dir = geometry.start_direction(mean)
    end_dir = geometry.end_direction(mean)
    positions, directions = [], []
    for _, s_shift, s_turn, e_shift, e_turn in LASA_SCENARIOS:
        p_s, d_s = _frame_shift(mean[0], start_dir, s_shift * extent, s_turn, side=-1.0)
        p_e, d_e = _frame_shift(mean[-1], end_dir, e_shift * extent, e_turn, side=1.0)
        positions.append(torch.stack([p_s, p_e]))
        directions.append(torch.stack([d_s, d_e]))
    return torch.stack(positions), torch.stack(directions)


def _lasa_adapt(tp, model, sizes: _Sizes, result: dict[str, Any]) -> _LasaAdaptation:
    """One batched adaptation to every scenario and sample paths of the hardest; adds their metrics to ``result``."""
    from torchpwlfd import metrics as geometry

    t0, t1 = model.time_range
    t = torch.linspace(t0, t1, sizes.lasa_grid, dtype=_DTYPE)
    mean, var = model.predict(t)
    extent = float(geometry.trajectory_extent(mean))
    t_via = torch.tensor([t0, t1], dtype=_DTYPE)
    y_via, d_via = _lasa_via_sets(mean, extent)  # (B, 2, 2) each
    vias = tp.ViaPoints(t=t_via, y=y_via, direction=d_via)
    start = time.perf_counter()
    adapted_model = model.adapt(vias)
    adapted = adapted_model(t)  # (B, T, 2)
    adapt_time = time.perf_counter() - start
    via_values = adapted_model(t_via)  # (B, 2, 2)
    via_velocity = adapted_model.derivative(t_via, 1)
    cos_at_via = torch.nn.functional.cosine_similarity(via_velocity, d_via, dim=-1).clamp(-1, 1)
    direction_error = torch.arccos(cos_at_via)  # (B, 2) rad
    via_error = (via_values - y_via).norm(dim=-1)  # (B, 2) mm

    sample_set = len(LASA_SCENARIOS) - 1  # "both far", the hardest
    one_set = tp.ViaPoints(t=t_via, y=y_via[sample_set], direction=d_via[sample_set])
    generator = torch.Generator().manual_seed(0)
    start = time.perf_counter()
    sampled = model.adapt(one_set, n_samples=sizes.n_samples, generator=generator)
    samples = sampled(t)  # (S, T, 2)
    sample_time = time.perf_counter() - start
    sample_via_error = (sampled(t_via) - y_via[sample_set]).norm(dim=-1)  # (S, 2)

    scenarios = _lasa_scenarios(adapted, y_via, d_via, via_error, direction_error)
    result.update({
        "extent_mm": extent,
        "grid_points": sizes.lasa_grid,
        "adapt_time_s": adapt_time,
        "sample_paths": {"n": sizes.n_samples, "scenario": LASA_SCENARIOS[sample_set][0],
                         "time_s": sample_time, "via_error_mm": float(sample_via_error.max())},
        "scenarios": scenarios,
        "via_error_mm": float(via_error.max()),
        "direction_error_rad": float(direction_error.max()),
        "min_cos": min(min(s["start_cos"], s["end_cos"]) for s in scenarios),
        "max_end_dist_mm": max(s["end_dist_mm"] for s in scenarios),
    })
    return _LasaAdaptation(t=t, mean=mean, var=var, t_via=t_via, y_via=y_via, d_via=d_via, vias=vias,
                           adapted=adapted, samples=samples, sample_set=sample_set)


def _lasa_scenarios(adapted, y_via, d_via, via_error, direction_error) -> list[dict[str, Any]]:
    """Per scenario: headings and end distance of its adapted path, and its via errors."""
    from torchpwlfd import metrics as geometry

    scenarios = []
    for b, (name, *_rest) in enumerate(LASA_SCENARIOS):
        path = adapted[b]
        scenarios.append({
            "name": name,
            "start_cos": float(geometry.start_cos(path, d_via[b, 0])),
            "end_cos": float(geometry.end_cos(path, d_via[b, 1])),
            "end_dist_mm": float(geometry.end_dist(path, y_via[b, 0], y_via[b, 1])),
            "via_error_mm": float(via_error[b].max()),
            "direction_error_rad": float(direction_error[b].max()),
        })
    return scenarios
