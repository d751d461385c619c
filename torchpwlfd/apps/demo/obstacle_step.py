"""The demo's obstacle step: a pillar on the first via-pose set's tool path, the same via-poses
adapted around it (:func:`torchpwlfd.obstacles.adapt_pose`), both paths solved by IK and replayed
in PyBullet with the pillar loaded."""

from __future__ import annotations

import time
from typing import Any

import torch

from torchpwlfd._c_output import _c_output_discarded
from torchpwlfd.apps.demo.config import OBSTACLE_CLEARANCE_M, OBSTACLE_PILLAR
from torchpwlfd.apps.demo.results import _ObstacleRun, _RobotSetup


def _pillar(tp, robot: str, position: torch.Tensor) -> Any:
    """:data:`OBSTACLE_PILLAR` of ``robot`` standing on the floor (z = 0) under ``position (3,)``."""
    half_width, above = OBSTACLE_PILLAR[robot]
    height = float(position[2]) + above
    centre = torch.stack([position[0], position[1], position.new_tensor(height / 2)])
    return tp.obstacles.Box(position.new_tensor([half_width, half_width, height / 2]), centre)


def _obstacle_step(tp, setup: _RobotSetup, pose_model, adapted: dict[str, Any]) -> _ObstacleRun:
    """The first via-pose set adapted around a pillar on its path; both it and the plain
    adaptation solved by IK and replayed in PyBullet with the pillar loaded."""
    from torchpwlfd.obstacles import adapt_pose

    t, vias = adapted["t"], adapted["vias"]
    first = tp.PoseViaPoints(t=vias.t, position=vias.position[0], quaternion=vias.quaternion[0])
    plain_p, plain_q = adapted["p"][0], adapted["q"][0]
    pillar = _pillar(tp, setup.name, plain_p[t.shape[0] // 2])
    start = time.perf_counter()
    clearance = OBSTACLE_CLEARANCE_M[setup.name]
    around = adapt_pose(pose_model, first, [pillar], clearance, t=t)
    adapt_time = time.perf_counter() - start
    position, quaternion = around(t)
    at_p, _ = around(first.t)
    via_error = torch.nan_to_num((at_p - first.position).norm(dim=-1), nan=0.0)
    both_p, both_q = torch.stack([position, plain_p]), torch.stack([quaternion, plain_q])
    ik = setup.arm.inverse_kinematics(both_p, both_q, q0=setup.q0, times=t)
    with _c_output_discarded():
        report = tp.sim.check_in_pybullet(setup.arm, ik.q, position=both_p, quaternion=both_q, times=t,
                                          obstacles=[pillar])
    ours, plain = report[0], report[1]
    (closest,) = ours.obstacle_distances
    summary = {
        "pillar_half_extents_m": pillar.half_extents.tolist(), "pillar_position_m": pillar.position.tolist(),
        "clearance_m": clearance, "adapt_time_s": adapt_time, **_plain_report(around.report),
        "via_position_error_m": float(via_error.max()),
        "deviation_from_plain_m": float((position - plain_p).norm(dim=-1).max()),
        "ik_reachable_fraction": float(ik.reachable[0].double().mean()),
        "tracking_max_position_error_m": ours.max_position_error_m,
        "collisions": len(ours.obstacle_collisions),
        "colliding_links": sorted({c.link for c in ours.obstacle_collisions}),
        "pybullet_min_distance_m": closest.min_distance, "pybullet_closest_link": closest.link,
        "pybullet_tool_link_min_distance_m": closest.tool_link_min_distance,
        "pybullet_other_links_min_distance_m": closest.other_links_min_distance,
        "plain_collisions": len(plain.obstacle_collisions),
        "plain_colliding_links": sorted({c.link for c in plain.obstacle_collisions}),
    }
    return _ObstacleRun(pillar, position, quaternion, report, summary)


def _plain_report(report) -> dict[str, Any]:
    """The adaptation's own report (one via-pose set) as plain numbers; ``solved`` is the tool point's."""
    return {"solved": bool(report.solved), "kept_clear": report.kept_clear, "min_clearance_m": float(report.min_clearance),
            "iterations": int(report.iterations), "max_acceleration_ratio": float(report.max_acceleration_ratio)}
