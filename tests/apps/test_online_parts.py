"""The online loop's parts on their own: the settings, the via-point filter, the planner choice and
the typed obstacle block."""

from __future__ import annotations

import math
from dataclasses import dataclass

import pytest
import torch

import torchpwlfd as tp
from torchpwlfd.apps.online import JointPlanner, LoopOptions, OnlineAdaptationLoop, PosePlanner
from torchpwlfd.apps.online.clearance import ObstacleScene
from torchpwlfd.apps.online.filter import ViaPointFilter
from torchpwlfd.apps.online.results import Blocked

from .test_online import VIA_TIMES, reach_demonstration, robot  # noqa: F401

# the keyword defaults OnlineAdaptationLoop.__init__ had before its settings were grouped
OLD_DEFAULTS = dict(control_period=1 / 30, horizon_points=10, max_position_jump=0.1, max_rotation_jump=0.5,
                    confirm_ticks=15, push_threshold=0.01, ik_iterations=4, position_tolerance=2e-3,
                    orientation_tolerance=2e-2, damping=1e-6, lm_damping=0.1, obstacle_grid_points=200)


@dataclass
class Observation:
    position: torch.Tensor
    quaternion: torch.Tensor


@pytest.fixture(scope="module")
def primitive():
    return tp.PoseMovementPrimitive().fit([reach_demonstration()])


def test_the_settings_keep_their_names_and_defaults():
    assert {name: getattr(LoopOptions(), name) for name in LoopOptions.names()} == OLD_DEFAULTS


def test_keywords_and_options_give_the_same_loop(primitive, robot):
    by_keyword = OnlineAdaptationLoop(primitive, robot, VIA_TIMES, control_period=0.05, confirm_ticks=None)
    by_options = OnlineAdaptationLoop(primitive, robot, VIA_TIMES, options=LoopOptions(control_period=0.05,
                                                                                        confirm_ticks=None))
    assert by_keyword.options == by_options.options
    assert by_keyword.control_period == 0.05 and by_keyword.confirm_ticks is None
    both = OnlineAdaptationLoop(primitive, robot, VIA_TIMES, options=by_options.options, horizon_points=12)
    assert both.horizon_points == 12 and both.control_period == 0.05  # the keyword replaces the option
    assert isinstance(by_keyword.planner, PosePlanner) and not isinstance(by_keyword.planner, JointPlanner)
    with pytest.raises(TypeError, match="unexpected keyword arguments \\['control_periods'\\]"):
        OnlineAdaptationLoop(primitive, robot, VIA_TIMES, control_periods=0.05)
    with pytest.raises(ValueError, match="control_period must be a positive number"):
        OnlineAdaptationLoop(primitive, robot, VIA_TIMES, control_period=-1.0)
    with pytest.raises(AttributeError, match="fixed at construction"):
        by_keyword.control_period = 0.1


def _filter(confirm_ticks):
    t = torch.tensor([1.0, 2.0], dtype=torch.float64)
    return ViaPointFilter(t, LoopOptions(confirm_ticks=confirm_ticks), torch.device("cpu"))


def test_the_filter_rejects_a_jump_until_it_is_confirmed():
    vias = _filter(confirm_ticks=3)
    quaternion = torch.tensor([[0.0, 0.0, 0.0, 1.0]] * 2, dtype=torch.float64)
    start = torch.zeros(2, 3, dtype=torch.float64)
    events: list = []
    vias.observe(Observation(start, quaternion), events)
    assert events == [] and bool(vias.seen().all())
    moved = start.clone()
    moved[1, 0] = 0.5  # 0.5 m in one tick: over max_position_jump = 0.1 m
    kinds = []
    for _ in range(3):
        events = []
        vias.observe(Observation(moved, quaternion), events)
        kinds.append([(e.kind, e.via_index) for e in events])
    assert kinds == [[("jump_rejected", 1)], [("jump_rejected", 1)], [("jump_rejected", 1), ("jump_accepted", 1)]]
    # the positions are copied values: the same numbers, no arithmetic on them
    assert torch.equal(vias.position, moved)  # a copy: no arithmetic


def test_the_filter_reports_nan_and_missing_rows_and_keeps_the_last_value():
    vias = _filter(confirm_ticks=None)
    quaternion = torch.tensor([[0.0, 0.0, 0.0, 2.0], [math.nan] * 4], dtype=torch.float64)  # normalized on reading
    position = torch.tensor([[0.1, 0.0, 0.0], [math.nan] * 3], dtype=torch.float64)  # row 1: not seen
    events: list = []
    vias.observe(Observation(position, quaternion), events)
    assert [(e.kind, e.via_index, e.message) for e in events] == [("missing", 1, "never seen: left free")]
    assert vias.seen().tolist() == [True, False] and vias.quaternion[0].tolist() == [0.0, 0.0, 0.0, 1.0]
    partly = position.clone()
    partly[0, 1] = math.nan
    events = []
    vias.observe(Observation(partly, quaternion), events)
    assert [(e.kind, e.via_index) for e in events] == [("nan_observation", 0), ("missing", 0), ("missing", 1)]
    assert vias.position[0].tolist() == [0.1, 0.0, 0.0]


def test_an_obstacle_on_the_learned_motion_is_a_typed_block(primitive):
    scene = ObstacleScene(grid_points=50)
    on_path = primitive.predict(torch.tensor([1.5], dtype=torch.float64))[0][0]
    scene.set(tp.obstacles.Sphere(on_path, 0.05), clearance=0.01)
    horizon = torch.linspace(0.0, 3.0, 10, dtype=torch.float64)
    none = torch.zeros(0, dtype=torch.float64)
    outcome = scene.adapt(primitive, (none, none.reshape(0, 3), none.reshape(0, 4)), horizon, 0.0, 1 / 60, 3.0)
    assert isinstance(outcome, Blocked) and outcome.reason == "the learned motion collides and nothing anchors it"
