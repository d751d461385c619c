"""tests for torchpwlfd/apps/demo/: the main job end to end (smoke sizes), its files, metrics and errors."""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from torchpwlfd import demo  # the old path: it re-exports every step's names
from torchpwlfd.apps.demo import run as demo_run

pytest.importorskip("pybullet")
pytest.importorskip("rerun")
pytest.importorskip("matplotlib")

FIGURES = ("demo_lasa", "demo_lasa_learning", "demo_lasa_dimensions", "demo_lasa_samples", "demo_iiwa",
           "demo_iiwa_dimensions")
README = Path(__file__).resolve().parents[2] / "README.md"


@pytest.fixture(scope="module")
def _smoke(tmp_path_factory):
    """One smoke run for the whole module (about 15 s on two shared cores), its figures kept as
    the Figure objects it saved."""
    from torchpwlfd.viz import plots

    out = tmp_path_factory.mktemp("demo")
    lines: list[str] = []
    figures: dict[str, object] = {}
    save = plots.save_figure

    def keep(fig, path, **options):
        figures[Path(path).stem] = fig
        return save(fig, path, **options)

    threads = torch.get_num_threads()
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(plots, "save_figure", keep)
        metrics = demo.run_demo(out, smoke=True, progress=lines.append)
    assert torch.get_num_threads() == threads  # restored after the run (one thread during it)
    return out, metrics, lines, figures


@pytest.fixture(scope="module")
def smoke_run(_smoke):
    return _smoke[:3]


@pytest.fixture(scope="module")
def smoke_figures(_smoke):
    return _smoke[3]


def _numbers(value, path="metrics"):
    """Every number in a JSON tree, with its path."""
    if isinstance(value, dict):
        for key, item in value.items():
            yield from _numbers(item, f"{path}.{key}")
    elif isinstance(value, list):
        for index, item in enumerate(value):
            yield from _numbers(item, f"{path}[{index}]")
    elif isinstance(value, (int, float)) and not isinstance(value, bool):
        yield path, value


def test_files_written(smoke_run):
    out, metrics, _ = smoke_run
    for name in FIGURES:
        assert metrics["files"][name] == f"{name}.png"
    for name in ("metrics.json", "recording.rrd", "lasa.rrd", *(f"{n}.png" for n in FIGURES)):
        assert (out / name).is_file(), name
    assert set(metrics["files"].values()) == {p.name for p in out.iterdir()}


def test_figure_names_match_the_readme():
    """The README shows copies of the demo's figures under the names the demo writes them."""
    shown = re.findall(r"\(assets/(demo_[a-z_]+)\.png\)", README.read_text())
    assert shown and set(shown) <= set(FIGURES), shown
    for name in shown:
        assert (README.parent / "assets" / f"{name}.png").is_file(), name


def test_figures_are_not_blank(smoke_run):
    import matplotlib.image

    out, _, _ = smoke_run
    for name in FIGURES:
        path = out / f"{name}.png"
        assert path.stat().st_size > 20_000, name
        image = matplotlib.image.imread(path)
        assert image.shape[0] >= 400 and image.shape[1] >= 400, (name, image.shape)
        rgb = image[..., :3].reshape(-1, 3)
        # a drawn figure: mostly white background, but some clearly coloured pixels (0.45 % in the
        # samples figure, its paths all in their set's one colour; a blank canvas has none)
        coloured = (rgb.max(-1) - rgb.min(-1)) > 0.3
        assert 0.002 < float(coloured.mean()) < 0.5, (name, float(coloured.mean()))


def _legend(ax) -> list[str]:
    """The legend's texts, checked to be the labelled, visible artists of ``ax``, each once."""
    drawn = {a.get_label() for a in [*ax.lines, *ax.collections] if a.get_visible() and not a.get_label().startswith("_")}
    texts = [text.get_text() for text in ax.get_legend().get_texts()]
    assert len(texts) == len(set(texts)) and set(texts) == drawn, (texts, drawn)
    return texts


def test_figures_name_the_sets_alike_and_mark_what_they_show(smoke_run, smoke_figures):
    """The scenario names in every figure that shows the sets (never "corrected 0" or "set 0"),
    start and goal marked, the orientation axes keyed, units on every position axis, and each
    legend exactly the artists drawn."""
    _, metrics, _ = smoke_run
    assert set(smoke_figures) == set(FIGURES)
    lasa = [s[0] for s in demo.LASA_SCENARIOS]
    iiwa = [s[0] for s in demo.IIWA_SCENARIOS][: metrics["sizes"]["n_iiwa_sets"]]
    legends = {name: [_legend(ax) for ax in fig.axes if ax.get_legend() is not None]
               for name, fig in smoke_figures.items()}
    for name, texts in legends.items():
        assert not any(re.fullmatch(r"(corrected|set|path|trajectory) \d+", t) for ts in texts for t in ts), (name, texts)
    assert [t for t in legends["demo_lasa"][0] if t in lasa] == lasa
    assert [t for t in legends["demo_lasa_dimensions"][1] if t in lasa] == lasa  # the corrected column
    assert [t for t in legends["demo_iiwa"][0] if t in iiwa] == iiwa
    assert [t for t in legends["demo_iiwa_dimensions"][1] if t in iiwa] == iiwa
    assert lasa[-1] in legends["demo_lasa_samples"][0]  # the sampled set, by its name
    for name in ("demo_lasa", "demo_lasa_learning", "demo_lasa_samples", "demo_iiwa"):
        assert {"start", "goal"} <= set(legends[name][0]), name
    assert {"frame x axis", "frame y axis", "frame z axis"} <= set(legends["demo_iiwa"][0])
    # the recorded demonstration and the prior's band lie under the mean line: named by its entry, not listed
    (entry,) = legends["demo_iiwa_dimensions"][0]
    assert " ".join(entry.split()) == "prior mean (covers the demonstration and its ± 2 std band)", entry
    ax3 = smoke_figures["demo_iiwa"].axes[0]
    assert (ax3.get_xlabel(), ax3.get_ylabel(), ax3.get_zlabel()) == ("x [m]", "y [m]", "z [m]")
    for name in ("demo_lasa", "demo_lasa_learning", "demo_lasa_samples"):
        ax = smoke_figures[name].axes[0]
        assert (ax.get_xlabel(), ax.get_ylabel()) == ("x [mm]", "y [mm]"), name
    for name, unit in (("demo_lasa_dimensions", "mm"), ("demo_iiwa_dimensions", "m")):
        axes = smoke_figures[name].axes
        assert all(f"[{unit}]" in ax.get_ylabel() for ax in axes[::3]) and axes[-1].get_xlabel() == "t [s]", name


def test_recordings_hold_the_pipeline(smoke_run):
    from torchpwlfd.viz.rerun import read_rrd

    out, metrics, _ = smoke_run
    n_sets = metrics["sizes"]["n_iiwa_sets"]
    robot = read_rrd(out / "recording.rrd")
    for entity in ("world/demos/0", "world/prior", "world/via/new/0", "plots/x/mean", "plots/z/upper"):
        assert entity in robot, entity
    # the obstacle step: the pillar with its clearance shell, the path around it coloured by its
    # clearance, the clearance and the PyBullet distance over time
    for entity in ("world/obstacles/0", "world/obstacles/0/clearance", "world/around_obstacle",
                   "world/around_obstacle/clearance", "clearance/required"):
        assert entity in robot, entity
    for entity in ("clearance/around_obstacle", "pybullet_obstacle_distance_mm"):
        assert robot[entity].n_times() == metrics["sizes"]["iiwa_grid"], entity
    for b in range(n_sets):
        assert f"world/adapted/{b}" in robot and f"world/simulated/{b}" in robot
        assert robot[f"robot/joint_targets/{b}/joint_7"].n_times() == metrics["sizes"]["iiwa_grid"]
    lasa = read_rrd(out / "lasa.rrd")
    for b in range(len(demo.LASA_SCENARIOS)):
        assert f"world/adapted/{b}" in lasa and f"world/via/new/{b}/direction" in lasa
    assert sum(e.startswith("world/samples/") for e in lasa) == metrics["sizes"]["n_samples"]


def test_metrics_json_matches_the_return_value_and_is_finite(smoke_run):
    out, metrics, _ = smoke_run
    on_disk = json.loads((out / "metrics.json").read_text())
    assert on_disk["passed"] is True and on_disk["smoke"] is True
    assert on_disk["checks"] == metrics["checks"] and on_disk["lasa"] == metrics["lasa"]
    numbers = list(_numbers(on_disk))
    assert len(numbers) > 80
    for path, value in numbers:
        assert math.isfinite(value), path


def test_targets_met(smoke_run):
    _, metrics, _ = smoke_run
    lasa, iiwa = metrics["lasa"], metrics["iiwa"]
    assert metrics["robot"] == "iiwa"
    assert set(metrics["checks"]) == set(demo.TARGETS) == set(demo.robot_targets("iiwa"))
    assert all(check["passed"] for check in metrics["checks"].values())
    # LASA: via-points are exact observations (values, headings), for the mean and every sample path
    assert lasa["via_error_mm"] < 1e-3 and lasa["sample_paths"]["via_error_mm"] < 1e-3
    assert lasa["direction_error_rad"] < 1e-4
    assert len(lasa["scenarios"]) == len(demo.LASA_SCENARIOS)
    for scenario in lasa["scenarios"]:
        assert scenario["start_cos"] > 0.99 and scenario["end_cos"] > 0.99
        assert scenario["end_dist_mm"] < 1e-4 * lasa["extent_mm"]
    # iiwa: via-poses met, every pose reachable, PyBullet tracks within 5 mm / 0.05 rad, no violations
    assert iiwa["via_position_error_m"] < 1e-6 and iiwa["via_orientation_error_rad"] < 1e-6
    assert iiwa["ik_reachable_fraction"] == 1.0  # k / k: exact
    assert iiwa["tracking_max_position_error_m"] <= 5e-3
    assert iiwa["tracking_max_orientation_error_rad"] <= 0.05
    assert iiwa["joint_limit_violations"] == 0 and iiwa["collisions"] == 0
    assert len(iiwa["scenarios"]) == metrics["sizes"]["n_iiwa_sets"]
    for scenario in iiwa["scenarios"]:
        assert scenario["sim_via_points_reached"] == scenario["sim_via_points"] == 3
    # the learned mean reproduces the recorded demonstration (a single one: the noise floor only)
    assert iiwa["mean_position_error_m"] < 2e-3


def test_obstacle_step_goes_around_the_pillar_without_collision(smoke_run):
    _, metrics, lines = smoke_run
    obstacle = metrics["iiwa"]["obstacle"]
    assert obstacle["solved"] and obstacle["clearance_m"] == demo.OBSTACLE_CLEARANCE_M["iiwa"]
    assert obstacle["min_clearance_m"] >= obstacle["clearance_m"]
    assert obstacle["via_position_error_m"] < 1e-6  # via-poses still exact observations
    assert obstacle["max_acceleration_ratio"] <= 5.0
    # the plain adaptation runs through the pillar; the result around it touches it with no link,
    # and the tool's own link (the flange, ~5 cm around the tool point) stays clear by a margin
    assert obstacle["plain_collisions"] > 0 and obstacle["collisions"] == 0 and obstacle["colliding_links"] == []
    assert obstacle["pybullet_tool_link_min_distance_m"] > 0.01
    assert obstacle["pybullet_other_links_min_distance_m"] > 0.01
    assert obstacle["pybullet_min_distance_m"] <= obstacle["min_clearance_m"]  # the links reach past the tool point
    assert obstacle["tracking_max_position_error_m"] <= 5e-3 and obstacle["ik_reachable_fraction"] == 1.0  # k / k: exact
    for name in ("iiwa_obstacle_collisions", "iiwa_obstacle_clearance_ratio", "iiwa_obstacle_via_position_error_m"):
        assert metrics["checks"][name]["passed"], name
    assert re.fullmatch(r"\[12/14\] iiwa: adapting around a pillar \(8 cm clearance\).+: done in \d+\.\d\d s", lines[12]), lines[12]
    assert "around the pillar: min clearance" in lines[-1] and "0 collisions in PyBullet" in lines[-1]
    # "solved" is the tool point's: the line says only it is kept clear and names the whole-arm route
    assert obstacle["kept_clear"] == "tool point"
    assert "of the tool point (only it is kept clear, not the links; whole-arm route: tp.obstacles.adapt_joint)" in lines[-1]


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["f64", "f32"])
def test_pillar_stands_under_the_path(dtype):
    import torchpwlfd as tp

    top = torch.tensor([0.6, 0.2, 0.37], dtype=dtype)
    pillar = demo._pillar(tp, "iiwa", top)
    half_width, above = demo.OBSTACLE_PILLAR["iiwa"]
    torch.testing.assert_close(pillar.position[:2], top[:2], atol=0, rtol=0)  # x, y copied from top
    # from the floor to `above` over the path point: a closed form, exact up to a few roundings
    # of ~0.5 m values (height / 2 cast to dtype, the sum or the box's 3 subtractions): c x n x
    # eps(dtype) x scale = 4 x eps x 0.5 m. Validated in float32 (f32); a pillar off the floor
    # or short of `above` by 1e-12 m shows in float64.
    tol = 4 * torch.finfo(dtype).eps * 0.5
    assert float(pillar.position[2] - pillar.half_extents[2]) == pytest.approx(0.0, abs=tol)
    assert float(pillar.position[2] + pillar.half_extents[2]) == pytest.approx(float(top[2]) + above, abs=tol)
    phi, _ = pillar.signed_distance(top.reshape(1, 3))
    assert float(phi) == pytest.approx(-above, abs=tol)
    assert pillar.half_extents[:2].tolist() == torch.tensor([half_width] * 2, dtype=dtype).tolist()  # the same cast of the same float


def test_kernels_and_timings_reported(smoke_run):
    _, metrics, _ = smoke_run
    one = metrics["lasa"]["one_demo"]
    assert one["kernel"] in demo._HEADING_CANDIDATES
    assert set(one["kernel_probabilities"]) == set(demo._HEADING_CANDIDATES)
    assert abs(sum(one["kernel_probabilities"].values()) - 1.0) < 1e-9
    assert one["kernel_selection"].startswith("kernel selection (ABC)")
    assert metrics["lasa"]["all_demos"]["kernel"] == "matern52"  # smoke fixes the larger fits' kernel
    assert metrics["iiwa"]["kernel"] == "matern52"
    timings = metrics["timings_s"]
    assert len(timings) == 14 and all(v >= 0 for v in timings.values())
    assert 0 < sum(timings.values()) <= metrics["wall_time_s"] + 1e-6 < 120
    assert metrics["torch_threads"] == 1


def test_progress_lines(smoke_run):
    """One line per step, when it ends: a header, 14 steps in order, the verdict; nothing twice."""
    _, _, lines = smoke_run
    assert lines[0].startswith("torchpwlfd ") and "(smoke)" in lines[0]
    assert len(lines) == 16 and len(set(lines)) == 16
    for k, line in enumerate(lines[1:-1], start=1):
        assert re.fullmatch(rf"\[{k}/14\] .+: done in \d+\.\d\d s", line), line
    assert lines[-1].startswith("demo passed in ")


def test_progress_is_shown_once_even_with_debug_logging(tmp_path, caplog, monkeypatch):
    """With progress shown, the logger carries only the DEBUG 'started' notes, never the same line."""
    monkeypatch.setattr(demo_run, "_robot_part", lambda tp, out, sizes, steps, files, robot, urdf_path: {})
    monkeypatch.setattr(demo_run, "_lasa_part", _failing_lasa_part)
    lines: list[str] = []
    with caplog.at_level("DEBUG", logger="torchpwlfd.demo"), pytest.raises(demo.DemoError, match="boom"):
        demo.run_demo(tmp_path, progress=lines.append)
    logged = [record.getMessage() for record in caplog.records if record.name == "torchpwlfd.demo"]
    assert not set(lines) & set(logged)
    assert logged == ["[1/14] LASA: a step: started"]
    assert lines[-1].startswith("[1/14] LASA: a step: failed after ")


def _failing_lasa_part(tp, out, sizes, shape, steps, files):
    with steps("lasa_load", "LASA: a step"):
        raise RuntimeError("boom")


def test_import_pybullet_quietly_silences_only_the_banner():
    """In a fresh process: no banner on either stream, and both streams work again afterwards."""
    pytest.importorskip("pybullet")
    code = ("import sys, os\n"
            "from torchpwlfd.demo import _import_pybullet_quietly\n"
            "_import_pybullet_quietly()\n"
            "assert 'pybullet' in sys.modules\n"
            "import pybullet\n"  # cached: silent as well
            "print('out after'); print('err after', file=sys.stderr)\n"
            "os.write(1, b'fd1 after\\n'); os.write(2, b'fd2 after\\n')\n")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                            cwd=Path(__file__).resolve().parents[2])
    assert result.returncode == 0, result.stderr
    assert "pybullet build time" not in result.stdout + result.stderr
    # both streams restored, at the Python and the descriptor level (other lines, such as a
    # library's warning on some machine, may come before)
    assert result.stdout.endswith("out after\nfd1 after\n"), result.stdout
    assert result.stderr.endswith("err after\nfd2 after\n"), result.stderr


def test_failed_step_raises_demo_error(tmp_path):
    lines: list[str] = []
    with pytest.raises(demo.DemoError, match=r"\[1/14\] LASA NoSuchShape.*ValueError.*not a LASA shape") as info:
        demo.run_demo(tmp_path, shape="NoSuchShape", progress=lines.append)
    assert isinstance(info.value.__cause__, ValueError)
    assert re.fullmatch(r"\[1/14\] LASA NoSuchShape: .+: failed after \d+\.\d\d s", lines[-1]), lines[-1]


def test_missed_target_raises_after_writing_metrics(tmp_path, monkeypatch):
    """A result off target: the outputs are written first, then DemoError names the check."""
    def lasa_part(tp, out, sizes, shape, steps, files):
        return {"via_error_mm": 0.5, "direction_error_rad": 0.0, "sample_paths": {"via_error_mm": 0.0},
                "min_cos": 1.0, "max_end_dist_mm": 0.0, "extent_mm": 100.0}

    def robot_part(tp, out, sizes, steps, files, robot, urdf_path):
        return {"via_position_error_m": 0.0, "via_orientation_error_rad": 0.0, "ik_reachable_fraction": 1.0,
                "tracking_max_position_error_m": 1e-3, "tracking_max_orientation_error_rad": float("nan"),
                "joint_limit_violations": 0, "collisions": 0}

    monkeypatch.setattr(demo_run, "_lasa_part", lasa_part)
    monkeypatch.setattr(demo_run, "_robot_part", robot_part)
    with pytest.raises(demo.DemoError, match="lasa_via_error_mm = 0.5 .*iiwa_tracking_orientation_error_rad = nan"):
        demo.run_demo(tmp_path, progress=False)
    written = json.loads((tmp_path / "metrics.json").read_text())
    assert written["passed"] is False
    assert written["checks"]["lasa_via_error_mm"] == {"value": 0.5, "limit": 1e-3, "comparison": "<=", "passed": False}
    assert written["checks"]["iiwa_tracking_orientation_error_rad"]["value"] is None  # NaN is not JSON
    assert written["checks"]["iiwa_tracking_position_error_m"]["passed"] is True


def test_bad_arguments(tmp_path):
    with pytest.raises(TypeError, match="progress"):
        demo.run_demo(tmp_path, progress="yes")
    for bad in (0, 1.5, True):
        with pytest.raises(ValueError, match="num_threads"):
            demo.run_demo(tmp_path, progress=False, num_threads=bad)
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(demo.DemoError, match="output folder"):
        demo.run_demo(blocker / "out", progress=False)


# ------------------------------------------------------------------------------ other robots


def _smoke_on(robot, out, urdf_path=None):
    lines: list[str] = []
    metrics = demo.run_demo(out, smoke=True, progress=lines.append, robot=robot, urdf_path=urdf_path)
    return metrics, lines


def _robot_targets_met(metrics, robot, out):
    """The checks and the numbers behind them, for one robot's part of a smoke run."""
    part = metrics[robot]
    assert metrics["robot"] == robot and "iiwa" not in metrics
    assert set(metrics["checks"]) == set(demo.robot_targets(robot))
    assert all(check["passed"] for check in metrics["checks"].values()), metrics["checks"]
    assert part["via_position_error_m"] < 1e-6 and part["via_orientation_error_rad"] < 1e-6
    assert part["ik_reachable_fraction"] == 1.0  # k / k: exact
    assert part["tracking_max_position_error_m"] <= 5e-3  # the robot experiments' tracking bound
    assert part["tracking_max_orientation_error_rad"] <= 0.05
    assert part["joint_limit_violations"] == 0 and part["collisions"] == 0
    assert len(part["scenarios"]) == metrics["sizes"]["n_iiwa_sets"]
    for scenario in part["scenarios"]:
        assert scenario["sim_via_points_reached"] == scenario["sim_via_points"] == 3
    for name in (f"demo_{robot}", f"demo_{robot}_dimensions", "recording", "metrics"):
        assert (out / metrics["files"][name]).is_file(), name
    assert not any(name.startswith("demo_iiwa") for name in metrics["files"])
    on_disk = json.loads((out / "metrics.json").read_text())
    assert on_disk["checks"] == metrics["checks"] and on_disk[robot] == part


def test_panda_runs_end_to_end_on_the_recorded_iiwa_poses(tmp_path):
    """The shipped iiwa recording on the Panda, its base moved to PANDA_BASE_POSITION: every adapted
    pose reachable, tracked in PyBullet within 5 mm / 0.05 rad, no limit violation, no collision."""
    metrics, lines = _smoke_on("panda", tmp_path)
    _robot_targets_met(metrics, "panda", tmp_path)
    part = metrics["panda"]
    assert part["demonstration"] == "torchpwlfd/assets/iiwa_recorded_demo.csv"
    assert part["base_position_m"] == list(demo.PANDA_BASE_POSITION)
    # a unit quaternion, renormalised by the arm (a 4-term norm and a division: the 3 eps(dtype)
    # of tests/data/test_rosbag.py's renormalisation, validated in float32 there), stored in float64
    torch.testing.assert_close(torch.tensor(part["tool_quaternion_xyzw"], dtype=torch.float64),
                               torch.tensor(demo.PANDA_TOOL_QUATERNION, dtype=torch.float64),
                               atol=3 * torch.finfo(torch.float64).eps, rtol=0)
    # the placement leaves every joint a margin: at least 10 % of its range from either limit
    # (with the hand's own frame, joint 7 came within 1 % of its lower limit)
    assert min(part["joint_range_used_min"]) >= 0.1 and max(part["joint_range_used_max"]) <= 0.9
    assert len(part["joints"]) == 7 and all(name.startswith("panda_joint") for name in part["joints"])
    # every link with a body has collision geometry (link8 and the grasp target are bare frames):
    # collisions were really checked on the Panda
    assert set(part["links_without_collision"]) <= {"panda_link8", "panda_grasptarget"}
    assert len(lines) == 16 and "(panda)" in lines[0]
    assert re.fullmatch(r"\[8/14\] panda: .+: done in \d+\.\d\d s", lines[8]), lines[8]
    # the pillar: no contact of the hand (fingers) or any other link; the grasp target itself is a bare frame
    assert part["obstacle"]["collisions"] == 0 and part["obstacle"]["pybullet_other_links_min_distance_m"] > 0.01
    assert part["obstacle"]["pybullet_tool_link_min_distance_m"] is None  # inf (no geometry) is not JSON
    assert lines[-1].startswith("demo passed in ") and "panda tracking error" in lines[-1]


@pytest.fixture(scope="module")
def adam_urdf(shared_data):
    path = shared_data.parent / "robots" / "adam" / "robotDummy.urdf"
    if not path.is_file():
        pytest.skip(f"the ADAM model is not at {path}")
    return path


def test_adam_runs_end_to_end_on_a_generated_demonstration(tmp_path, adam_urdf):
    """ADAM's right arm: the generated joint-space demonstration through FK, adapted to moved and
    turned hand poses, solved and checked in PyBullet."""
    metrics, lines = _smoke_on("adam", tmp_path, urdf_path=adam_urdf)
    _robot_targets_met(metrics, "adam", tmp_path)
    part = metrics["adam"]
    assert part["demonstration"].startswith("generated: minimum-jerk joint motion")
    assert part["joints"] == [f"rb1_right_arm_{j}_joint" for j in
                              ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")]
    # the model ships without meshes: the report names the arm links it could not check for collisions
    assert "rb1_right_arm_forearm_link" in part["links_without_collision"]
    # the obstacle step is reported, not checked: ADAM's end link reaches past the tool point's clearance
    assert not any("obstacle" in name for name in metrics["checks"])
    assert part["obstacle"]["min_clearance_m"] >= part["obstacle"]["clearance_m"]
    assert part["obstacle"]["via_position_error_m"] < 1e-6
    assert re.search(r"; no collision geometry \(not checked\) on \d+ links$", lines[-1]), lines[-1]


def test_adam_demonstration_stays_inside_the_limits_and_in_reach(adam_urdf):
    import torchpwlfd as tp

    arm = tp.robots.adam(arm="right", urdf_path=adam_urdf)
    pose, q = demo._adam_demonstration(tp, arm)
    assert q.shape == (int(demo.ADAM_DEMO_DURATION_S * demo.ADAM_DEMO_RATE_HZ) + 1, 6)
    # the minimum-jerk path starts and ends at its waypoints: w_k + u (w_k+1 - w_k) at u = 0 or 1,
    # two roundings of joint values: c x n x eps x scale = 4 x eps x max|w|. The path is numpy
    # float64 only, so validated by perturbation: waypoints moved by 4 ulps meet the same bound.
    waypoints = torch.tensor(demo.ADAM_JOINT_WAYPOINTS, dtype=q.dtype)
    eps64 = torch.finfo(torch.float64).eps
    tol = 4 * eps64 * float(waypoints.abs().max())
    torch.testing.assert_close(q[[0, -1]], waypoints[[0, -1]], atol=tol, rtol=0)
    moved = waypoints * (1 + 4 * eps64 * (2 * torch.rand(waypoints.shape, generator=torch.Generator().manual_seed(0), dtype=q.dtype) - 1))
    path = tp.sim.minimum_jerk_path(moved.tolist(), demo.ADAM_DEMO_DURATION_S)
    ends = torch.tensor(np.stack([path(0.0), path(demo.ADAM_DEMO_DURATION_S)]), dtype=q.dtype)
    torch.testing.assert_close(ends, moved[[0, -1]], atol=tol, rtol=0)
    assert bool(arm.within_limits(q).all())
    # the hand moves (not a still pose) and stays far from a singularity (UR3 Jacobians here: ~0.1)
    assert float((pose.position[-1] - pose.position[0]).norm()) > 0.1
    assert float(torch.linalg.svdvals(arm.jacobian(q)).min()) > 0.05


def test_adam_without_a_urdf_says_where_to_get_it(tmp_path):
    with pytest.raises(ValueError, match=r"urdf_path is required for robot 'adam'.*your copy of robotDummy.urdf"):
        demo.run_demo(tmp_path, robot="adam", progress=False)
    assert not any(tmp_path.iterdir())  # refused before anything ran


def test_bad_robot_arguments(tmp_path):
    with pytest.raises(ValueError, match="robot must be one of iiwa, panda, adam, got 'ur5'"):
        demo.run_demo(tmp_path, robot="ur5", progress=False)
    with pytest.raises(ValueError, match="urdf_path: no such file"):
        demo.run_demo(tmp_path, robot="adam", urdf_path=tmp_path / "missing.urdf", progress=False)
    with pytest.raises(TypeError, match="urdf_path must be a path"):
        demo.run_demo(tmp_path, robot="panda", urdf_path=3, progress=False)
    with pytest.raises(ValueError, match="robot must be one of"):
        demo.robot_targets("ur5")
    assert demo.robot_targets("panda")["panda_tracking_position_error_m"] == demo.TARGETS["iiwa_tracking_position_error_m"]
