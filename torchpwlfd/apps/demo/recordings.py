"""The demo's Rerun recordings: ``lasa.rrd`` (the LASA part) and ``recording.rrd`` (the robot part,
with the obstacle step)."""

from __future__ import annotations

from pathlib import Path

import torch

from torchpwlfd.apps.demo.results import _LasaAdaptation, _ObstacleRun, _RobotSetup


def _lasa_recording(out: Path, files: dict[str, str], aligned, run: _LasaAdaptation) -> None:
    """The LASA part's Rerun recording ``lasa.rrd``."""
    from torchpwlfd.viz.rerun import Recording

    recording = Recording("torchpwlfd-demo-lasa", dim=2, dim_names=("x", "y"))
    recording.log_demonstrations(aligned)
    recording.log_prediction(run.t, run.mean, run.var)
    recording.log_trajectory("prior", run.t, run.mean)
    recording.log_via_points(run.vias, name="new")
    recording.log_trajectory("adapted", run.t, run.adapted)
    recording.log_samples(run.t, run.samples)
    recording.save(out / "lasa.rrd")
    recording.close()
    files["lasa_recording"] = "lasa.rrd"


def _robot_recording(out: Path, files: dict[str, str], setup: _RobotSetup, pose_model, adapted, ik, report,
                     names, around: _ObstacleRun) -> None:
    from torchpwlfd.viz.rerun import Recording

    t = adapted["t"]
    prior_p, prior_q = pose_model.predict(t)
    prior_var, _ = pose_model.predict_variance(t)
    recording = Recording("torchpwlfd-demo", dim=3, dim_names=("x", "y", "z"))
    recording.log_demonstrations([setup.demo])
    recording.log_prediction(t, prior_p, prior_var)
    recording.log_trajectory("prior", t, prior_p, prior_q)
    recording.log_via_points(adapted["vias"], name="new")
    recording.log_trajectory("adapted", t, adapted["p"], adapted["q"])
    recording.log_joint_targets(t, ik.q)
    recording.log_simulated(t, report.simulated_position, report.simulated_quaternion)
    errors = torch.stack([report[b].position_error for b in range(len(names))], -1)
    recording.log_scalars("tracking_error_mm", 1e3 * errors, t=t, names=[n.replace(" ", "_") for n in names])
    clearance = around.summary["clearance_m"]
    recording.log_obstacles([around.obstacle], clearance=clearance)
    recording.log_trajectory("around_obstacle", t, around.position, around.quaternion)
    recording.log_clearance(t, around.position, [around.obstacle], clearance, name="around_obstacle")
    recording.log_scalars("pybullet_obstacle_distance_mm", 1e3 * around.report[0].min_obstacle_distance, t=t)
    recording.save(out / "recording.rrd")
    recording.close()
    files["recording"] = "recording.rrd"
