"""The :class:`Recording` façade: one sink, one shared :class:`~torchpwlfd.viz.rerun.world.World`
and the entity writers that log into it, behind the methods a session calls."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Sequence

import torch

from torchpwlfd.viz.rerun.blueprint import build_blueprint
from torchpwlfd.viz.rerun.obstacles import ObstacleWriter
from torchpwlfd.viz.rerun.robot import RobotWriter
from torchpwlfd.viz.rerun.scalars import ScalarWriter
from torchpwlfd.viz.rerun.sink import Sink, load_rerun
from torchpwlfd.viz.rerun.trajectories import TrajectoryWriter
from torchpwlfd.viz.rerun.vias import ViaPointWriter
from torchpwlfd.viz.rerun.world import World, check_options

__all__ = ["Recording"]


def _documented_by(writer: Callable) -> Callable[[Callable], Callable]:
    """Give a delegating method the docstring of the writer method that does the work (one text)."""
    def document(method: Callable) -> Callable:
        method.__doc__ = writer.__doc__
        return method
    return document


class Recording:
    """A Rerun recording of a torchpwlfd session, with a ready-made layout and blueprint.

    Example::

        rec = tp.viz.rerun.Recording("torchpwlfd-demo")
        rec.log_demonstrations(demos)
        rec.log_prediction(t, mean, var)
        rec.log_via_points(t_v, position, quaternion, name="new")
        rec.log_trajectory("adapted", t, pos, quat)
        rec.log_joint_targets(t, ik.q)
        rec.log_simulated(t, sim_pos)
        rec.save("demo.rrd")

    Args:
        application_id: Rerun application id (the viewer groups recordings and blueprints by it).
        path: write to this ``.rrd`` file from the start (needed to save *and* watch live with
            ``spawn``/``serve``); otherwise data is buffered until :meth:`save`.
        dim: spatial dimension of the ``world`` view, 2 or 3; ``None`` takes it from the first
            spatial data logged (2 for `D = 2`, else 3). Positions with more coordinates are cut
            to the first ``dim``; 2-D positions lie on the z = 0 plane. A 2-D view looks from +z.
        dim_names: names of the output dimensions for the ``plots/{dim}`` entities (default
            ``dim_0``, ``dim_1``, ...).
        axis_length: length of drawn orientation axes (units of the positions); default 8 % of the
            largest extent of the spatial data logged so far.
        recording_id: Rerun recording id; default a fresh random one per :class:`Recording`.
        spawn: start a Rerun viewer and stream to it (explicit opt-in; needs a display).
        serve: serve the data over gRPC for a viewer to connect to (explicit opt-in).

    Raises:
        ImportError: rerun-sdk is missing or older than 0.23.
        ValueError: ``dim`` not 2 or 3, bad ``dim_names`` or ``axis_length``.
    """

    def __init__(
        self,
        application_id: str = "torchpwlfd",
        *,
        path: str | Path | None = None,
        dim: int | None = None,
        dim_names: Sequence[str] | None = None,
        axis_length: float | None = None,
        recording_id: str | None = None,
        spawn: bool = False,
        serve: bool = False,
    ):
        rr = load_rerun()
        dim_names = check_options(dim, dim_names, axis_length)
        self.application_id = str(application_id)
        self._sink = Sink(self.application_id, recording_id, self.blueprint)
        self.stream = self._sink.stream
        self._world = World(rr, self.stream, dim=dim, dim_names=dim_names, axis_length=axis_length)
        self._trajectories = TrajectoryWriter(self._world)
        self._vias = ViaPointWriter(self._world)
        self._robot = RobotWriter(self._world, self._trajectories)
        self._scalars = ScalarWriter(self._world)
        self._obstacles = ObstacleWriter(self._world, self._scalars)
        self._sink.open(path, spawn=spawn, serve=serve)

    # ------------------------------------------------------------------ public properties
    @property
    def dim(self) -> int | None:
        """Spatial dimension of the ``world`` view (2 or 3), ``None`` until known."""
        return self._world.dim

    @property
    def entity_paths(self) -> list[str]:
        """Sorted paths of every entity logged so far (no leading ``/``)."""
        return sorted(self._world.entities)

    @property
    def server_uri(self) -> str | None:
        """The gRPC URI this recording is served at (:meth:`serve`), ``None`` when not served."""
        return self._sink.server_uri

    # ------------------------------------------------------------------ logging
    @_documented_by(TrajectoryWriter.log_demonstrations)
    def log_demonstrations(self, demonstrations: Any, *, name: str = "demos", axes_every: int | None = None) -> None:
        self._trajectories.log_demonstrations(demonstrations, name=name, axes_every=axes_every)

    @_documented_by(TrajectoryWriter.log_prediction)
    def log_prediction(
        self,
        t: Any,
        mean: Any,
        var: Any = None,
        *,
        name: str | None = None,
        n_std: float = 2.0,
        color: Sequence[int] | None = None,
    ) -> None:
        self._trajectories.log_prediction(t, mean, var, name=name, n_std=n_std, color=color)

    @_documented_by(ViaPointWriter.log_via_points)
    def log_via_points(
        self,
        t: Any,
        position: Any = None,
        quaternion: Any = None,
        *,
        direction: Any = None,
        name: str = "new",
        step: int | None = None,
        color: Sequence[int] | None = None,
    ) -> None:
        self._vias.log_via_points(t, position, quaternion, direction=direction, name=name, step=step, color=color)

    @_documented_by(TrajectoryWriter.log_trajectory)
    def log_trajectory(
        self,
        name: str,
        t: Any,
        position: Any,
        quaternion: Any = None,
        *,
        step: int | None = None,
        axes_every: int | None = None,
        color: Sequence[int] | None = None,
        time_series: bool = True,
        marker: bool = True,
    ) -> None:
        self._trajectories.log_trajectory(name, t, position, quaternion, step=step, axes_every=axes_every,
                                          color=color, time_series=time_series, marker=marker)

    @_documented_by(TrajectoryWriter.log_samples)
    def log_samples(self, t: Any, paths: Any, *, name: str = "samples", step: int | None = None) -> None:
        self._trajectories.log_samples(t, paths, name=name, step=step)

    @_documented_by(RobotWriter.log_joint_targets)
    def log_joint_targets(self, t: Any, q: Any, *, name: str = "joint_targets") -> None:
        self._robot.log_joint_targets(t, q, name=name)

    @_documented_by(RobotWriter.log_simulated)
    def log_simulated(self, t: Any, position: Any, quaternion: Any = None, *, name: str = "simulated") -> None:
        self._robot.log_simulated(t, position, quaternion, name=name)

    @_documented_by(ObstacleWriter.log_obstacles)
    def log_obstacles(
        self,
        obstacles: Any,
        *,
        clearance: float | None = None,
        name: str = "obstacles",
        color: Sequence[int] | None = None,
        step: int | None = None,
    ) -> None:
        self._obstacles.log_obstacles(obstacles, clearance=clearance, name=name, color=color, step=step)

    @_documented_by(ObstacleWriter.log_clearance)
    def log_clearance(
        self,
        t: Any,
        path: Any,
        obstacles: Any,
        clearance: float,
        *,
        name: str = "adapted",
        step: int | None = None,
    ) -> torch.Tensor:
        return self._obstacles.log_clearance(t, path, obstacles, clearance, name=name, step=step)

    @_documented_by(ScalarWriter.log_scalars)
    def log_scalars(
        self,
        path: str,
        values: Any,
        *,
        t: Any = None,
        step: int | None = None,
        names: Sequence[str] | None = None,
    ) -> None:
        self._scalars.log_scalars(path, values, t=t, step=step, names=names)

    # ------------------------------------------------------------------ output
    def blueprint(self):
        """The default layout: the ``world`` view beside a grid of per-dimension plots, with joint
        and other series below them. Built from what has been logged so far.

        Returns:
            A ``rerun.blueprint.Blueprint``.
        """
        load_rerun()
        return build_blueprint(self._world)

    def save(self, path: str | Path | None = None) -> Path:
        """Write everything logged so far, and the blueprint, to a ``.rrd`` file.

        Data logged afterwards keeps streaming into the same file (complete once the recording
        is closed or garbage-collected; readable before). Open it with ``rerun path.rrd``.

        Args:
            path: the file; may be omitted (or repeated) when ``path`` was given at construction.

        Returns:
            The path written.

        Raises:
            ValueError: no path at all, or a second, different path (a Rerun stream writes to one
                file; create the :class:`Recording` with ``path=`` to save while watching live).
        """
        return self._sink.save(path)

    def spawn(self) -> None:
        """Start a Rerun viewer and stream this recording (buffered data included) to it."""
        self._sink.spawn()

    def serve(self) -> str:
        """Serve this recording over gRPC (buffered data included); returns the URI to connect to."""
        return self._sink.serve()

    def flush(self) -> None:
        """Block until everything logged has reached the file / viewer."""
        self._sink.flush()

    def close(self) -> None:
        """Flush and close the file / connections (writes the ``.rrd`` footer)."""
        self._sink.close()

    def __enter__(self) -> "Recording":
        return self

    def __exit__(self, *exc_info: Any) -> None:
        self.close()

    def __repr__(self) -> str:
        path = self._sink.path
        return (f"Recording({self.application_id!r}, dim={self._world.dim}, entities={len(self._world.entities)}, "
                f"path={str(path) if path is not None else None!r})")
