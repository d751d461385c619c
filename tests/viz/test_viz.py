"""Tests of torchpwlfd.viz: the Rerun recording read back from its .rrd, and the matplotlib figures."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
import torch

import torchpwlfd as tp

from torchpwlfd.viz import plots
from torchpwlfd.viz.rerun import Recording, axes_vectors, read_rrd

from conftest import rounding_tol

T = 25


def _z_rotation(angle: torch.Tensor) -> torch.Tensor:
    """Unit quaternions xyzw `(..., 4)` of rotations by ``angle`` about z."""
    zeros = torch.zeros_like(angle)
    return torch.stack([zeros, zeros, torch.sin(angle / 2), torch.cos(angle / 2)], dim=-1)


@pytest.fixture
def rerun_sdk():
    """Skip where rerun-sdk (with its .rrd reader) is not installed."""
    return pytest.importorskip("rerun.chunk")


@pytest.fixture(autouse=True)
def _matplotlib():
    pytest.importorskip("matplotlib")


@pytest.fixture
def session():
    """A small synthetic session: grid, 3-D mean path with orientations, demonstrations."""
    t = torch.linspace(0.0, 2.0, T, dtype=torch.float64)
    position = torch.stack([torch.sin(t), torch.cos(t), 0.1 * t], dim=-1)
    quaternion = _z_rotation(0.5 * t)
    demos = [tp.Demonstration(t, position + 0.01 * k) for k in range(2)]
    demos.append(tp.PoseDemonstration(t[:20], position[:20], quaternion[:20]))
    return t, position, quaternion, demos


def _vectors(path, entity: str, component: str = "Arrows3D:vectors") -> np.ndarray:
    """All vectors of ``component`` logged at ``entity`` in the .rrd (rows concatenated)."""
    from rerun.chunk import RrdReader

    out = []
    for chunk in RrdReader(path).stream():
        if chunk.entity_path.lstrip("/") == entity:
            batch = chunk.to_record_batch()
            if component in batch.schema.names:
                for row in batch.column(component).to_pylist():
                    out.extend(row)
    return np.asarray(out, dtype=float)


def test_import_is_light():
    code = (
        "import sys, torchpwlfd, torchpwlfd.viz; "
        "print(int('rerun' in sys.modules), int('matplotlib' in sys.modules))"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == ["0", "0"]


def test_rrd_round_trip_entities_and_time_points(tmp_path, session, rerun_sdk):
    t, position, quaternion, demos = session
    var = torch.full_like(position, 0.01)
    adapted = position.expand(2, T, 3) + torch.tensor([[[0.1, 0.0, 0.0]], [[0.0, 0.2, 0.0]]], dtype=torch.float64)
    samples = position + 0.05 * torch.randn(4, T, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    t_new = torch.tensor([0.3, 1.0, 1.7], dtype=torch.float64)
    y_new = torch.randn(2, 3, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(2))
    y_new[0, 1, 2] = float("nan")  # z free at via-point 1 of set 0: not drawn, and not on plots/z

    rec = Recording("torchpwlfd-test", dim_names=["x", "y", "z"])
    rec.log_demonstrations(demos)
    rec.log_prediction(t, position, var)
    rec.log_via_points(t[[0, 12]], position[[0, 12]], quaternion[[0, 12]], name="prior")
    rec.log_via_points(t_new, y_new, name="new")
    rec.log_trajectory("prior", t, position, quaternion)
    rec.log_trajectory("adapted", t, adapted, quaternion.expand(2, T, 4))
    rec.log_samples(t, samples)
    rec.log_joint_targets(t, torch.zeros(T, 7))
    rec.log_simulated(t, position)
    for k in range(3):
        rec.log_trajectory("online", t, position + k, step=k)
        rec.log_via_points(t_new, y_new[0] + k, name="online", step=k)
        rec.log_scalars("loop/latency_ms", 2.0 + k, step=k)
    rec.log_scalars("sim/error", torch.zeros(T, 2), t=t, names=["position", "orientation"])
    path = rec.save(tmp_path / "session.rrd")
    rec.close()

    index = read_rrd(path)
    assert set(index) == set(rec.entity_paths)

    expected_times: dict[str, int] = {}
    for k, n in enumerate([T, T, 20]):
        expected_times[f"world/demos/{k}/marker"] = n
        for dim in "xyz":
            expected_times[f"plots/{dim}/demos/{k}"] = n
    expected_times["world/demos/2/frame"] = 20
    for dim in "xyz":
        for series in ("mean", "upper", "lower", "prior", "adapted/0", "adapted/1", "simulated",
                       *(f"samples/{s}" for s in range(4))):
            expected_times[f"plots/{dim}/{series}"] = T
        expected_times[f"plots/{dim}/via/prior"] = 2
        expected_times[f"plots/{dim}/via/new/0"] = 2 if dim == "z" else 3
        expected_times[f"plots/{dim}/via/new/1"] = 3
    for name in ("prior", "adapted/0", "adapted/1"):
        expected_times[f"world/{name}/marker"] = T
        expected_times[f"world/{name}/frame"] = T
    expected_times["world/simulated/marker"] = T
    for j in range(1, 8):
        expected_times[f"robot/joint_targets/joint_{j}"] = T
    expected_times["sim/error/position"] = T
    expected_times["sim/error/orientation"] = T
    static_only = {
        "world", "world/demos/0", "world/demos/1", "world/demos/2", "world/demos/2/axes",
        "world/prior", "world/prior/axes", "world/adapted/0", "world/adapted/0/axes", "world/adapted/1",
        "world/adapted/1/axes", "world/simulated", *(f"world/samples/{s}" for s in range(4)),
        "world/via/prior", "world/via/prior/axes", "world/via/new/0", "world/via/new/1",
    }
    stepped = {"world/online", "world/via/online", "loop/latency_ms"}
    assert set(index) == set(expected_times) | static_only | stepped

    for entity, n in expected_times.items():
        assert index[entity].n_times("time") == n, entity
    for entity in static_only:
        assert index[entity].static and index[entity].n_times("time") == 0, entity
    for entity in stepped:
        np.testing.assert_array_equal(index[entity].times["step"], [0, 1, 2])  # integer steps
        assert not index[entity].static and index[entity].n_times("time") == 0, entity
    np.testing.assert_allclose(index["plots/x/mean"].times["time"], t.numpy(), atol=1e-9)
    np.testing.assert_allclose(index["plots/x/via/new/1"].times["time"], t_new.numpy(), atol=1e-9)
    assert "LineStrips3D:strips" in index["world/adapted/1"].components
    assert "Arrows3D:vectors" in index["world/prior/frame"].components
    # 25 samples -> axes every 2 samples -> 13 frames of 3 arrows.
    assert _vectors(path, "world/prior/axes").shape == (39, 3)

    from rerun.chunk import RrdReader

    reader = RrdReader(path)
    assert len(reader.recordings()) == 1 and len(reader.blueprints()) == 1
    assert reader.recordings()[0].application_id == "torchpwlfd-test"


def test_rrd_axes_follow_quaternion(tmp_path, rerun_sdk):
    length = 0.25
    rec = Recording("axes", axis_length=length)
    quarter_turn = _z_rotation(torch.tensor([math.pi / 2], dtype=torch.float64))
    rec.log_via_points(torch.tensor([0.5]), torch.tensor([[1.0, 2.0, 3.0]]), quarter_turn, name="new")
    path = rec.save(tmp_path / "axes.rrd")
    rec.close()
    vectors = _vectors(path, "world/via/new/axes")
    # x -> +y, y -> -x, z -> z for a quarter turn about z.
    np.testing.assert_allclose(vectors, length * np.array([[0, 1, 0], [-1, 0, 0], [0, 0, 1]]), atol=1e-6)
    origins = _vectors(path, "world/via/new/axes", "Arrows3D:origins")
    np.testing.assert_allclose(origins, np.tile([1.0, 2.0, 3.0], (3, 1)), atol=1e-6)


@pytest.mark.parametrize("ulps", [0, 4])
def test_axes_vectors_are_rotation_columns(ulps):
    # axes_vectors works in float64 whatever the input, so the bound is validated by perturbation:
    # the angles moved by 4 ulps (ulps=4) stay inside it too
    angle = torch.tensor([0.0, math.pi], dtype=torch.float64) * (1 + ulps * float(torch.finfo(torch.float64).eps))
    q = _z_rotation(angle)
    vectors = axes_vectors(q, 2.0)
    assert vectors.shape == (2, 3, 3)
    tol = rounding_tol(2.0, n=4)  # rotation columns times 2; cos(fl(pi) / 2) = 6e-17
    np.testing.assert_allclose(vectors[0], 2.0 * np.eye(3), rtol=0, atol=tol)
    np.testing.assert_allclose(vectors[1], 2.0 * np.diag([-1.0, -1.0, 1.0]), rtol=0, atol=tol)


def test_recording_2d_with_path_at_construction(tmp_path, rerun_sdk):
    path = tmp_path / "sub" / "planar.rrd"
    rec = Recording("planar", path=path)
    t = np.linspace(0.0, 1.0, 10)
    y = np.stack([t, t**2], axis=-1)
    rec.log_trajectory("prior", t, y)
    rec.log_via_points(np.array([0.2, 0.8]), y[[2, 8]], direction=np.array([[1.0, 0.0], [np.nan, np.nan]]))
    assert rec.dim == 2
    assert rec.save() == path
    with pytest.raises(ValueError, match="already streams"):
        rec.save(tmp_path / "other.rrd")
    rec.close()
    index = read_rrd(path)
    assert index["world/prior/marker"].n_times() == 10
    assert index["plots/dim_1/via/new"].n_times() == 2
    strip = _vectors(path, "world/prior", "LineStrips3D:strips")[0]  # the one strip, (T, 3)
    assert strip.shape == (10, 3)
    np.testing.assert_allclose(strip[:, 2], 0.0)  # 2-D data lies on z = 0
    np.testing.assert_allclose(strip[:, :2], y, atol=1e-6)
    direction = _vectors(path, "world/via/new/direction")
    assert direction.shape == (1, 3) and direction[0, 0] > 0 and direction[0, 1] == 0


def test_recording_errors(tmp_path, rerun_sdk):
    rec = Recording("errors")
    t = torch.linspace(0, 1, 5)
    with pytest.raises(ValueError, match="t has 5 times"):
        rec.log_trajectory("prior", t, torch.zeros(6, 3))
    rec.log_trajectory("one_d", t, torch.zeros(5, 1))  # 1-D: time series only, no world entity
    assert rec.entity_paths == ["plots/dim_0/one_d"]
    with pytest.raises(ValueError, match="name"):
        rec.log_trajectory("bad name", t, torch.zeros(5, 3))
    with pytest.raises(ValueError, match="unit quaternions"):
        rec.log_trajectory("prior", t, torch.zeros(5, 3), torch.zeros(5, 4))
    with pytest.raises(ValueError, match="quaternion must have shape"):
        rec.log_trajectory("prior", t, torch.zeros(5, 3), torch.zeros(4, 4))
    with pytest.raises(ValueError, match="strictly increasing"):
        rec.log_prediction(torch.tensor([0.0, 2.0, 1.0]), torch.zeros(3, 2))
    with pytest.raises(ValueError, match="non-negative"):
        rec.log_prediction(t, torch.zeros(5, 2), -torch.ones(5, 2))
    with pytest.raises(ValueError, match="exactly one of t"):
        rec.log_scalars("loop/latency", 1.0)
    with pytest.raises(ValueError, match="step must be >= 0"):
        rec.log_trajectory("online", t, torch.zeros(5, 3), step=-1)
    with pytest.raises(TypeError, match="step must be an int"):
        rec.log_trajectory("online", t, torch.zeros(5, 3), step=True)
    with pytest.raises(ValueError, match="M = 2"):
        rec.log_via_points(torch.tensor([0.1, 0.2, 0.3]), torch.zeros(2, 3))
    with pytest.raises(ValueError, match="path must be given"):
        rec.save()
    with pytest.raises(ValueError, match="dim must be"):
        Recording("errors", dim=4)
    with pytest.raises(FileNotFoundError):
        read_rrd(tmp_path / "missing.rrd")
    rec.close()


# --------------------------------------------------------------------------- figures
def _assert_png(path, min_bytes: int = 10_000) -> None:
    from matplotlib.image import imread

    assert path.is_file() and path.stat().st_size > min_bytes
    pixels = imread(path)[..., :3]
    assert pixels.shape[0] > 200 and pixels.shape[1] > 200
    assert pixels.std() > 0.02  # not a blank canvas
    assert len(np.unique(pixels.reshape(-1, 3), axis=0)) > 50  # lines, bands, text in several colours


def test_plot_dimensions(tmp_path, session):
    t, position, _, demos = session
    corrected = position.expand(3, T, 3) + 0.1 * torch.arange(3.0, dtype=torch.float64).reshape(3, 1, 1)
    y_v = torch.randn(3, 2, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(3))
    y_v[1, 0, 0] = float("nan")
    fig = plots.plot_dimensions(
        t, position, torch.full_like(position, 0.01), corrected, t_v=torch.tensor([0.5, 1.5]), y_v=y_v,
        demos=demos, corrected_var=torch.full_like(corrected, 1e-3), dim_names=["x", "y", "z"],
        path=tmp_path / "dims.png",
    )
    _assert_png(tmp_path / "dims.png")
    assert len(fig.axes) == 9
    prior_ax, correction_ax, corrected_ax = fig.axes[:3]
    assert len(prior_ax.lines) == 3 + 1 and len(prior_ax.collections) == 1  # demos, mean; band
    assert len(correction_ax.lines) == 1 + 3 and len(correction_ax.collections) == 3  # zero, sets; vias
    assert len(corrected_ax.lines) == 1 + 3 and len(corrected_ax.collections) == 3 + 3  # bands + vias
    np.testing.assert_allclose(correction_ax.lines[3].get_ydata(), 0.2, rtol=0, atol=rounding_tol(1.0, n=4))  # a difference of values <= 1
    # the plot works in float64; the formula (p + 0.2) - p against 0.2 checked at float32's eps on the same data
    p32 = position.float().numpy()
    np.testing.assert_allclose((p32 + np.float32(0.2)) - p32, np.float32(0.2), rtol=0, atol=rounding_tol(1.0, torch.float32, n=4))
    vias_set_1 = corrected_ax.collections[3].get_offsets()  # set 1's via-points, the NaN one left off
    assert vias_set_1.shape == (1, 2)
    assert [ax.get_title() for ax in fig.axes[:3]] == ["prior", "correction", "corrected"]

    fig = plots.plot_dimensions(t, position[:, 0])
    assert len(fig.axes) == 1 and len(fig.axes[0].lines) == 1 and len(fig.axes[0].collections) == 0
    with pytest.raises(ValueError, match="corrected must have shape"):
        plots.plot_dimensions(t, position, corrected=position[:-1])
    with pytest.raises(ValueError, match="given together"):
        plots.plot_dimensions(t, position, corrected=corrected, y_v=y_v)
    with pytest.raises(ValueError, match="3 via-point sets"):
        plots.plot_dimensions(t, position, corrected=corrected[:2], t_v=torch.tensor([0.5, 1.5]), y_v=y_v)


@pytest.mark.parametrize("ulps", [0, 4])
def test_u_frame_opens_along_heading(ulps):
    # float64 only (numpy): the bound validated by perturbation, the heading moved by 4 ulps (ulps=4)
    heading = math.pi / 2 * (1 + ulps * float(np.finfo(np.float64).eps))
    corners = plots.u_frame([1.0, 2.0], heading, size=2.0, depth=1.0)
    # Opening upwards (+y): base from (2, 2) to (0, 2), arms up to y = 3.
    np.testing.assert_allclose(corners, [[0.0, 3.0], [0.0, 2.0], [2.0, 2.0], [2.0, 3.0]], rtol=0, atol=rounding_tol(3.0, n=4))  # rotated by fl(pi/2)


def test_plot_trajectory_2d(tmp_path, session):
    t, position, _, demos = session
    prior = position[:, :2]
    adapted = prior.expand(2, T, 2) + 0.1
    frames = {"position": prior[[0, -1]], "heading": torch.tensor([0.0, math.pi])}
    fig = plots.plot_trajectory_2d(
        {"prior": prior, "adapted": adapted}, via_points=adapted[:, [0, -1]], frames=frames,
        demos=demos[:2], path=tmp_path / "traj.png",
    )
    _assert_png(tmp_path / "traj.png")
    ax = fig.axes[0]
    assert len(ax.lines) == 2 + 1 + 2 + 2  # demos, prior, adapted sets, U-frames
    assert len(ax.collections) == 2 + 2  # one via-point scatter per set; start, goal
    np.testing.assert_allclose(ax.lines[-1].get_xydata(), plots.u_frame(prior[-1], math.pi, 0.08 * 2.0), atol=0.05)

    fig = plots.plot_trajectory_2d([prior, adapted], frames=[[0.0, 1.0, 0.0]])
    assert len(fig.axes[0].lines) == 1 + 2 + 1
    with pytest.raises(ValueError, match="frames must have shape"):
        plots.plot_trajectory_2d(prior, frames=[[0.0, 1.0]])


def test_plot_path_3d(tmp_path, session):
    t, position, quaternion, _ = session
    fig = plots.plot_path_3d(position, quaternion, axes_every=5, via_points=position[[0, -1]],
                             path=tmp_path / "path3d.png")
    _assert_png(tmp_path / "path3d.png")
    ax = fig.axes[0]
    assert len(ax.lines) == 1
    assert len(ax.collections) == 3 + 1 + 2  # x, y, z axes; via-points; start, goal
    assert len(ax.collections[0].get_segments()) == 5  # samples 0, 5, 10, 15, 20

    fig = plots.plot_path_3d(position.expand(2, T, 3), labels=["a", "b"], mark_ends=False)
    assert len(fig.axes[0].lines) == 2 and len(fig.axes[0].collections) == 0
    with pytest.raises(ValueError, match="quaternion must have shape"):
        plots.plot_path_3d(position, quaternion[:-1])
    with pytest.raises(ValueError, match="axes_every"):
        plots.plot_path_3d(position, quaternion, axes_every=0)


def _drawn_labels(ax) -> set[str]:
    """Labels of the visible artists of ``ax`` that a legend may list (not ``_``-prefixed)."""
    artists = [*ax.lines, *ax.collections]
    return {a.get_label() for a in artists if a.get_visible() and not a.get_label().startswith("_")}


def _legend_texts(ax) -> list[str]:
    legend = ax.get_legend()
    assert legend is not None
    return [text.get_text() for text in legend.get_texts()]


def _assert_legend_is_what_is_drawn(ax) -> list[str]:
    """The legend lists every labelled, visible artist once, and nothing else."""
    texts = _legend_texts(ax)
    assert len(texts) == len(set(texts)), texts
    assert set(texts) == _drawn_labels(ax), (texts, _drawn_labels(ax))
    return texts


def _by_label(ax, label: str):
    (artist,) = [c for c in ax.collections if c.get_label() == label]
    return artist


def test_sets_are_named_alike_in_every_figure(session):
    """One set name, given once, in the per-dimension, 2-D and 3-D figures' legends."""
    t, position, quaternion, _ = session
    names = ["goal moved", "waypoint raised"]
    adapted = position.expand(2, T, 3) + torch.tensor([[[0.1, 0, 0]], [[0, 0.1, 0]]], dtype=torch.float64)
    dims = plots.plot_dimensions(t, position, corrected=adapted, set_names=names)
    flat = plots.plot_trajectory_2d({"prior mean": position, **{n: adapted[b] for b, n in enumerate(names)}})
    paths = plots.plot_path_3d(torch.cat([position[None], adapted]), labels=["prior mean", *names])
    for ax in (dims.axes[2], flat.axes[0], paths.axes[0]):
        texts = _assert_legend_is_what_is_drawn(ax)
        assert [x for x in texts if x in names] == names
    # unnamed: "set 0", "set 1" in both figures that name sets themselves
    assert {"set 0", "set 1"} <= set(_legend_texts(plots.plot_dimensions(t, position, corrected=adapted).axes[2]))
    assert {"set 0", "set 1"} <= set(_legend_texts(plots.plot_path_3d(adapted).axes[0]))
    with pytest.raises(ValueError, match="set_names has 1 entries but corrected has 2 sets"):
        plots.plot_dimensions(t, position, corrected=adapted, set_names=["one"])


def test_start_and_goal_are_marked(session):
    t, position, quaternion, _ = session
    adapted = position[:, :2].expand(2, T, 2) + torch.tensor([[[0.1, 0.0]], [[0.0, 0.2]]], dtype=torch.float64)
    ax = plots.plot_trajectory_2d({"prior mean": position[:, :2], "adapted": adapted}).axes[0]
    assert {"start", "goal"} <= set(_assert_legend_is_what_is_drawn(ax))
    every = torch.cat([position[None, :, :2], adapted]).numpy()  # the three drawn trajectories
    np.testing.assert_array_equal(_by_label(ax, "start").get_offsets(), every[:, 0])  # the same numbers, copied
    np.testing.assert_array_equal(_by_label(ax, "goal").get_offsets(), every[:, -1])  # the same numbers, copied
    ax3 = plots.plot_path_3d(position, quaternion).axes[0]
    assert {"start", "goal"} <= set(_assert_legend_is_what_is_drawn(ax3))
    for label, row in (("start", 0), ("goal", -1)):
        xyz = np.stack([np.asarray(c) for c in _by_label(ax3, label)._offsets3d], -1)
        np.testing.assert_array_equal(xyz, position.numpy()[[row]])  # the same numbers, copied
    unmarked = plots.plot_trajectory_2d(adapted, mark_ends=False).axes[0]
    assert not {"start", "goal"} & _drawn_labels(unmarked)


def test_orientation_axes_have_a_colour_key_and_the_axes_units(session):
    from matplotlib.colors import to_rgba

    t, position, quaternion, _ = session
    ax = plots.plot_path_3d(position.expand(2, T, 3), quaternion.expand(2, T, 4), labels=["a", "b"]).axes[0]
    texts = _assert_legend_is_what_is_drawn(ax)
    handles = dict(zip(texts, ax.get_legend().legend_handles))
    for label, colour in zip(("frame x axis", "frame y axis", "frame z axis"), ("#e62828", "#28c828", "#285ae6")):
        assert label in texts  # once, though both paths draw their axes
        np.testing.assert_array_equal(_by_label(ax, label).get_colors()[0], to_rgba(colour))
        np.testing.assert_array_equal(to_rgba(handles[label].get_color()), to_rgba(colour))
    assert (ax.get_xlabel(), ax.get_ylabel(), ax.get_zlabel()) == ("x [m]", "y [m]", "z [m]")
    ax = plots.plot_path_3d(position, unit="mm").axes[0]
    assert (ax.get_xlabel(), ax.get_zlabel()) == ("x [mm]", "z [mm]")
    assert "frame x axis" not in _drawn_labels(ax)  # no quaternions, no axes, no key
    ax = plots.plot_trajectory_2d(position[:, :2], unit="mm").axes[0]
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("x [mm]", "y [mm]")
    dims = plots.plot_dimensions(t, position, dim_names=["x [m]", "y [m]", "z [m]"])
    assert [a.get_ylabel() for a in dims.axes] == ["x [m]", "y [m]", "z [m]"] and dims.axes[-1].get_xlabel() == "t [s]"


def test_a_band_or_demonstration_under_the_mean_is_not_listed(session):
    """A band narrower than the mean line, and a demonstration it covers, are named by the mean's
    entry; a wide band and demonstrations off the mean get entries of their own."""
    t, position, _, _ = session
    covered = plots.plot_dimensions(t, position, torch.full_like(position, 1e-12), demos=[(t, position)])
    texts = _assert_legend_is_what_is_drawn(covered.axes[0])
    assert [" ".join(x.split()) for x in texts] == ["prior mean (covers the demonstration and its ± 2 std band)"]
    shown = plots.plot_dimensions(t, position, torch.full_like(position, 0.04),
                                  demos=[(t, position + 0.3), (t, position - 0.3)])
    assert _assert_legend_is_what_is_drawn(shown.axes[0]) == ["demonstrations", "prior mean", "prior ± 2 std"]


def _rows():
    rows = []
    for i, method in enumerate(["pathwise", "tp-gmm", "tp-promp", "tp-gpr", "synthetic tp-gmm"]):
        for j, scenario in enumerate(["final near", "final far", "both near", "both far"]):
            for shape, offset in (("heee", 0.0), ("Sshape", 0.1)):
                rows.append(dict(method=method, scenario=scenario, shape=shape, start_cos=0.9 - 0.1 * i + offset,
                                 end_cos=0.5 + 0.1 * j, end_dist=0.01 * (i + 1), extent=100.0,
                                 time_s=0.03 * (i + 1)))
    rows[-1]["end_dist"] = None  # a failed baseline run: left out of the mean
    return rows


def test_plot_method_comparison(tmp_path):
    from matplotlib.container import BarContainer

    rows = _rows()
    fig = plots.plot_method_comparison(rows, title="Table 1", path=tmp_path / "table1.png")
    _assert_png(tmp_path / "table1.png")
    assert len(fig.axes) == 4 + 1
    bars = [[c for c in ax.containers if isinstance(c, BarContainer)] for ax in fig.axes[:4]]
    for containers in bars:
        assert len(containers) == 5 and all(len(c.patches) == 4 for c in containers)
    # start_cos of tp-gmm averaged over the two shapes: (0.8 + 0.9) / 2.
    heights = [p.get_height() for p in bars[0][1].patches]
    np.testing.assert_allclose(heights, 0.85, rtol=0, atol=rounding_tol(1.0, n=2))  # (0.8 + 0.9) / 2, rounded
    # matplotlib keeps float64; the same formula at float32's eps on the same arithmetic
    mean32 = (np.float32(0.8) + np.float32(0.9)) / np.float32(2)
    np.testing.assert_allclose(mean32, np.float32(0.85), rtol=0, atol=rounding_tol(1.0, torch.float32, n=2))
    # end_dist of the last method in "both far" comes from its one remaining shape.
    assert bars[2][4].patches[3].get_height() == pytest.approx(0.05)
    assert fig.axes[3].get_yscale() == "log"
    table = fig.axes[4].tables[0]
    assert len(table.get_celld()) == (20 + 1) * 8  # header + one row per method and scenario

    fig = plots.plot_method_comparison(rows, metrics=["end_dist"], table=False)
    assert len(fig.axes) == 1
    with pytest.raises(ValueError, match="missing the key"):
        plots.plot_method_comparison([{k: v for k, v in rows[0].items() if k != "extent"}])
    with pytest.raises(ValueError, match="at least one row"):
        plots.plot_method_comparison([])
    with pytest.raises(ValueError, match="metrics entries"):
        plots.plot_method_comparison(rows, metrics=["speed"])
    with pytest.raises(ValueError, match="must be a number"):
        plots.plot_method_comparison([{**rows[0], "time_s": "fast"}])


def test_save_figure_rejects_non_figures(tmp_path):
    with pytest.raises(TypeError, match="Figure"):
        plots.save_figure(object(), tmp_path / "x.png")
    fig = plots.plot_dimensions(np.linspace(0, 1, 5), np.zeros((5, 1)))
    written = plots.save_figure(fig, tmp_path / "deep" / "dir" / "fig.pdf")
    assert written.is_file() and written.read_bytes()[:4] == b"%PDF"
