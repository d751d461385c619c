"""Rerun logging of a learning-from-demonstration session: data, model, adaptation, robot.

One :class:`Recording` wraps its own ``rerun.RecordingStream`` (never the global default stream)
and logs everything on a ``time`` timeline in seconds; online-loop ticks go on a ``step``
sequence timeline. Nothing is sent anywhere unless asked: data is buffered in memory until
:meth:`Recording.save` writes a ``.rrd`` file; a viewer is started only by ``spawn=True`` /
:meth:`Recording.spawn`, a server only by ``serve=True`` / :meth:`Recording.serve`.

Entity layout (``[/b]`` is the flat index of a batched set, in C order, absent for unbatched
input; ``{dim}`` is the output dimension's name, ``dim_0``, ``dim_1``, ... unless ``dim_names`` is
given)::

    world                              view coordinates (3-D: right-handed, z up)
    world/demos/k                      demonstration k: line strip (static)
    world/demos/k/marker               its sample at each time (one row per sample time)
    world/demos/k/axes                 orientation axes along it (pose demonstrations, static)
    world/{name}[/b]                   a trajectory (prior, adapted, samples, simulated...): strip
    world/{name}[/b]/marker            its position at each grid time
    world/{name}[/b]/frame             its orientation axes at each grid time (if quaternions)
    world/{name}[/b]/axes              orientation axes every few samples along it (static)
    world/{name}[/b]/clearance         the path in segments coloured by its clearance (log_clearance)
    world/obstacles/k                  obstacle k (its batch entries as instances): solid shapes
    world/obstacles/k/clearance        the points within the clearance of it: a wireframe shell
    world/via/{name}[/b]               via-points of a set (labelled with their times)
    world/via/{name}[/b]/axes          their orientation axes (if quaternions)
    world/via/{name}[/b]/direction     their prescribed direction of travel (if directions)
    plots/{dim}/mean                   learned mean, one row per grid time
    plots/{dim}/upper, plots/{dim}/lower   mean +/- n_std standard deviations (default 2)
    plots/{dim}/demos/k                demonstration k, dimension {dim}
    plots/{dim}/{name}[/b]             a trajectory's dimension {dim}
    plots/{dim}/via/{name}[/b]         via-point values of dimension {dim} at the via-point times
    robot/{name}[/b]/joint_j           joint j (1..7 for the iiwa) in radians, one row per time
    clearance/{name}[/b]               a path's smallest signed distance to any obstacle per time
    clearance/required                 the clearance asked for, on the same times
    <path>                             anything logged with :meth:`Recording.log_scalars`

Everything is drawn with 3-D archetypes in one 3-D view; 2-D data lies on the z = 0 plane and a
2-D recording's view looks at it from above with y up (a Rerun 2-D view would draw y down and
flip the shapes). Axes are three arrows, x red, y green, z blue: the columns of the rotation matrix
of the unit quaternion (**xyzw**).

Static versus ``step``: without ``step`` the spatial entities (strips, via-points) are *static*
(shown at every time) and the time series and markers are logged on ``time``; with ``step=k``
the strips and via-points are logged at tick ``k`` of the ``step`` timeline instead (and no time
series, which would pile up on ``time``), so scrubbing ``step`` replays the online loop. Keep an
entity either static or stepped: in Rerun a static row hides every temporal row of the same
component.

Needs ``rerun-sdk >= 0.23`` (``set_time``, ``Scalars``, ``TimeColumn``); tested with 0.41. Reading a
file back (:func:`read_rrd`) uses ``rerun.chunk.RrdReader`` (0.41).

The parts, one job each: :mod:`~torchpwlfd.viz.rerun.sink` (the stream and where it goes, the
lazy import of rerun), :mod:`~torchpwlfd.viz.rerun.world` (what has been logged, the view's
extent, the primitive loggers), the entity writers :mod:`~torchpwlfd.viz.rerun.trajectories`
(demonstrations, prediction, trajectories, samples), :mod:`~torchpwlfd.viz.rerun.vias`,
:mod:`~torchpwlfd.viz.rerun.robot` (joint targets, simulated path),
:mod:`~torchpwlfd.viz.rerun.obstacles` (obstacles, clearance), :mod:`~torchpwlfd.viz.rerun.scalars`,
then :mod:`~torchpwlfd.viz.rerun.blueprint`, :mod:`~torchpwlfd.viz.rerun.read` (``.rrd`` files
back) and :mod:`~torchpwlfd.viz.rerun.common` (colours, name checks, times, axes);
:class:`Recording` (:mod:`~torchpwlfd.viz.rerun.recording`) puts them together. None of them
imports rerun at import time.
"""

from __future__ import annotations

from torchpwlfd.viz.rerun.common import axes_vectors
from torchpwlfd.viz.rerun.read import EntityIndex, read_rrd
from torchpwlfd.viz.rerun.recording import Recording

__all__ = ["Recording", "EntityIndex", "read_rrd", "axes_vectors"]
