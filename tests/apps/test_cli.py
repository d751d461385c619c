"""tests for torchpwlfd/cli.py: --version, a help text a person can read, choices and defaults shown."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

import torchpwlfd
from torchpwlfd import cli
from torchpwlfd.benchmarks.table1 import METHODS

ROOT = Path(__file__).resolve().parents[2]


def _help(capsys, *argv: str) -> str:
    with pytest.raises(SystemExit) as exit_info:
        cli.main([*argv, "--help"])
    assert exit_info.value.code == 0
    return capsys.readouterr().out


def test_version(capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["--version"])
    assert exit_info.value.code == 0
    assert capsys.readouterr().out == f"torchpwlfd {torchpwlfd.__version__}\n"


@pytest.mark.parametrize("command", [(), ("demo",), ("table1",), ("bench",)], ids=lambda c: " ".join(c) or "top")
def test_help_is_plain_text(capsys, command):
    """No reStructuredText markup (``literal``, :role:`x`) in what argparse prints as written."""
    text = _help(capsys, *command)
    assert "``" not in text and not re.search(r":[a-z]+:`", text), text
    assert "(default: None)" not in text and "(default: False)" not in text


def test_top_level_help_describes_the_package(capsys):
    text = " ".join(_help(capsys).split())
    assert "pathwise (Matheron) conditioning" in text
    assert "--version" in text
    for command in ("demo", "table1", "bench"):
        assert command in text


def _option_help(text: str, option: str) -> str:
    """The help of one option: from its line to the next option, whitespace collapsed."""
    match = re.search(rf"^  {option}\b(.*?)(?=^  -|\Z)", text, re.S | re.M)
    assert match, f"{option} not in help:\n{text}"
    return " ".join(match.group(1).split())


def test_table1_help_documents_every_option(capsys):
    text = _help(capsys, "table1")
    seed = _option_help(text, "--seed")
    assert "random" in seed and "(default: 0)" in seed
    methods = _option_help(text, "--methods")
    for name in METHODS:  # the choices are listed, each name whole (not broken at a hyphen)
        assert re.search(rf"(?<![\w-]){re.escape(name)}(?![\w-])", methods), (name, methods)
    assert "(default: all)" in methods
    assert "(default: Sshape)" in _option_help(text, "--shapes")
    assert "(default: 5)" in _option_help(text, "--repeats")
    assert "(default: 1)" in _option_help(text, "--threads")


def test_bench_help_shows_the_default_sections(capsys):
    assert "(default: fit,adapt,batched,scaling)" in _option_help(_help(capsys, "bench"), "--only")


def test_table1_rejects_an_unknown_method_listing_the_choices(capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["table1", "--methods", "pathwise", "tp-foo"])
    assert exit_info.value.code == 2
    error = capsys.readouterr().err
    assert "invalid choice: 'tp-foo'" in error
    for name in METHODS:
        assert repr(name) in error


def test_table1_runs_a_chosen_method(capsys):
    """The parsed choices reach the benchmark: one method, one repeat, one row per scenario."""
    assert cli.main(["table1", "--methods", "pathwise", "--repeats", "1", "--json"]) == 0
    out = capsys.readouterr().out
    assert out.count('"method": "pathwise"') == 4 and "tp-gmm" not in out


@pytest.mark.slow
def test_quiet_demo_prints_nothing(tmp_path):
    """``demo --quiet`` in a fresh process: exit 0, the files written, and not one byte on either
    stream (no progress, no closing lines, no pybullet banner, no warning)."""
    pytest.importorskip("pybullet")
    pytest.importorskip("rerun")
    pytest.importorskip("matplotlib")
    result = subprocess.run([sys.executable, "-m", "torchpwlfd.cli", "demo", "--smoke", "--quiet", "--out",
                             str(tmp_path)], capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert result.returncode == 0, result.stderr
    assert result.stdout == "" and result.stderr == "", (result.stdout, result.stderr)
    for name in ("demo_lasa.png", "demo_iiwa.png", "metrics.json", "recording.rrd"):
        assert (tmp_path / name).is_file(), name


def test_quiet_logs_errors_only():
    """``--quiet`` raises the log threshold to ERROR (warnings silenced); ``-v`` overrides it."""
    import logging

    parser = cli.build_parser()
    assert cli._log_level(parser.parse_args(["demo", "--out", "x", "--quiet"])) == logging.ERROR
    assert cli._log_level(parser.parse_args(["-v", "demo", "--out", "x", "--quiet"])) == logging.INFO
    assert cli._log_level(parser.parse_args(["demo", "--out", "x"])) == logging.WARNING
    assert cli._log_level(parser.parse_args(["table1"])) == logging.WARNING


def test_demo_help_lists_the_robots(capsys):
    text = _help(capsys, "demo")
    robot = _option_help(text, "--robot")
    assert "{iiwa,panda,adam}" in text and "(default: iiwa)" in robot
    assert "adam" in _option_help(text, "--urdf") and "required" in _option_help(text, "--urdf")


def test_demo_rejects_an_unknown_robot(capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["demo", "--robot", "ur5", "--out", "unused"])
    assert exit_info.value.code == 2
    assert "invalid choice: 'ur5'" in capsys.readouterr().err


def test_demo_adam_without_urdf_says_where_to_get_it(capsys, tmp_path):
    """One clear line, exit 1, nothing run or written."""
    out = tmp_path / "out"
    assert cli.main(["demo", "--robot", "adam", "--out", str(out)]) == 1
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("torchpwlfd demo: error: ValueError: --urdf PATH is required "
                                                   "for --robot adam"), captured.err
    assert "your copy of robotDummy.urdf" in lines[0] and "licence" in lines[0]
    assert "shared" not in lines[0]  # a user's install has no project folder beside it
    assert captured.out == "" and not out.exists()
