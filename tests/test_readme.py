"""The README's examples run as written: every ```python block, each on its own, on shipped data.

Each block is executed in a fresh namespace (nothing carried over from the block before, so each
must import what it uses), with the working directory a temporary folder (so no block can read
data relative to the repository, such as ``../shared``). A check per block, in README order,
asserts what the block's comments claim; a README block without a check fails the suite.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import torch

from conftest import unit_quaternion_tol

README = Path(__file__).resolve().parents[1] / "README.md"


def blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README.read_text(), re.S)


def _run(index: int, directory: Path, monkeypatch) -> dict:
    monkeypatch.chdir(directory)
    scope: dict = {"__name__": "__readme__"}
    exec(compile(blocks()[index], f"README.md python block {index}", "exec"), scope)
    return scope


def check_lasa_example(scope: dict, output: str) -> None:
    import torchpwlfd as tp

    model, vias, adapted, t = scope["model"], scope["vias"], scope["adapted"], scope["t"]
    assert "kernel selection (ABC)" in output  # the printed summary
    assert scope["mean"].shape == scope["var"].shape == (1000, 2) and bool((scope["var"] > 0).all())
    # via values are exact observations: met to cond(G) x eps(float64) relative on a ~50 mm scale
    assert float((adapted(t[[0, -1]]) - vias.y).abs().max()) < 1e-8
    # and the headings: the adapted velocity at the via times points along them
    velocity = adapted.derivative(t[[0, -1]], 1)
    cos = torch.nn.functional.cosine_similarity(velocity, vias.direction, dim=-1)
    assert float((1 - cos).abs().max()) < 1e-9  # cos of an exact derivative observation, rounding only
    paths = scope["paths"]
    assert paths.shape == (8, 1000, 2)
    assert float((paths[:, [0, -1]] - vias.y).abs().max()) < 1e-8  # every sample path meets them too
    assert float(paths.std(0).max()) > 0  # distinct paths
    assert scope["many"].shape == (4096, 1000, 2)
    # the real-time adapter's update equals a value-only adaptation from scratch (same solve)
    expected = model.adapt(tp.ViaPoints(t=t[[0, -1]], y=vias.y + 1.0))(t)
    assert scope["traj"].shape == (1000, 2)
    assert float((scope["traj"] - expected).abs().max()) < 1e-8  # two code paths, both eps x cond x scale


def check_pose_example(scope: dict, output: str) -> None:
    from torchpwlfd.orientation import geodesic_distance

    pose, pos, quat, ik, report = scope["pose"], scope["pos"], scope["quat"], scope["ik"], scope["report"]
    assert pose.n_samples == 505 and abs(pose.duration - 4.2) < 1e-9
    assert pos.shape == (505, 3) and quat.shape == (505, 4)
    # the via-poses are met on the demonstration's own clock (they sit at samples 150 and 350);
    # positions ~0.6 m, exact observations: cond x eps x scale, far below 1e-9 m
    assert float((pos[[150, 350]] - scope["p_v"]).norm(dim=-1).max()) < 1e-9
    assert float(geodesic_distance(quat[[150, 350]], scope["q_v"]).max()) < 1e-9
    assert float((quat.norm(dim=-1) - 1).abs().max()) <= unit_quaternion_tol(quat.dtype)  # by construction (exp map)
    assert bool(ik.reachable.all()) and ik.q.shape == (505, 7)
    assert report.max_position_error_m < 5e-3  # PyBullet tracks the commanded tool poses within 5 mm
    assert not report.joint_limit_violations and not report.collisions
    assert output.strip()  # the printed report


def check_joint_example(scope: dict, output: str) -> None:
    from torchpwlfd.orientation import geodesic_distance

    arm, demo, adapted, q = scope["arm"], scope["demo"], scope["adapted"], scope["q"]
    assert demo.y.shape == (253, 7) and demo.names == tuple(arm.joint_names) and abs(float(demo.t[-1]) - 4.2) < 1e-12
    assert q.shape == (253, 7) and bool(arm.within_limits(q).all())
    # the via-poses are met to the joint primitive's contract (via joints solved to 1e-7 m / 1e-6 rad)
    position, quaternion = adapted.pose(scope["t_v"])
    assert float((position - scope["p_v"]).norm(dim=-1).max()) <= 1e-6
    assert float(geodesic_distance(quaternion, scope["q_v"]).max()) <= 1e-5
    loaded, jmodel = scope["loaded"], scope["jmodel"]
    t = torch.linspace(*jmodel.time_range, 101, dtype=torch.float64)
    assert torch.equal(loaded.predict(t)[0], jmodel.predict(t)[0])  # the saved weights: the same operations
    assert "kernel selection (ABC)" in output and jmodel.gp.selection_.summary() in output


def check_obstacle_example(scope: dict, output: str) -> None:
    from torchpwlfd.obstacles import signed_distances

    vias, result, traj, t = scope["vias"], scope["result"], scope["traj"], scope["t"]
    assert "1/1 solved" in output and traj.shape == (1000, 2)
    assert bool(result.report.solved.all())
    # the plain adaptation goes through both obstacles; ours keeps 1 mm on a 10x denser grid
    phi_plain, _ = signed_distances(scope["obstacles"], scope["plain"])
    assert float(phi_plain.min()) < 0
    dense = torch.linspace(float(t[0]), float(t[-1]), 10_000, dtype=torch.float64)
    phi, _ = signed_distances(scope["obstacles"], result(dense))
    assert float(phi.min()) >= 1.0 * (1 - 1e-3)  # the clearance, to the grid's interpolation
    # via-points exact: the correction's terms (report.term_magnitude) cancel there to rounding
    assert float((traj[[0, -1]] - vias.y).abs().max()) <= 1e-9 * max(1.0, float(result.report.term_magnitude.max()))


def check_arm_example(scope: dict, output: str) -> None:
    arm, q, pos, quat = scope["arm"], scope["q"], scope["pos"], scope["quat"]
    assert arm.n_joints == 7 and q.shape == (100, 7) and bool(arm.within_limits(q).all())
    assert pos.shape == (100, 3) and quat.shape == (100, 4)
    assert float((quat.norm(dim=-1) - 1).abs().max()) < 1e-6  # unit quaternions (float32 URDF origins)
    ik, report = scope["ik"], scope["report"]
    assert bool(ik.reachable.all()) and bool(arm.within_limits(ik.q).all())
    assert report.ok and report.max_position_error_m < 5e-3 and not report.joint_limit_violations  # PyBullet replay


CHECKS = [check_lasa_example, check_pose_example, check_joint_example, check_obstacle_example, check_arm_example]


def test_every_block_has_a_check_and_uses_shipped_data_only():
    found = blocks()
    assert len(found) == len(CHECKS), f"README has {len(found)} python blocks, tests/test_readme.py checks {len(CHECKS)}"
    for index, block in enumerate(found):
        assert "shared/" not in block and "../" not in block, f"block {index} reads data that is not shipped"
        assert re.search(r"^import torchpwlfd as tp$", block, re.M), f"block {index} does not import torchpwlfd"


@pytest.mark.parametrize("index", range(len(CHECKS)), ids=[check.__name__ for check in CHECKS])
def test_readme_block_runs_as_written(index, tmp_path, monkeypatch, capsys):
    if "tp.sim." in blocks()[index]:
        pytest.importorskip("pybullet")
    scope = _run(index, tmp_path, monkeypatch)
    CHECKS[index](scope, capsys.readouterr().out)
