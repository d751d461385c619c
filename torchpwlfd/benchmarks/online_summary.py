"""The online benchmark's result: timings over the ticks, events, accuracy at the via times and
the PyBullet replay of the executed joint targets (:mod:`torchpwlfd.benchmarks.online` runs the
ticks)."""

from __future__ import annotations

from collections import Counter
from typing import Any

import numpy as np
import torch

__all__ = ["summarise_run"]


def _opencv_threads() -> int:
    import cv2

    return int(cv2.getNumThreads())


def _stats(values, quantiles=(50, 99)) -> dict[str, float]:
    array = 1e3 * np.asarray(values, dtype=np.float64)
    result = {f"p{p}": float(np.percentile(array, p)) for p in quantiles}
    result["max"] = float(array.max())
    return result


def summarise_run(scene: Any, run: Any, control_hz: float, replay: bool) -> dict[str, Any]:
    """The JSON-ready result: timings over the ticks after the cold start, events, accuracy."""
    from torchpwlfd.online import interpolate_joints

    reports, times, q, robot = run.reports, run.times, run.q, scene.robot
    timed = reports[1:] if len(reports) > 1 else reports
    events = Counter(event.kind for report in reports for event in report.events)
    passed = scene.via_times <= times[-1] + 1e-9
    q_at_vias = interpolate_joints(times, q, scene.via_times[passed])
    fk_p, _ = robot.forward_kinematics(q_at_vias)
    kinematic_error = (fk_p - scene.final_p[passed]).norm(dim=-1)
    result: dict[str, Any] = {
        "device": "cpu",
        "torch_threads": torch.get_num_threads(),
        "opencv_threads": _opencv_threads(),
        "ticks": len(reports),
        "control_hz": control_hz,
        "fit_s": scene.fit_s,
        "cold_start_ms": 1e3 * reports[0].total_s,
        "tick_ms": _stats([r.total_s for r in timed], (50, 90, 99)),
        "detection_ms": _stats([r.detection_s for r in timed]),
        "adaptation_ms": _stats([r.adaptation_s for r in timed]),
        "ik_ms": _stats([r.ik_s for r in timed]),
        "render_ms_p50": float(1e3 * np.median(run.render_s)),
        "events": dict(events),
        "ik_failures": int(sum(not r.ik_ok for r in reports)),
        "jump_rejections": int(events.get("jump_rejected", 0)),
        "kinematic_via_error_m": kinematic_error.tolist(),
        "max_joint_step_rad": float((q[1:] - q[:-1]).abs().max()) if q.shape[0] > 1 else 0.0,
        "targets_within_limits": bool(robot.within_limits(q).all()),
    }
    result["meets_30hz"] = result["tick_ms"]["p99"] <= 1000.0 / 30.0
    if replay and q.shape[0] >= 2:
        result.update(_replay_in_pybullet(scene, times, q, passed))
    return result


def _replay_in_pybullet(scene: Any, times: torch.Tensor, q: torch.Tensor, passed: torch.Tensor) -> dict[str, Any]:
    from torchpwlfd.sim import check_in_pybullet

    vias = [(float(t_v), p_v, q_v) for t_v, p_v, q_v, ok in zip(scene.via_times, scene.final_p, scene.final_q, passed) if ok]
    report = check_in_pybullet(scene.robot, q, times=times, via_points=vias or None, tolerance=(0.01, 0.05))
    errors = report.via_point_position_error.tolist() if vias else []
    return {
        "replay": {
            "via_position_error_m": errors,
            "via_orientation_error_rad": report.via_point_orientation_error.tolist() if vias else [],
            "max_tracking_error_m": report.max_position_error_m,
            "joint_limit_violations": len(report.joint_limit_violations),
            "collisions": len(report.collisions),
        },
        "passes_final_markers_within_1cm": bool(errors) and max(errors) <= 0.01,
    }
