"""The benchmarks find the recordings and ADAM's model through environment variables only: never
a path beside the repository."""

from __future__ import annotations

from pathlib import Path

from torchpwlfd.benchmarks import recordings

PACKAGE = Path(__file__).resolve().parents[2] / "torchpwlfd"


def test_without_the_variables_nothing_is_found(monkeypatch):
    monkeypatch.delenv(recordings.DATA_ENV, raising=False)
    monkeypatch.delenv(recordings.ADAM_URDF_ENV, raising=False)
    assert recordings.data_dir() is None and recordings.adam_urdf() is None
    from torchpwlfd.benchmarks.obstacles_arm import format_arm_obstacles, robot_model
    from torchpwlfd.benchmarks.speed import pose_demonstration_7d

    assert robot_model("iiwa", quick=True) is None  # the iiwa section is skipped
    assert "set $TORCHPWLFD_DATA" in format_arm_obstacles({"clearance_m": 0.02, "iiwa": None, "panda": None})[1]
    assert pose_demonstration_7d(50)[1] == "shipped recording"


def test_the_variables_name_the_files(monkeypatch, tmp_path):
    monkeypatch.setenv(recordings.DATA_ENV, str(tmp_path))
    monkeypatch.setenv(recordings.ADAM_URDF_ENV, str(tmp_path / "robotDummy.urdf"))
    assert recordings.data_dir() == tmp_path
    assert recordings.adam_urdf() == tmp_path / "robotDummy.urdf"
    assert recordings.adam_urdf("given.urdf") == Path("given.urdf")  # the argument first
    monkeypatch.setenv(recordings.DATA_ENV, str(tmp_path / "absent"))
    assert recordings.data_dir() is None


_ELSEWHERE: set[str] = set()  # package files allowed to name the paths (none)
_MARKS = ("../shared", "shared/data", "shared/robots", '"shared"')


def test_the_package_never_names_the_project_folder_beside_it():
    """A user's install has no ``../shared``: no module or shipped file of the package, and not the
    README, names it."""
    files = [p for p in PACKAGE.rglob("*") if p.is_file() and p.suffix in (".py", ".csv", ".md", ".toml")]
    offenders = [str(p.relative_to(PACKAGE)) for p in files
                 if str(p.relative_to(PACKAGE)) not in _ELSEWHERE and any(m in p.read_text() for m in _MARKS)]
    assert not offenders, offenders
    readme = (PACKAGE.parent / "README.md").read_text()
    assert not [m for m in _MARKS if m in readme]
