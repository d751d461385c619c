"""Table I harness: row contract, reproducibility, scenario geometry, summaries, formatting, and
the pathwise method's targets on a few shapes (the full 30-shape run is a benchmark, not a test)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from torchpwlfd import metrics
from torchpwlfd.baselines import Frame, endpoint_frames
from torchpwlfd.benchmarks import table1

from conftest import rounding_tol

METRIC_KEYS = ("start_cos", "end_cos", "end_dist", "extent")


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def default_rows():
    return table1.run_table1(repeats=1, seed=0)


def test_rows_have_exactly_the_contract_keys_and_types(default_rows):
    assert len(default_rows) == len(table1.METHODS) * len(table1.SCENARIOS)
    for row in default_rows:
        assert tuple(sorted(row)) == tuple(sorted(table1.ROW_KEYS))
        assert {"method", "scenario", "shape"} == {k for k, v in row.items() if isinstance(v, str)}
        for key in (*METRIC_KEYS, "time_s"):
            assert type(row[key]) is float and math.isfinite(row[key])
        assert -1.0 <= row["start_cos"] <= 1.0 and -1.0 <= row["end_cos"] <= 1.0
        assert row["end_dist"] >= 0.0 and row["time_s"] > 0.0
        assert row["shape"] == table1.DEFAULT_SHAPE == "Sshape"
    assert {(r["method"], r["scenario"]) for r in default_rows} == {
        (m, s.name) for m in table1.METHODS for s in table1.SCENARIOS
    }
    assert json.loads(json.dumps(default_rows)) == default_rows


def test_pathwise_meets_its_targets_on_the_default_shape(default_rows):
    failures = table1.target_failures(default_rows)
    assert failures == [], failures
    pathwise = [r for r in default_rows if r["method"] == "pathwise"]
    assert len(pathwise) == 4
    for row in pathwise:
        assert row["start_cos"] >= 0.999 and row["end_cos"] >= 0.999
        assert row["end_dist"] <= 1e-4 * row["extent"]


def test_one_demonstration_baselines_fail_the_far_scenario(default_rows):
    # The comparison's point: without varied demonstrations, the frame-product methods cannot
    # reach the moved end frame (End Dist is a sizeable share of the extent).
    both_far = {r["method"]: r for r in default_rows if r["scenario"] == "both far"}
    for method in ("tp-gmm", "tp-promp", "tp-gpr"):
        assert both_far[method]["end_dist"] > 0.1 * both_far[method]["extent"]
    assert both_far["tp-gmm-synthetic"]["end_dist"] < both_far["tp-gmm"]["end_dist"]


def test_fixed_seed_reproduces_the_metrics(default_rows):
    methods = ("pathwise", "tp-gmm-synthetic")
    again = table1.run_table1(methods=methods, repeats=1, seed=0)
    before = [r for r in default_rows if r["method"] in methods]
    key = lambda r: (r["method"], r["scenario"])  # noqa: E731
    for a, b in zip(sorted(before, key=key), sorted(again, key=key)):
        assert key(a) == key(b)
        for k in METRIC_KEYS:
            assert a[k] == b[k], (key(a), k)
    other = table1.run_table1(methods=("tp-gmm-synthetic",), repeats=1, seed=1)
    changed = [
        abs(a["end_dist"] - b["end_dist"])
        for a in other
        for b in before
        if b["method"] == "tp-gmm-synthetic" and a["scenario"] == b["scenario"]
    ]
    assert max(changed) > 1e-9


def test_no_method_crashes_on_other_shapes():
    shapes = ("heee", "Multi_Models_1", "Angle")
    rows = table1.run_table1(shapes=shapes, repeats=1, seed=0)
    assert len(rows) == len(shapes) * len(table1.METHODS) * len(table1.SCENARIOS)
    assert {r["shape"] for r in rows} == set(shapes)
    for row in rows:
        assert all(math.isfinite(row[k]) for k in METRIC_KEYS)
    assert table1.target_failures(rows) == []


def test_scenario_frames_move_sideways_and_turn_as_documented():
    start, end = Frame([0.0, 0.0], 0.0), Frame([10.0, 0.0], math.pi / 2)
    scenarios = {s.name: s for s in table1.SCENARIOS}
    s_new, e_new = table1.scenario_frames((start, end), scenarios["both far"], extent=10.0)
    # a few roundings (the direction from the angle: cos(fl(pi / 2)) = 6e-17, offset x extent, the
    # sum; n = 3) of coordinates of the size of the extent: rounding_tol(extent, n=3). Frames are
    # float64 only: validated by inputs moved by a few ulps, which move the result inside the bound
    tol = rounding_tol(10.0, n=3)
    np.testing.assert_allclose(s_new.origin.numpy(), [0.0, -5.0], rtol=0, atol=tol)  # to the start frame's right
    np.testing.assert_allclose(e_new.origin.numpy(), [5.0, 0.0], rtol=0, atol=tol)  # to the end frame's left
    e64 = float(torch.finfo(torch.float64).eps)
    nudged = table1.scenario_frames((Frame([0.0, 0.0], 4 * e64), Frame([10.0, 0.0], math.pi / 2 * (1 + 4 * e64))),
                                    scenarios["both far"], extent=10.0 * (1 + 4 * e64))
    for frame, exact, unmoved in ((nudged[0], [0.0, -5.0], s_new), (nudged[1], [5.0, 0.0], e_new)):
        assert not torch.equal(frame.origin, unmoved.origin)  # the ulps show in the result
        np.testing.assert_allclose(frame.origin.numpy(), exact, rtol=0, atol=tol)
    assert s_new.angle == pytest.approx(-math.radians(75.0))
    assert e_new.angle == pytest.approx(math.pi / 2 + math.radians(75.0))
    s_near, e_near = table1.scenario_frames((start, end), scenarios["final near"], extent=10.0)
    np.testing.assert_allclose(s_near.origin.numpy(), [0.0, 0.0])
    assert s_near.angle == pytest.approx(0.0)
    assert float((e_near.origin - end.origin).norm()) == pytest.approx(1.2)
    assert e_near.angle - end.angle == pytest.approx(math.radians(30.0))


def test_the_demonstration_itself_scores_perfectly_in_its_own_frames():
    t, y = table1.load_demonstration("Sshape")
    assert t.shape == (1000,) and y.shape == (1000, 2)
    start, end = endpoint_frames(y)
    assert float(metrics.start_cos(y, start.direction)) == pytest.approx(1.0, abs=rounding_tol(1.0, n=8))  # unit vectors' dot
    assert float(metrics.end_cos(y, end.direction)) == pytest.approx(1.0, abs=rounding_tol(1.0, n=8))
    assert float(metrics.end_dist(y, start.origin, end.origin)) == 0.0


def fake_rows():
    rows = []
    for shape, cos, dist in (("A", 0.99, 1e-6), ("B", 0.5, 2e-3), ("C", 0.9, 1e-5)):
        for method in ("pathwise", "tp-gmm"):
            rows.append(
                dict(method=method, scenario="both far", shape=shape, start_cos=cos, end_cos=1.0,
                     end_dist=dist * 10.0, extent=10.0, time_s=0.01)
            )
    return rows


def test_summarize_reports_median_and_worst_with_its_shape():
    summary = table1.summarize(fake_rows())
    assert [(e["method"], e["scenario"]) for e in summary] == [("pathwise", "both far"), ("tp-gmm", "both far")]
    entry = summary[0]
    assert entry["n_shapes"] == 3
    assert entry["start_cos_median"] == pytest.approx(0.9)
    assert entry["start_cos_worst"] == pytest.approx(0.5) and entry["start_cos_worst_shape"] == "B"
    assert entry["end_dist_relative_median"] == pytest.approx(1e-5)
    assert entry["end_dist_relative_worst"] == pytest.approx(2e-3) and entry["end_dist_relative_worst_shape"] == "B"
    json.dumps(summary)


def test_target_failures_and_formatting():
    rows = fake_rows()
    failures = table1.target_failures(rows)
    assert sorted(r["shape"] for r in failures) == ["A", "B", "C"]  # A: cos 0.99 < 0.999
    text = table1.format_table1(rows)
    assert "distribution over 3 LASA shapes" in text and "published (paper, reference only)" in text
    assert "0.9997" in text  # the paper's pathwise Start Cos, "both far"
    assert "misses the targets" in text and "B / both far" in text


def test_single_shape_table_puts_published_beside_measured(default_rows):
    text = table1.format_table1(default_rows)
    lines = text.splitlines()
    assert "measured on LASA 'Sshape'" in lines[0]
    both_far_gmm = next(line for line in lines if line.startswith("both far") and " tp-gmm " in line)
    measured = next(r for r in default_rows if r["method"] == "tp-gmm" and r["scenario"] == "both far")
    assert f"{measured['start_cos']:9.4f}" in both_far_gmm
    assert both_far_gmm.rstrip().endswith("0.9125   0.5130   0.7769   0.0509")
    assert "meets the targets" in text


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="shapes"):
        table1.run_table1(shapes=("NotAShape",))
    with pytest.raises(ValueError, match="methods"):
        table1.run_table1(methods=("dmp",))
    with pytest.raises(ValueError, match="repeats"):
        table1.run_table1(methods=("tp-promp",), repeats=0)
    with pytest.raises(TypeError, match="seed"):
        table1.run_table1(methods=("tp-promp",), seed=0.5)
    with pytest.raises(ValueError, match="num_threads"):
        table1.run_table1(methods=("tp-promp",), num_threads=0)
    with pytest.raises(ValueError, match="method"):
        table1.make_method("dmp")
    with pytest.raises(ValueError, match="rows"):
        table1.summarize([{"method": "pathwise"}])
