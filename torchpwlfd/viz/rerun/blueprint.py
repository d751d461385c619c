"""The default layout of a :class:`~torchpwlfd.viz.rerun.Recording`: the ``world`` view beside a
grid of per-dimension plots, with joint and other series below them."""

from __future__ import annotations

from typing import Any

from torchpwlfd.viz.rerun.world import World

__all__ = ["build_blueprint"]


def build_blueprint(world: World):
    """The blueprint of what ``world`` has logged so far (a ``rerun.blueprint.Blueprint``)."""
    import rerun.blueprint as rrb

    left = rrb.Spatial3DView(origin="world", name="world", **_eye_controls(rrb, world))
    plots = [rrb.TimeSeriesView(origin=f"plots/{n}", name=n) for n in world.plot_dims]
    others = [rrb.TimeSeriesView(origin=g, name=g.split("/", 1)[1]) for g in world.robot_groups]
    others += [rrb.TimeSeriesView(origin=p, name=p) for p in world.scalar_paths]
    right_parts = []
    if plots:
        right_parts.append(rrb.Grid(*plots, name="dimensions"))
    if others:
        right_parts.append(rrb.Horizontal(*others) if len(others) > 1 else others[0])
    if right_parts:
        right = rrb.Vertical(*right_parts, row_shares=[2, 1][: len(right_parts)]) if len(right_parts) > 1 else right_parts[0]
        layout = rrb.Horizontal(left, right, column_shares=[3, 2])
    else:
        layout = left
    try:
        time_panel = rrb.TimePanel(state="expanded", timeline="time")
    except TypeError:  # rerun < 0.24 has no timeline argument
        time_panel = rrb.TimePanel(state="expanded")
    return rrb.Blueprint(
        layout,
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        time_panel,
    )


def _eye_controls(rrb, world: World) -> dict[str, Any]:
    """A 2-D recording is looked at from above (+z), x to the right and y up, as on paper."""
    if world.dim != 2 or world.low is None or not hasattr(rrb, "EyeControls3D"):
        return {}
    center = (world.low + world.high) / 2
    height = 1.6 * max(world.extent(), 1e-6)
    return {"eye_controls": rrb.EyeControls3D(
        position=(float(center[0]), float(center[1]), height),
        look_target=(float(center[0]), float(center[1]), 0.0),
        eye_up=(0.0, 1.0, 0.0),
    )}
