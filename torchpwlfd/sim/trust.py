"""When a PyBullet replay can be trusted, and the kinematic replay for when its dynamics cannot.

**Why missing geometry spoils the dynamics.** PyBullet's ``loadURDF`` (without
``URDF_USE_INERTIA_FROM_FILE``, as :func:`~torchpwlfd.sim.check_in_pybullet` loads) computes each
link's inertia tensor from the link's collision shapes, with the URDF's mass; a link left without
collision shapes (its meshes were not found and dropped, or the URDF gives none) keeps its mass
but gets a stand-in inertia, that of a cube 2 mm across (``m / 6 (2 mm)^2`` about every axis),
whatever the URDF's ``<inertia>`` says: nearly a point mass. Read back with ``getDynamicsInfo`` on
pybullet_data's iiwa, link 1 (4 kg) has the principal moments (0.045, 0.041, 0.025) kg m^2 with
its meshes and 2.7e-6 kg m^2 each without them. The motors then drive another robot than the
URDF describes, and the links without geometry cannot collide with anything: the replay's
tracking error and its collision list are not the robot's. A link without ``<inertial>`` gets
PyBullet's default of 1 kg (and, without shapes, the same stand-in inertia): a bare tool frame
needs an explicit zero mass not to hang a point mass on the flange.

**What the report says.** :func:`assess` lists, among the links the arm's joints move, those with
mass but no collision geometry (their collisions go undetected) and those whose inertia PyBullet
holds degenerate (a principal moment below ``m (1 mm)^2``: a body under a millimetre across, which
no link of an arm is, and the stand-in above is); massless frames (tool frames, flanges) are
not bodies and are left out. Either makes the report ``trustworthy = False``, with one sentence per
problem in ``warnings``.

**Kinematic replay.** With ``mode="kinematic"`` every physics step sets the joints to their
interpolated targets (``resetJointState``) instead of stepping the dynamics, then runs the same
geometric queries: the tool follows the targets to PyBullet's forward-kinematics rounding, joint
limits are checked on exactly the commanded values, and collisions and obstacle distances are
those of the commanded motion. It is what ``mode="auto"`` (the default) chooses where the
dynamics cannot be trusted (a degenerate inertia); the report's ``mode`` says which ran.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

__all__ = ["ReplayTrust", "MODES", "DEGENERATE_RADIUS", "assess", "choose_mode", "kinematic_steps"]

#: The replay modes of :func:`~torchpwlfd.sim.check_in_pybullet`.
MODES = ("auto", "dynamic", "kinematic")

#: m: a link whose smallest principal moment is below ``mass * DEGENERATE_RADIUS**2`` has the
#: inertia of a body smaller than this (PyBullet's stand-in for a shape-less link: 2 mm / sqrt(6)).
DEGENERATE_RADIUS = 1e-3


@dataclass(frozen=True)
class ReplayTrust:
    """What the PyBullet model of the arm lacks (see the module docstring).

    Attributes:
        links_without_collision: links moved by the arm, with mass, that have no collision shape.
        links_with_degenerate_inertia: links moved by the arm whose PyBullet inertia has a principal
            moment below ``mass * DEGENERATE_RADIUS**2``.
    """

    links_without_collision: tuple[str, ...]
    links_with_degenerate_inertia: tuple[str, ...]

    @property
    def dynamics_trustworthy(self) -> bool:
        return not self.links_with_degenerate_inertia

    @property
    def trustworthy(self) -> bool:
        return not (self.links_without_collision or self.links_with_degenerate_inertia)

    def warnings(self, mode: str) -> tuple[str, ...]:
        """One sentence per problem, for the replay that ran in ``mode``."""
        out = []
        if self.links_without_collision:
            out.append(
                f"{len(self.links_without_collision)} link(s) moved by the arm have mass but no collision geometry "
                f"(meshes not found, or none in the URDF): their collisions cannot be detected: "
                f"{', '.join(self.links_without_collision)}"
            )
        if self.links_with_degenerate_inertia:
            consequence = ("replayed kinematically (joints set to the targets at every step)" if mode == "kinematic"
                           else "the dynamic replay's tracking error is not the robot's (mode='kinematic' avoids it)")
            out.append(
                f"{len(self.links_with_degenerate_inertia)} link(s) have a degenerate inertia in PyBullet (that of a "
                f"body under 1 mm across: PyBullet computes inertia from collision shapes, and these have none): "
                f"{consequence}: {', '.join(self.links_with_degenerate_inertia)}"
            )
        return tuple(out)


def _moving_links(world: Any) -> list[int]:
    """PyBullet link indices whose path to the root passes one of the arm's joints."""
    chain = set(world.joints)
    moving = []
    for link in world.link_names:
        node = link
        while node >= 0 and node not in chain:
            node = world.parents[node]
        if node >= 0:
            moving.append(link)
    return sorted(moving)


def assess(world: Any) -> ReplayTrust:
    """Read, from the loaded PyBullet body of ``world`` (a ``_World``), which moving links lack
    collision geometry and which have a degenerate inertia."""
    p, body, client = world.p, world.body, world.client
    without, degenerate = [], []
    for link in _moving_links(world):
        info = p.getDynamicsInfo(body, link, physicsClientId=client)
        mass, inertia = float(info[0]), np.asarray(info[2], dtype=float)
        if mass <= 0:
            continue  # a frame, not a body
        if not world.has_collision[link]:
            without.append(world.link_names[link])
        if float(inertia.min()) < mass * DEGENERATE_RADIUS ** 2:
            degenerate.append(world.link_names[link])
    return ReplayTrust(tuple(without), tuple(degenerate))


def choose_mode(mode: str, trust: ReplayTrust) -> str:
    """The replay that runs for the requested ``mode``: ``"auto"`` is ``"kinematic"`` where the
    dynamics cannot be trusted, else ``"dynamic"``.

    Raises:
        ValueError: ``mode`` is not one of :data:`MODES`.
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if mode == "auto":
        return "dynamic" if trust.dynamics_trustworthy else "kinematic"
    return mode


def kinematic_steps(world: Any, targets: np.ndarray, step_times: np.ndarray, record: Callable[[float], None]) -> None:
    """Physics steps 1.. of a kinematic replay: the joints set to ``targets (steps, J)`` (zero
    velocity, the other joints as at the start), then ``record`` at ``step_times (steps,)``."""
    for k in range(1, len(step_times)):
        world.reset(targets[k])
        record(float(step_times[k]))
