"""The README's examples run as written (the pose part needs ../shared/data)."""

from __future__ import annotations

import re
from pathlib import Path

import torch

README = Path(__file__).resolve().parents[1] / "README.md"


def blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README.read_text(), re.S)


def test_readme_example_runs_and_meets_its_via_points(monkeypatch):
    monkeypatch.chdir(README.parent)
    scope: dict = {}
    exec(compile(blocks()[0], "README example", "exec"), scope)
    vias, adapted, t = scope["vias"], scope["adapted"], scope["t"]
    assert scope["traj"].shape == (1000, 2)
    assert scope["many"].shape == (4096, 1000, 2)
    assert scope["paths"].shape == (8, 1000, 2)
    assert float((adapted(t[[0, -1]]) - vias.y).abs().max()) < 1e-8


def test_readme_pose_example_runs(shared_data, monkeypatch):
    monkeypatch.chdir(README.parent)
    scope: dict = {}
    exec(compile("import torch\nimport torchpwlfd as tp\n" + blocks()[1], "README pose example", "exec"), scope)
    assert bool(scope["ik"].reachable.all())
    assert scope["report"].max_position_error_m < 5e-3
    assert torch.allclose(scope["quat"].norm(dim=-1), torch.ones(()).double(), atol=1e-9)
