"""The online adaptation loop: via-points in, joint targets out, every control tick.

Modules, in the order a tick visits them: :mod:`.filter` (the via-point filter), :mod:`.inputs`
(the measured pose and joints), :mod:`.planners` (the pose and joint strategies, chosen from the
primitive), :mod:`.ik` (the one place the robot's IK is called), :mod:`.clearance` (the obstacles),
:mod:`.plan` (the plan state), :mod:`.results` (what the stages and the tick hand out), with
:mod:`.loop` (:class:`OnlineAdaptationLoop`) running them and :mod:`.options` its settings.
"""

from torchpwlfd.apps.online.interpolation import interpolate_joints
from torchpwlfd.apps.online.loop import OnlineAdaptationLoop
from torchpwlfd.apps.online.options import LoopOptions
from torchpwlfd.apps.online.plan import Plan, PlanState
from torchpwlfd.apps.online.planners import JointPlanner, Planner, PosePlanner
from torchpwlfd.apps.online.results import EVENT_KINDS, LoopEvent, TickReport, TickResult

__all__ = ["OnlineAdaptationLoop", "LoopOptions", "TickResult", "TickReport", "LoopEvent", "EVENT_KINDS",
           "interpolate_joints", "Planner", "PosePlanner", "JointPlanner", "Plan", "PlanState"]
