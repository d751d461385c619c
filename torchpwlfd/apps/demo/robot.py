"""The demo's robot part: a full-pose primitive learned from a demonstration in the robot's reach,
adapted to a batch of via-pose sets, turned into joint targets by batched IK and replayed in
PyBullet; then the obstacle step, the figures and the recording."""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import torch

from torchpwlfd._c_output import _c_output_discarded, _import_pybullet_quietly
from torchpwlfd.apps.demo.config import (_DTYPE, _FIT_MESSAGES, ADAM_SCENARIOS, IIWA_SCENARIOS, OBSTACLE_CLEARANCE_M,
                                         _Sizes)
from torchpwlfd.apps.demo.figures import robot_figures
from torchpwlfd.apps.demo.obstacle_step import _obstacle_step
from torchpwlfd.apps.demo.recordings import _robot_recording
from torchpwlfd.apps.demo.results import _RobotSetup
from torchpwlfd.apps.demo.steps import _Steps
from torchpwlfd.robots.presets import (ADAM_DEMO_DURATION_S, ADAM_DEMO_RATE_HZ, ADAM_JOINT_WAYPOINTS,
                                       PANDA_BASE_POSITION, PANDA_TOOL_QUATERNION, adam_demonstration)


def _demonstration_csv() -> Path:
    from importlib.resources import files as package_files

    path = Path(str(package_files("torchpwlfd") / "assets" / "iiwa_recorded_demo.csv"))
    if not path.is_file():
        raise FileNotFoundError(f"the shipped iiwa demonstration {str(path)!r} is missing; reinstall torchpwlfd")
    return path


def _robot_setup(tp, robot: str, urdf_path: str | None) -> _RobotSetup:
    """The arm of ``robot`` placed for its demonstration: the shipped iiwa recording for the iiwa
    and the Panda (its base moved by :data:`PANDA_BASE_POSITION`), a generated one for ADAM."""
    if robot == "adam":
        arm = tp.robots.adam(arm="right", urdf_path=urdf_path)
        demo, q_demo = adam_demonstration(arm)
        source = ("generated: minimum-jerk joint motion through ADAM_JOINT_WAYPOINTS "
                  f"({ADAM_DEMO_DURATION_S} s at {ADAM_DEMO_RATE_HZ} Hz), forward kinematics of ADAM's right arm")
        info = {"arm": "right", "joint_waypoints_rad": [list(w) for w in ADAM_JOINT_WAYPOINTS]}
        return _RobotSetup(robot, arm, demo, source, ADAM_SCENARIOS, q_demo[0], info)
    path = _demonstration_csv()
    demo = tp.data.load_pose_csv(path, dtype=_DTYPE)
    source = f"torchpwlfd/assets/{path.name}"
    if robot == "panda":
        arm = tp.robots.panda(base_position=PANDA_BASE_POSITION, tool_quaternion=PANDA_TOOL_QUATERNION,
                              urdf_path=urdf_path)
    else:
        arm = tp.robots.IIWA(urdf_path=urdf_path)
    info = {"base_position_m": arm.base_position.tolist(), "tool_quaternion_xyzw": arm.tool_quaternion.tolist()}
    return _RobotSetup(robot, arm, demo, source, IIWA_SCENARIOS, None, info)


def _adam_demonstration(tp, arm) -> tuple[Any, torch.Tensor]:
    """:func:`torchpwlfd.robots.presets.adam_demonstration` (the pose demonstration and its joints),
    under the name and signature the demo's callers used before the placements moved there."""
    return adam_demonstration(arm)


def _robot_fit(tp, setup: _RobotSetup, sizes: _Sizes) -> tuple[Any, dict[str, Any]]:
    """The pose primitive learned from ``setup.demo``, and what metrics.json says about it."""
    from torchpwlfd.orientation import geodesic_distance

    demo = setup.demo
    start = time.perf_counter()
    pose_model = tp.PoseMovementPrimitive(kernel=sizes.fixed_kernel or "auto").fit([demo])
    fit_time = time.perf_counter() - start
    learned_p, learned_q = pose_model.predict(demo.t)
    summary = pose_model.gp.selection_summary_
    return pose_model, {
        "robot": setup.name,
        "joints": list(setup.arm.joint_names),
        "demonstration": setup.source,
        **setup.info,
        "n_samples": demo.n_samples,
        "duration_s": demo.duration,
        "fit_time_s": fit_time,
        "kernel": summary["kernel"],
        "kernel_probabilities": summary["probabilities"],
        "mean_position_error_m": float((learned_p - demo.position).norm(dim=-1).max()),
        "mean_orientation_error_rad": float(geodesic_distance(learned_q, demo.quaternion).max()),
    }


def _via_poses(tp, pose_model, duration: float, scenarios: tuple) -> Any:
    """One via-pose set per scenario at start, mid and end time: the start kept where the robot
    is, the goal moved and turned about the world z axis, the mid pose raised or free."""
    from torchpwlfd.orientation import quaternion_multiply

    t_via = torch.tensor([0.0, 0.5 * duration, duration], dtype=_DTYPE)
    p_learned, q_learned = pose_model.predict(t_via)
    positions, quaternions = [], []
    nan3 = torch.full((3,), float("nan"), dtype=_DTYPE)
    nan4 = torch.full((4,), float("nan"), dtype=_DTYPE)
    for _, shift, turn_deg, lift in scenarios:
        half = math.radians(turn_deg) / 2
        turn = torch.tensor([0.0, 0.0, math.sin(half), math.cos(half)], dtype=_DTYPE)
        goal_p = p_learned[2] + torch.tensor(shift, dtype=_DTYPE)
        goal_q = quaternion_multiply(turn, q_learned[2])
        if lift is None:
            mid_p = nan3  # free: only start and goal constrain this set
        else:
            mid_p = p_learned[1] + torch.tensor([0.0, 0.0, lift], dtype=_DTYPE)
        positions.append(torch.stack([p_learned[0], mid_p, goal_p]))
        quaternions.append(torch.stack([q_learned[0], nan4, goal_q]))
    return tp.PoseViaPoints(t=t_via, position=torch.stack(positions), quaternion=torch.stack(quaternions))


def _robot_adapt(tp, pose_model, setup: _RobotSetup, sizes: _Sizes, scenarios: tuple) -> dict[str, Any]:
    """Adapt to the scenarios' via-pose sets in one batched update; the adapted poses on a grid and
    their errors at the via times (NaN-free: free parts count as 0)."""
    from torchpwlfd.orientation import geodesic_distance

    duration = setup.demo.duration
    t = torch.linspace(0.0, duration, sizes.iiwa_grid, dtype=_DTYPE)
    vias = _via_poses(tp, pose_model, duration, scenarios)
    start = time.perf_counter()
    adapted_model = pose_model.adapt(vias)
    adapted_p, adapted_q = adapted_model(t)  # (B, T, 3), (B, T, 4)
    adapt_time = time.perf_counter() - start
    at_p, at_q = adapted_model(vias.t)
    position_error = torch.nan_to_num((at_p - vias.position).norm(dim=-1), nan=0.0)
    given_q = ~torch.isnan(vias.quaternion).any(-1)
    orientation_error = geodesic_distance(at_q, torch.nan_to_num(vias.quaternion))
    orientation_error = torch.where(given_q, orientation_error, torch.zeros_like(orientation_error))
    return {"t": t, "vias": vias, "p": adapted_p, "q": adapted_q, "time_s": adapt_time,
            "position_error": position_error, "orientation_error": orientation_error}


def _robot_part(tp, out: Path, sizes: _Sizes, steps: _Steps, files: dict[str, str],
                robot: str = "iiwa", urdf_path: str | None = None) -> dict[str, Any]:
    with steps(f"{robot}_fit", f"{robot}: {_FIT_MESSAGES[robot]}"):
        setup = _robot_setup(tp, robot, urdf_path)
        pose_model, result = _robot_fit(tp, setup, sizes)
        result["unit"] = "m, rad"

    scenarios = setup.scenarios[: sizes.n_iiwa_sets]
    with steps(f"{robot}_adapt", f"{robot}: adapting to {len(scenarios)} via-pose sets"):
        adapted = _robot_adapt(tp, pose_model, setup, sizes, scenarios)
        t, vias = adapted["t"], adapted["vias"]
        result["adapt_time_s"] = adapted["time_s"]
        result["grid_points"] = sizes.iiwa_grid

    with steps(f"{robot}_ik", f"{robot}: inverse kinematics for {len(scenarios)} x {sizes.iiwa_grid} poses"):
        start = time.perf_counter()
        ik = setup.arm.inverse_kinematics(adapted["p"], adapted["q"], q0=setup.q0, times=t)
        result["ik_time_s"] = time.perf_counter() - start

    with steps(f"{robot}_pybullet", f"{robot}: replaying {len(scenarios)} joint trajectories in PyBullet"):
        _import_pybullet_quietly()
        setup.arm.pybullet_urdf()  # its warning about dropped meshes is shown, not discarded below
        start = time.perf_counter()
        with _c_output_discarded():  # PyBullet's C-level notes on URDFs without inertials (ADAM)
            report = tp.sim.check_in_pybullet(setup.arm, ik.q, position=adapted["p"], quaternion=adapted["q"],
                                              times=t, via_points=vias)
        result["pybullet_time_s"] = time.perf_counter() - start

    result.update(_robot_summary(scenarios, adapted, ik, report))
    result.update(_joint_range_used(setup.arm, ik.q))
    with steps(f"{robot}_obstacle", f"{robot}: adapting around a pillar ({100 * OBSTACLE_CLEARANCE_M[robot]:.0f} cm "
                                    "clearance), IK, PyBullet with the pillar loaded"):
        around = _obstacle_step(tp, setup, pose_model, adapted)
        result["obstacle"] = around.summary
    names = [s[0] for s in scenarios]
    with steps(f"{robot}_figures", f"{robot}: figures"):
        robot_figures(out, files, setup.name, setup.demo, pose_model, adapted, names, sizes.iiwa_grid)

    with steps(f"{robot}_rerun", f"{robot}: Rerun recording recording.rrd"):
        _robot_recording(out, files, setup, pose_model, adapted, ik, report, names, around)
    return result


def _robot_summary(scenarios: tuple, adapted: dict[str, Any], ik, report) -> dict[str, Any]:
    """Per via-pose set and overall: via-pose errors, IK reachability, PyBullet tracking, limits, collisions."""
    per_set = []
    for b, (name, *_rest) in enumerate(scenarios):
        r = report[b]
        per_set.append({
            "name": name,
            "via_position_error_m": float(adapted["position_error"][b].max()),
            "via_orientation_error_rad": float(adapted["orientation_error"][b].max()),
            "ik_reachable_fraction": float(ik.reachable[b].double().mean()),
            "ik_max_position_error_m": float(ik.position_error[b].max()),
            "ik_max_orientation_error_rad": float(ik.orientation_error[b].max()),
            "ik_max_joint_step_rad": float(ik.max_joint_step[b]),
            "ik_velocity_violations": int(ik.velocity_violations[b].sum()) if ik.velocity_violations is not None else None,
            "tracking_max_position_error_m": r.max_position_error_m,
            "tracking_rms_position_error_m": r.rms_position_error_m,
            "tracking_max_orientation_error_rad": r.max_orientation_error_rad,
            "joint_limit_violations": len(r.joint_limit_violations),
            "collisions": len(r.collisions),
            "sim_via_points_reached": int(r.via_points_reached.sum()),
            "sim_via_points": int(r.via_points_reached.numel()),
        })
    return {
        "scenarios": per_set,
        "via_position_error_m": max(s["via_position_error_m"] for s in per_set),
        "via_orientation_error_rad": max(s["via_orientation_error_rad"] for s in per_set),
        "ik_reachable_fraction": min(s["ik_reachable_fraction"] for s in per_set),
        "tracking_max_position_error_m": report.max_position_error_m,
        "tracking_max_orientation_error_rad": report.max_orientation_error_rad,
        "joint_limit_violations": len(report.joint_limit_violations),
        "collisions": len(report.collisions),
        "collision_pairs": sorted({f"{c.link} / {c.other}:{c.other_link}" for _, c in report.collisions}),
        # collisions are checked only where a link has geometry (ADAM's model ships without meshes)
        "links_without_collision": list(report.links_without_collision),
    }


def _joint_range_used(arm, q: torch.Tensor) -> dict[str, list[float]]:
    """Per joint, the lowest and highest ``(q - lower) / (upper - lower)`` of the joint targets
    ``q (B, T, J)``: 0 and 1 are the limits, so these show the margin the placement leaves."""
    used = (q - arm.joint_lower.to(q)) / (arm.joint_upper.to(q) - arm.joint_lower.to(q))
    flat = used.reshape(-1, used.shape[-1])
    return {"joint_range_used_min": flat.min(0).values.tolist(), "joint_range_used_max": flat.max(0).values.tolist()}
