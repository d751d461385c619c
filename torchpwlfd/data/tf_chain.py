"""The pose of one frame in another from recorded tf transforms, chained through the tree.

tf publishes each link of a tree of frames as a transform ``parent -> child`` (translation in
metres, rotation as a unit quaternion xyzw): dynamic ones with their own stamps on ``/tf``, fixed
ones once on ``/tf_static``. The pose of ``child`` in ``parent`` is the composition along the
path between them, through their closest common ancestor::

    T_parent_child = (T_A_x1 ... T_xk_parent)^-1 (T_A_y1 ... T_ym_child)

with ``T_a T_b = (p_a + R_a p_b, q_a q_b)`` and ``T^-1 = (-R^T p, q^-1)``. Written here rather
than taken from ``tf2_ros`` because that needs a ROS installation; the interpolation between
stamps follows tf2's (linear in translation, slerp in rotation).
"""

from __future__ import annotations

from typing import Mapping

import numpy as np
import torch

from torchpwlfd.orientation import (
    compose_rotation_vector,
    quaternion_inverse,
    quaternion_multiply,
    quaternion_to_matrix,
    relative_rotation_vector,
)

__all__ = ["chain_edges", "chain_poses"]

Edge = tuple[str, str]  # (parent frame, child frame)


def _parents(dynamic: Mapping[Edge, object], static: Mapping[Edge, object]) -> dict[str, str]:
    """child frame -> parent frame; a frame with two parents is an error (tf forbids it)."""
    parent_of: dict[str, str] = {}
    for parent, child in [*dynamic, *static]:
        if parent_of.get(child, parent) != parent:
            raise ValueError(
                f"frame {child!r} has two parents in the tf data ({parent_of[child]!r} and {parent!r}); tf "
                "needs a tree"
            )
        parent_of[child] = parent
    return parent_of


def _up(frame: str, parent_of: Mapping[str, str]) -> list[str]:
    """``[frame, its parent, ..., the root]``."""
    path = [frame]
    while path[-1] in parent_of:
        path.append(parent_of[path[-1]])
        if len(path) > len(parent_of) + 1:
            raise ValueError(f"the tf data holds a cycle through frame {frame!r}")
    return path


def _chain(parent: str, child: str, parent_of: Mapping[str, str]) -> tuple[list[Edge], list[Edge]]:
    """The edges from the common ancestor down to ``parent`` and down to ``child`` (top first)."""
    frames = sorted(set(parent_of) | set(parent_of.values()))
    for name, frame in (("parent", parent), ("child", child)):
        if frame not in frames:
            raise ValueError(f"{name} frame {frame!r} is not in the tf data; its frames are: {', '.join(frames)}")
    up_parent, up_child = _up(parent, parent_of), _up(child, parent_of)
    common = next((frame for frame in up_child if frame in set(up_parent)), None)
    if common is None:
        raise ValueError(
            f"frames {parent!r} and {child!r} are not connected in the tf data (their roots are "
            f"{up_parent[-1]!r} and {up_child[-1]!r}); is a static transform missing?"
        )

    def down(path: list[str]) -> list[Edge]:
        top = path.index(common)
        return [(path[i + 1], path[i]) for i in reversed(range(top))]

    return down(up_parent), down(up_child)


def _interpolate(stamps: np.ndarray, values: torch.Tensor, t: np.ndarray) -> torch.Tensor:
    """`(len(t), 7)` transforms at ``t`` (inside ``stamps``' span): lerp of the translation,
    slerp of the rotation, the recorded value itself at a recorded stamp."""
    if stamps.size == 1:
        return values.expand(t.size, 7)
    index = np.clip(np.searchsorted(stamps, t, side="right") - 1, 0, stamps.size - 2)
    # integer nanosecond differences are exact; one rounding in the division
    weight = (t - stamps[index]).astype(np.float64) / (stamps[index + 1] - stamps[index]).astype(np.float64)
    lower, upper = values[torch.from_numpy(index)], values[torch.from_numpy(index + 1)]
    w = torch.from_numpy(weight).to(values).unsqueeze(-1)
    position = lower[:, :3] + w * (upper[:, :3] - lower[:, :3])
    rotation = compose_rotation_vector(lower[:, 3:], w * relative_rotation_vector(lower[:, 3:], upper[:, 3:]))
    rotation = torch.where(w == 0, lower[:, 3:], torch.where(w == 1, upper[:, 3:], rotation))
    return torch.cat([position, rotation], dim=-1)


def _compose(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    rotated = (quaternion_to_matrix(a[:, 3:]) @ b[:, :3].unsqueeze(-1)).squeeze(-1)
    return torch.cat([a[:, :3] + rotated, quaternion_multiply(a[:, 3:], b[:, 3:])], dim=-1)


def _invert(a: torch.Tensor) -> torch.Tensor:
    inverse = quaternion_inverse(a[:, 3:])
    position = -(quaternion_to_matrix(inverse) @ a[:, :3].unsqueeze(-1)).squeeze(-1)
    return torch.cat([position, inverse], dim=-1)


def chain_edges(dynamic: Mapping[Edge, object], static: Mapping[Edge, object], parent: str, child: str) -> list[Edge]:
    """The edges of the tf tree between ``parent`` and ``child`` (dynamic and static).

    Raises:
        ValueError: as :func:`chain_poses` for unknown, unconnected or twice-parented frames.
    """
    static = {edge: value for edge, value in static.items() if edge not in dynamic}
    to_parent, to_child = _chain(parent, child, _parents(dynamic, static))
    return [*to_parent, *to_child]


def chain_poses(
    dynamic: Mapping[Edge, tuple[np.ndarray, np.ndarray]],
    static: Mapping[Edge, np.ndarray],
    parent: str,
    child: str,
) -> tuple[np.ndarray, np.ndarray, int]:
    """The pose of ``child`` in ``parent`` over time.

    Args:
        dynamic: ``(parent, child) -> (stamps (K,) int64 ns strictly increasing, values (K, 7))``
            with values ``x, y, z, qx, qy, qz, qw``.
        static: ``(parent, child) -> values (7,)``. An edge in both counts as dynamic.
        parent: the frame the poses are expressed in.
        child: the frame whose pose is wanted.

    Returns:
        ``stamps (N,)`` int64 ns (those of the dynamic edge nearest ``child`` that every other
        dynamic edge of the chain covers), ``values (N, 7)`` float64 and the number of stamps
        dropped because another dynamic edge had not started or had already stopped there.

    Raises:
        ValueError: a frame not in the data, frames not connected, a frame with two parents, a
            chain of static transforms only (nothing moves).
    """
    static = {edge: value for edge, value in static.items() if edge not in dynamic}
    to_parent, to_child = _chain(parent, child, _parents(dynamic, static))
    moving = [edge for edge in [*reversed(to_child), *to_parent] if edge in dynamic]
    if not moving:
        raise ValueError(
            f"every transform between {parent!r} and {child!r} is static: there is no motion to read "
            "(is the dynamic topic the right one?)"
        )
    clock = dynamic[moving[0]][0]
    keep = np.ones(clock.size, dtype=bool)
    for edge in moving[1:]:
        stamps = dynamic[edge][0]
        keep &= (clock >= stamps[0]) & (clock <= stamps[-1])
    t = clock[keep]

    def transform(edge: Edge) -> torch.Tensor:
        if edge in static:
            return torch.from_numpy(np.asarray(static[edge], dtype=np.float64).reshape(1, 7)).expand(t.size, 7)
        stamps, values = dynamic[edge]
        return _interpolate(stamps, torch.from_numpy(np.asarray(values, dtype=np.float64)), t)

    def along(edges: list[Edge]) -> torch.Tensor:
        if not edges:  # the frame is the common ancestor itself
            return torch.from_numpy(np.array([[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]])).expand(t.size, 7)
        total = transform(edges[0])
        for edge in edges[1:]:
            total = _compose(total, transform(edge))
        return total

    pose = _compose(_invert(along(to_parent)), along(to_child)) if to_parent else along(to_child)
    return t, pose.numpy(), int((~keep).sum())
