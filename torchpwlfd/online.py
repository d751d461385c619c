"""The real-time loop (:class:`OnlineAdaptationLoop`): its home is :mod:`torchpwlfd.apps.online`;
this module keeps the old import path."""

from torchpwlfd.apps.online import (
    EVENT_KINDS,
    LoopEvent,
    LoopOptions,
    OnlineAdaptationLoop,
    TickReport,
    TickResult,
    interpolate_joints,
)

__all__ = ["OnlineAdaptationLoop", "TickResult", "TickReport", "LoopEvent", "interpolate_joints", "EVENT_KINDS",
           "LoopOptions"]
