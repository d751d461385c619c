"""The demo's entry point :func:`run_demo`: its arguments checked, the LASA and robot parts run as
numbered steps, the checks, ``metrics.json`` and the last progress line."""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path
from typing import Any

import torch

from torchpwlfd._validation import check_num_threads, torch_threads
from torchpwlfd.apps.demo.checks import _checks, _plain
from torchpwlfd.apps.demo.config import _FULL, _SMOKE, DEFAULT_SHAPE, ROBOTS, DemoError
from torchpwlfd.apps.demo.lasa import _lasa_part
from torchpwlfd.apps.demo.robot import _robot_part
from torchpwlfd.apps.demo.steps import ProgressCallback, _Steps

__all__ = ["run_demo"]


def run_demo(
    out_dir: str | Path,
    *,
    smoke: bool = False,
    progress: bool | ProgressCallback = True,
    shape: str = DEFAULT_SHAPE,
    num_threads: int | None = 1,
    robot: str = "iiwa",
    urdf_path: str | os.PathLike | None = None,
) -> dict[str, Any]:
    """Run the demo end to end and write its recording, figures and metrics to ``out_dir``.

    Args:
        out_dir: folder for the outputs (created; existing files of the same names are replaced).
        smoke: shrink every size (3 LASA demonstrations, coarser grids, 2 via-pose sets, fixed
            kernel for the larger fits) for a quick check; the pipeline and the targets are the same.
        progress: ``True`` writes one line per step to stderr when the step ends (``[k/13] what:
            done in 0.40 s`` or ``...: failed after ...``), a callable receives each line instead,
            ``False`` shows nothing and logs the lines on ``torchpwlfd.demo`` at INFO instead (each
            line goes to one place only, so a CLI with ``-v`` does not print it twice).
        shape: the LASA shape (one of :func:`torchpwlfd.data.lasa_shapes`).
        num_threads: torch intra-op threads during the run (restored afterwards); ``None`` leaves
            the setting alone. The GPs here are small (at most 1000 points): one thread is as
            fast as two on an idle machine, and on a busy one two OpenMP threads made the same
            fit 10-40x slower (0.6-1.8 s with one thread against 14-46 s with two, iiwa pose fit,
            2 shared cores).
        robot: the arm of the robot part, one of :data:`ROBOTS`. ``"iiwa"`` and ``"panda"`` learn
            the shipped iiwa recording (the Panda's base at :data:`PANDA_BASE_POSITION`, so the
            recorded poses are in its reach); ``"adam"`` (the right arm) learns a demonstration
            generated from :data:`ADAM_JOINT_WAYPOINTS`, since the iiwa's poses are out of a UR3's
            reach, and adapts it to :data:`ADAM_SCENARIOS`.
        urdf_path: the robot's URDF; required for ``"adam"`` (its model cannot ship with
            torchpwlfd), default the preset's own for the others.

    Returns:
        The metrics written to ``out_dir/metrics.json`` (plain JSON types): ``passed``, ``robot``,
        ``checks`` (name -> value, limit, passed; see :func:`robot_targets`), ``lasa``, the robot
        part under the robot's name (``iiwa``, ``panda`` or ``adam``), ``timings_s``, ``files``
        (name -> path relative to ``out_dir``), ``wall_time_s``.

    Raises:
        DemoError: a step failed (the message names the step and the cause, which is chained), or
            a result missed its target in :data:`TARGETS` (the message lists them; the outputs are
            written first).
        TypeError: ``progress`` is neither a bool nor a callable.
        ValueError: ``num_threads`` is not a positive int or None; ``robot`` is not one of
            :data:`ROBOTS`; ``urdf_path`` is missing for ADAM (the message says where to get it) or
            is not a file.
    """
    urdf_path = _check_robot(robot, urdf_path)
    if not (isinstance(progress, bool) or callable(progress)):
        raise TypeError(f"progress must be a bool or a callable taking one str, got {type(progress).__name__}")
    check_num_threads(num_threads)
    with torch_threads(num_threads):
        return _run(Path(out_dir), smoke, progress, shape, robot, urdf_path)


def _no_geometry_note(part: dict[str, Any]) -> str:
    """What the collision check could not see (links whose meshes were dropped), for the last line."""
    missing = part.get("links_without_collision") or ()
    if not missing:
        return ""
    named = ", ".join(missing) if len(missing) <= 3 else f"{len(missing)} links"
    return f"; no collision geometry (not checked) on {named}"


def _obstacle_note(part: dict[str, Any]) -> str:
    """The obstacle step's result, for the last line."""
    obstacle = part.get("obstacle")
    if not obstacle:
        return ""
    links = f" ({', '.join(obstacle['colliding_links'])})" if obstacle["colliding_links"] else ""
    return (f", around the pillar: min clearance {1e3 * obstacle['min_clearance_m']:.0f} mm of the tool point (only it is "
            "kept clear, not the links; whole-arm route: tp.obstacles.adapt_joint), "
            f"{obstacle['collisions']} collisions in PyBullet{links} (plain adaptation: {obstacle['plain_collisions']})")


def _check_robot(robot: Any, urdf_path: Any) -> str | None:
    """``urdf_path`` as a string (or None) once ``robot`` and it are known to be usable."""
    if robot not in ROBOTS:
        raise ValueError(f"robot must be one of {', '.join(ROBOTS)}, got {robot!r}")
    if urdf_path is None:
        if robot == "adam":
            raise ValueError(
                "urdf_path is required for robot 'adam' (torchpwlfd demo --robot adam --urdf PATH): ADAM's "
                "model robotDummy.urdf, from the pathwise-conditioning paper's authors, cannot ship with "
                "torchpwlfd (it has no stated licence): pass the path of your copy of robotDummy.urdf (its meshes "
                "are not needed)")
        return None
    if not isinstance(urdf_path, (str, os.PathLike)):
        raise TypeError(f"urdf_path must be a path (str or os.PathLike), got {type(urdf_path).__name__}")
    if not Path(urdf_path).is_file():
        raise ValueError(f"urdf_path: no such file {str(urdf_path)!r} (the URDF of robot {robot!r})")
    return str(urdf_path)


def _run(out: Path, smoke: bool, progress: bool | ProgressCallback, shape: str, robot: str,
         urdf_path: str | None) -> dict[str, Any]:
    import torchpwlfd as tp

    start = time.perf_counter()
    sizes = _SMOKE if smoke else _FULL
    steps = _Steps(total=14, progress=progress)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise DemoError(f"cannot create the output folder {str(out)!r}: {error}") from error
    steps.emit(f"torchpwlfd {tp.__version__} demo{' (smoke)' if smoke else ''} ({robot}) -> {out}")

    metrics: dict[str, Any] = {
        "torchpwlfd_version": tp.__version__,
        "smoke": bool(smoke),
        "robot": robot,
        "python": platform.python_version(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "sizes": sizes.__dict__.copy(),
    }
    files: dict[str, str] = {}
    lasa = _lasa_part(tp, out, sizes, shape, steps, files)
    part = _robot_part(tp, out, sizes, steps, files, robot, urdf_path)
    metrics["lasa"] = lasa
    metrics[robot] = part
    checks = _checks(lasa, part, robot)
    metrics["checks"] = checks
    metrics["passed"] = all(c["passed"] for c in checks.values())
    metrics["timings_s"] = {k: round(v, 4) for k, v in steps.timings.items()}
    metrics["wall_time_s"] = round(time.perf_counter() - start, 3)
    metrics = _plain(metrics)
    files["metrics"] = "metrics.json"
    metrics["files"] = dict(files)
    try:
        (out / "metrics.json").write_text(json.dumps(metrics, indent=2, allow_nan=False) + "\n")
    except (OSError, TypeError, ValueError) as error:
        raise DemoError(f"cannot write {str(out / 'metrics.json')!r}: {error}") from error
    failed = [f"{name} = {c['value']:.4g} (target {c['comparison']} {c['limit']:.4g})"
              for name, c in checks.items() if not c["passed"]]
    steps.emit(
        f"demo {'passed' if not failed else 'FAILED'} in {metrics['wall_time_s']:.1f} s: "
        f"LASA via error {lasa['via_error_mm']:.2g} mm, {robot} tracking error "
        f"{1e3 * part['tracking_max_position_error_m']:.3g} mm / {part['tracking_max_orientation_error_rad']:.2g} rad, "
        f"IK reachable {100 * part['ik_reachable_fraction']:.0f} %"
        + _obstacle_note(part)
        + _no_geometry_note(part)
    )
    if failed:
        raise DemoError("the demo missed its targets (see " + str(out / "metrics.json") + "): " + "; ".join(failed))
    return metrics
