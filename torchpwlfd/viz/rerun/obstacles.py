"""Entity writer for obstacles and clearance: the shapes and their clearance shells
(``world/{name}/k``), a path coloured by its clearance and that distance as a series."""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
import torch

from torchpwlfd._validation import as_float_tensor
from torchpwlfd.viz._arrays import numpy_of
from torchpwlfd.viz.rerun.common import PALETTE, check_name, check_step, grid_times, set_color, set_suffixes
from torchpwlfd.viz.rerun.scalars import ScalarWriter
from torchpwlfd.viz.rerun.world import World

__all__ = ["ObstacleWriter", "clearance_colors"]


def clearance_colors(distance: np.ndarray, clearance: float) -> np.ndarray:
    """`(K, 3)` uint8: red below ``clearance``, orange at it to green at three times it."""
    red, orange, green = np.array([214, 39, 40]), np.array([255, 127, 14]), np.array([44, 160, 44])
    scale = clearance if clearance > 0 else max(float(np.abs(distance[np.isfinite(distance)]).max(initial=0.0)), 1e-12)
    mix = np.clip((distance - clearance) / (2 * scale), 0.0, 1.0)[:, None]
    colors = orange * (1 - mix) + green * mix
    return np.where((distance < clearance)[:, None], red, colors).round().astype(np.uint8)


class ObstacleWriter:
    """Logs obstacles and clearances into a :class:`~torchpwlfd.viz.rerun.world.World`."""

    def __init__(self, world: World, scalars: ScalarWriter):
        self.world = world
        self.scalars = scalars

    def log_obstacles(
        self,
        obstacles: Any,
        *,
        clearance: float | None = None,
        name: str = "obstacles",
        color: Sequence[int] | None = None,
        step: int | None = None,
    ) -> None:
        """Log obstacles in ``world``: spheres as ellipsoids, boxes, capsules (2-D ones flat on z = 0).

        Entities ``world/{name}/k`` (obstacle ``k``, its batch entries as instances of one
        primitive; solid) and, with ``clearance``, ``world/{name}/k/clearance``: the obstacle grown
        by the clearance as a wireframe shell (see :mod:`torchpwlfd.viz.obstacle_geometry`).

        Args:
            obstacles: a :mod:`torchpwlfd.obstacles` shape or a sequence of them, 2-D or 3-D.
            clearance: the distance the adaptation keeps (units of the obstacles), >= 0.
            name: group name.
            color: RGB(A) 0-255 (default grey).
            step: log at tick ``step`` of the ``step`` timeline (moving obstacles) instead of statically.

        Raises:
            TypeError: something other than obstacle shapes.
            ValueError: a negative clearance, 3-D obstacles in a 2-D recording, bad names.
        """
        from torchpwlfd.viz.obstacle_geometry import primitives

        world = self.world
        check_name(name)
        step = check_step(step)
        items = self._obstacle_items(obstacles)
        base = tuple(int(c) for c in color) if color is not None else (127, 127, 127)
        solid, shell = base[:3] + (base[3] if len(base) == 4 else 230,), base[:3] + (90,)
        for k, obstacle in enumerate(items):
            centre, radius = obstacle.bounding_sphere()
            reach = radius.unsqueeze(-1) + (clearance or 0.0)
            world.spatial(numpy_of(torch.cat([centre - reach, centre + reach]), "obstacles").reshape(-1, obstacle.dim),
                          name)
            entity = f"world/{name}/{k}"
            world.log_world(entity, self._primitive(*primitives(obstacle), solid, "solid"), step)
            if clearance is not None:
                world.log_world(entity + "/clearance",
                                self._primitive(*primitives(obstacle, float(clearance)), shell, "majorwireframe"),
                                step)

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
        """Log a path's clearance: the path coloured by its distance to the nearest obstacle, and
        that distance as a time series beside the clearance asked for.

        Segment colours: red where the signed distance is below ``clearance``, from orange at
        ``clearance`` to green at ``3 x clearance`` and beyond. Entities
        ``world/{name}[/b]/clearance`` and ``clearance/{name}[/b]``, ``clearance/required`` (with
        ``step``: the strip at that tick and the path's smallest distance as one value).

        Args:
            t: `(T,)` grid times, seconds.
            path: `(*B, T, P)` positions (the obstacles' units, `P` their dimension).
            obstacles: a :mod:`torchpwlfd.obstacles` shape or a sequence (batch dims broadcasting to `*B`).
            clearance: the clearance asked for, >= 0.
            name: the trajectory's name (as in :meth:`log_trajectory`).
            step: log at tick ``step`` of the ``step`` timeline instead.

        Returns:
            `(*B, T)` the smallest signed distance to any obstacle at each grid time (``inf``
            without obstacles).

        Raises:
            ValueError: shapes that do not agree, a negative clearance, bad times.
        """
        from torchpwlfd.obstacles import signed_distances

        world = self.world
        check_name(name)
        step = check_step(step)
        items = self._obstacle_items(obstacles)
        if not (np.isfinite(clearance) and clearance >= 0):
            raise ValueError(f"clearance must be a finite number >= 0, got {clearance!r}")
        x = as_float_tensor(path, "path", dtype=torch.float64, device="cpu")
        if x.dim() < 2 or (items and x.shape[-1] != items[0].dim):
            raise ValueError(f"path must have shape (*B, T, P) with P the obstacles' dimension, got {tuple(x.shape)}")
        times = grid_times(t, "t", x.shape[-2])
        distance = signed_distances([o.to(dtype=torch.float64, device="cpu") for o in items], x)[0].amin(-2)
        flat_x, flat_d = x.reshape(-1, *x.shape[-2:]).numpy(), distance.reshape(-1, x.shape[-2]).numpy()
        for b, suffix in enumerate(set_suffixes(tuple(x.shape[:-2]))):
            self._log_path_clearance(name, suffix, times, flat_x[b], flat_d[b], float(clearance),
                                     color=set_color(PALETTE[1], b, batched=x.dim() > 2), step=step)
        if step is None:
            world.series("clearance/required", times, np.full(times.shape, float(clearance)),
                         color=(214, 39, 40), label="required clearance", width=1.0)
        world.add_scalar_path("clearance")
        return distance

    def _log_path_clearance(self, name: str, suffix: str, times: np.ndarray, x: np.ndarray, distance: np.ndarray,
                            clearance: float, *, color, step: int | None) -> None:
        """One path `(T, P)`: its segments coloured by ``distance`` `(T,)`, and the distance as a series."""
        world, entity = self.world, f"{name}{suffix}"
        spatial = world.spatial(x, name)
        segment = np.minimum(distance[1:], distance[:-1])
        strips = np.stack([spatial[:-1], spatial[1:]], 1)
        world.log_world(f"world/{entity}/clearance", world.rr.LineStrips3D(
            strips, colors=clearance_colors(segment, clearance), radii=[world.radius(1.2)]), step)
        if step is None:
            world.series(f"clearance/{entity}", times, distance, color=color, label=f"{entity} clearance", width=1.5)
        else:
            self.scalars.log_scalars(f"clearance/{entity}", float(distance.min()), step=step)

    def _obstacle_items(self, obstacles: Any) -> list[Any]:
        """A checked list of obstacle shapes whose dimension suits this recording's world view."""
        from torchpwlfd.obstacles.shapes import Obstacle

        items = [obstacles] if isinstance(obstacles, Obstacle) else list(obstacles)
        for k, obstacle in enumerate(items):
            if not isinstance(obstacle, Obstacle):
                raise TypeError(f"obstacles[{k}] must be a tp.obstacles Sphere, Box or Capsule, got {type(obstacle).__name__}")
            if self.world.dim == 2 and obstacle.dim == 3:
                raise ValueError(f"obstacles[{k}] is 3-D but this recording's world view is 2-D")
        return items

    def _primitive(self, kind: str, arguments: dict[str, np.ndarray], color: tuple[int, ...], fill_mode: str):
        """The Rerun archetype of one obstacle primitive, every instance in ``color``."""
        rr = self.world.rr
        archetype = {"ellipsoids": rr.Ellipsoids3D, "boxes": rr.Boxes3D, "capsules": rr.Capsules3D}[kind]
        n = next(iter(arguments.values())).shape[0]
        return archetype(**arguments, colors=np.tile(np.array(color), (n, 1)), fill_mode=fill_mode)
