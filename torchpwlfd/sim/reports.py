"""The results of :func:`torchpwlfd.sim.check_in_pybullet`: one set's :class:`SimulationReport`, a batch's
:class:`BatchSimulationReport`, and the events they list."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch



@dataclass(frozen=True)
class Collision:
    """A pair of bodies in contact (or penetrating) during the replay, aggregated over time.

    Attributes:
        kind: ``"self"`` (two links of the robot) or ``"obstacle"``.
        link: the robot link's name.
        other: ``"robot"`` for a self-collision, else the obstacle's name (``"box0"``, a URDF file name).
        other_link: the other link's name (``"base"`` for an obstacle's base).
        first_time: s, first physics step in contact.
        last_time: s, last physics step in contact.
        n_steps: physics steps in contact.
        min_distance: m, the smallest signed distance seen (negative: penetration depth).
    """

    kind: str
    link: str
    other: str
    other_link: str
    first_time: float
    last_time: float
    n_steps: int
    min_distance: float


@dataclass(frozen=True)
class ObstacleDistance:
    """The closest approach between the robot and one obstacle over the replay.

    From PyBullet's ``getClosestPoints`` at every physics step (signed: negative is penetration
    depth); distances beyond the query distance are not resolved and count as ``inf``.

    Attributes:
        obstacle: the obstacle's name (``"sphere0"``, ``"box1"``, ``"capsule2"``: kind and index in
            ``obstacles``; a URDF file name).
        min_distance: m, the smallest distance between any robot link and the obstacle.
        link: the link where it was reached (``""`` if never within the query distance).
        time: s, the physics step where it was reached (NaN if never).
        tool_link_min_distance: m, the same for the tool's link (the arm's end link) alone
            (``inf`` when that link has no collision geometry, e.g. a bare tool frame).
        other_links_min_distance: m, the same over every other link of the robot.
        link_min_distance: link name -> m, each link's smallest distance (links never within the
            query distance are left out).
    """

    obstacle: str
    min_distance: float
    link: str
    time: float
    tool_link_min_distance: float
    other_links_min_distance: float
    link_min_distance: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class JointLimitViolation:
    """A joint outside its URDF limits, aggregated over the trajectory.

    Attributes:
        source: ``"target"`` (the given joint targets) or ``"simulated"`` (the replayed joints).
        joint: joint index 0..6.
        joint_name: URDF joint name.
        first_time: s, first sample (target) or physics step (simulated) outside the limits.
        n_samples: how many samples / physics steps were outside.
        worst_value: rad, the value furthest outside.
        limit: rad, the limit it crossed.
        excess: rad, ``|worst_value - limit|``.
    """

    source: str
    joint: int
    joint_name: str
    first_time: float
    n_samples: int
    worst_value: float
    limit: float
    excess: float


@dataclass(frozen=True, eq=False)
class SimulationReport:
    """What the PyBullet replay of one joint trajectory showed.

    Attributes:
        times: `(T,)` s, the trajectory's sample times.
        target_q: `(T, J)` the joint targets as given (rad).
        simulated_q: `(T, J)` simulated joint positions at the sample times (rad).
        simulated_position: `(T, 3)` simulated tool position (m, world frame).
        simulated_quaternion: `(T, 4)` simulated tool orientation (unit xyzw).
        commanded_position: `(T, 3)` the poses the tracking error is measured against (the given
            ``position``, else forward kinematics of the targets).
        commanded_quaternion: `(T, 4)` unit xyzw.
        position_error: `(T,)` m, ``|simulated - commanded|``.
        orientation_error: `(T,)` rad, geodesic angle between simulated and commanded orientation.
        joint_limit_violations: one entry per (source, joint) outside its limits.
        collisions: one entry per colliding pair.
        via_points_reached: `(M,)` bool, each via-point reached within ``tolerance``.
        via_point_position_error: `(M,)` m at the via-point times (NaN where the position is free).
        via_point_orientation_error: `(M,)` rad (NaN where the orientation is free).
        tolerance: (m, rad) for via-points and for :attr:`ok`'s tracking check.
        links_without_collision: links moved by the arm's joints that have no collision geometry in
            PyBullet (e.g. their meshes were not found): their collisions cannot be detected.
        obstacle_distances: one :class:`ObstacleDistance` per obstacle, in the order given.
        min_obstacle_distance: `(T,)` m, the smallest robot-obstacle distance at the physics step
            nearest each sample time (``inf`` without obstacles or beyond the query distance).
        mode: the replay that ran: ``"dynamic"`` (motors and physics) or ``"kinematic"`` (joints
            set to the targets at every step), see :mod:`torchpwlfd.sim.trust`.
        trustworthy: False where PyBullet's model of the arm lacks something the replay relies on
            (links with mass but no collision geometry, degenerate inertias); ``warnings`` says what.
        warnings: one sentence per problem (empty when ``trustworthy``).
        links_with_degenerate_inertia: links moved by the arm whose PyBullet inertia is that of a
            body under 1 mm across (no collision shapes to compute it from).
    """

    times: torch.Tensor
    target_q: torch.Tensor
    simulated_q: torch.Tensor
    simulated_position: torch.Tensor
    simulated_quaternion: torch.Tensor
    commanded_position: torch.Tensor
    commanded_quaternion: torch.Tensor
    position_error: torch.Tensor
    orientation_error: torch.Tensor
    joint_limit_violations: list[JointLimitViolation]
    collisions: list[Collision]
    via_points_reached: torch.Tensor
    via_point_position_error: torch.Tensor
    via_point_orientation_error: torch.Tensor
    tolerance: tuple[float, float]
    links_without_collision: tuple[str, ...] = ()
    obstacle_distances: list[ObstacleDistance] = field(default_factory=list)
    min_obstacle_distance: torch.Tensor | None = None
    mode: str = "dynamic"
    trustworthy: bool = True
    warnings: tuple[str, ...] = ()
    links_with_degenerate_inertia: tuple[str, ...] = ()

    @property
    def max_position_error_m(self) -> float:
        return float(self.position_error.max())

    @property
    def min_obstacle_distance_m(self) -> float:
        """m, the closest the robot came to any obstacle over the replay (``inf`` without obstacles)."""
        return min((d.min_distance for d in self.obstacle_distances), default=math.inf)

    @property
    def max_orientation_error_rad(self) -> float:
        return float(self.orientation_error.max())

    @property
    def rms_position_error_m(self) -> float:
        return float(self.position_error.square().mean().sqrt())

    @property
    def rms_orientation_error_rad(self) -> float:
        return float(self.orientation_error.square().mean().sqrt())

    @property
    def self_collisions(self) -> list[Collision]:
        return [c for c in self.collisions if c.kind == "self"]

    @property
    def obstacle_collisions(self) -> list[Collision]:
        return [c for c in self.collisions if c.kind == "obstacle"]

    @property
    def ok(self) -> bool:
        """Tracking within ``tolerance``, no joint-limit violation, no collision, every via-point reached."""
        return (
            self.max_position_error_m <= self.tolerance[0]
            and self.max_orientation_error_rad <= self.tolerance[1]
            and not self.joint_limit_violations
            and not self.collisions
            and bool(self.via_points_reached.all())
        )

    def __repr__(self) -> str:
        return (
            f"SimulationReport(T={self.times.numel()}, ok={self.ok}, "
            f"max_position_error={self.max_position_error_m:.3g} m, "
            f"max_orientation_error={self.max_orientation_error_rad:.3g} rad, "
            f"joint_limit_violations={len(self.joint_limit_violations)}, collisions={len(self.collisions)}, "
            f"via_points_reached={int(self.via_points_reached.sum())}/{self.via_points_reached.numel()}, "
            f"mode={self.mode!r}{_trust_summary(self.trustworthy, self.warnings)})"
        )


def _trust_summary(trustworthy: bool, warnings: tuple[str, ...]) -> str:
    return ", trustworthy=True" if trustworthy else f", trustworthy=False: {' '.join(w + '.' for w in warnings)}"


@dataclass(frozen=True, eq=False)
class BatchSimulationReport:
    """Reports of a batch `*B` of trajectories (each replayed on its own).

    Attributes:
        reports: the per-trajectory :class:`SimulationReport`, flattened in row-major order of `*B`.
        batch_shape: `*B`.

    The aggregate properties take the worst case over the batch; the stacked tensors have `*B` in front.
    """

    reports: list[SimulationReport]
    batch_shape: tuple[int, ...]

    def __len__(self) -> int:
        return len(self.reports)

    def __getitem__(self, index: int) -> SimulationReport:
        return self.reports[index]

    def __iter__(self):
        return iter(self.reports)

    def _stack(self, name: str) -> torch.Tensor:
        values = torch.stack([getattr(r, name) for r in self.reports])
        return values.reshape(*self.batch_shape, *values.shape[1:])

    @property
    def max_position_error_m(self) -> float:
        return max(r.max_position_error_m for r in self.reports)

    @property
    def max_orientation_error_rad(self) -> float:
        return max(r.max_orientation_error_rad for r in self.reports)

    @property
    def rms_position_error_m(self) -> torch.Tensor:
        """`(*B,)` per trajectory."""
        return torch.tensor([r.rms_position_error_m for r in self.reports], dtype=torch.float64, device="cpu").reshape(
            self.batch_shape
        )

    @property
    def rms_orientation_error_rad(self) -> torch.Tensor:
        """`(*B,)` per trajectory."""
        return torch.tensor([r.rms_orientation_error_rad for r in self.reports], dtype=torch.float64, device="cpu").reshape(
            self.batch_shape
        )

    @property
    def joint_limit_violations(self) -> list[tuple[int, JointLimitViolation]]:
        """(flat batch index, violation) pairs."""
        return [(i, v) for i, r in enumerate(self.reports) for v in r.joint_limit_violations]

    @property
    def collisions(self) -> list[tuple[int, Collision]]:
        """(flat batch index, collision) pairs."""
        return [(i, c) for i, r in enumerate(self.reports) for c in r.collisions]

    @property
    def via_points_reached(self) -> torch.Tensor:
        """`(*B, M)` bool."""
        return self._stack("via_points_reached")

    @property
    def simulated_position(self) -> torch.Tensor:
        """`(*B, T, 3)`."""
        return self._stack("simulated_position")

    @property
    def simulated_quaternion(self) -> torch.Tensor:
        """`(*B, T, 4)`."""
        return self._stack("simulated_quaternion")

    @property
    def simulated_q(self) -> torch.Tensor:
        """`(*B, T, J)`."""
        return self._stack("simulated_q")

    @property
    def obstacle_distances(self) -> list[tuple[int, ObstacleDistance]]:
        """(flat batch index, closest approach to one obstacle) pairs."""
        return [(i, d) for i, r in enumerate(self.reports) for d in r.obstacle_distances]

    @property
    def min_obstacle_distance(self) -> torch.Tensor:
        """`(*B, T)` m."""
        return self._stack("min_obstacle_distance")

    @property
    def min_obstacle_distance_m(self) -> float:
        """m, the closest any trajectory came to any obstacle."""
        return min((r.min_obstacle_distance_m for r in self.reports), default=math.inf)

    @property
    def links_without_collision(self) -> tuple[str, ...]:
        """Links moved by the arm that have no collision geometry (the same for every trajectory)."""
        return self.reports[0].links_without_collision if self.reports else ()

    @property
    def ok(self) -> bool:
        return all(r.ok for r in self.reports)

    @property
    def mode(self) -> str:
        """The replay that ran (the same for every trajectory)."""
        return self.reports[0].mode if self.reports else "dynamic"

    @property
    def trustworthy(self) -> bool:
        return all(r.trustworthy for r in self.reports)

    @property
    def warnings(self) -> tuple[str, ...]:
        """What makes the replays untrustworthy (the same model for every trajectory)."""
        return self.reports[0].warnings if self.reports else ()

    def __repr__(self) -> str:
        n_ok = sum(r.ok for r in self.reports)
        return (
            f"BatchSimulationReport(batch_shape={self.batch_shape}, ok={n_ok}/{len(self.reports)}, "
            f"max_position_error={self.max_position_error_m:.3g} m, "
            f"max_orientation_error={self.max_orientation_error_rad:.3g} rad, "
            f"mode={self.mode!r}{_trust_summary(self.trustworthy, self.warnings)})"
        )
