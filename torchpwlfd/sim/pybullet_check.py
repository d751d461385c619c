"""Check joint targets in PyBullet: replay, tracking error, joint limits, collisions, via-points.

PyBullet runs in DIRECT mode (no GUI) on the URDF of the :class:`torchpwlfd.robots.Arm` (mesh paths
resolved through its ``package_dirs``, meshes that cannot be found dropped), with the arm's base
pose and tool frame, gravity on, physics at 240 Hz. The arm's joints are found by name; joints of
the URDF outside the arm's chain (fingers, a second arm) are held at 0 (or their nearest limit). The targets are replayed
on the trajectory's own clock: at every physics step the joint target is the linear interpolation
of the targets at that time.

**Controller.** Each joint is driven by PyBullet's ``POSITION_CONTROL`` motor with
``positionGain = velocityGain = 1`` and the URDF effort limit as the maximal force. Bullet's motor
asks for the joint velocity ``kp (q_target - q) / dt + (1 - kd) qdot + kd qdot_target``; with
``kp = kd = 1`` and ``qdot_target = 0`` that is exactly the velocity that reaches the next target
in one physics step, a stiff position servo like the iiwa's own. PyBullet's defaults
(``positionGain = 0.1``) lag by about 30 mrad on a 0.75 rad/s motion; feeding the target velocity
forward with ``kd = 1`` leads by ``qdot dt``. What remains as tracking error is what the effort
limits, the simulated joint limits and contacts do not allow. The joints are reset to the first
target (zero velocity) before the replay.

**Collisions** are geometric queries (``getClosestPoints`` with distance 0) at every physics step:
between links of the robot that are more than one arm joint apart (``|k_a - k_b| >= 2``, ``k`` the
number of the arm's joints between the URDF root and the link; neighbours touch by construction),
which includes the robot's parts outside the chain (``k = 0``: its torso, another arm), and between
every link and each obstacle. Links without collision geometry are listed in the report. Obstacles also collide physically, so a collision shows up in the tracking error too;
self-collisions do not act physically (PyBullet's default), they are only reported.

**Obstacles** are :mod:`torchpwlfd.obstacles` shapes (:class:`~torchpwlfd.obstacles.Sphere`,
:class:`~torchpwlfd.obstacles.Box`, :class:`~torchpwlfd.obstacles.Capsule`, loaded with
:func:`torchpwlfd.obstacles.create_body`, so PyBullet's geometry is the one the adaptation kept its
clearance from), boxes given as tuples, or URDF files. At every physics step each obstacle is
queried once with ``getClosestPoints`` up to ``obstacle_query_distance``: the closest distance of
every robot link to it gives the contacts (distance <= 0) and the report's closest approach per
obstacle (:class:`ObstacleDistance`, the tool's link apart from the others) and the per-sample
minimum distance ``min_obstacle_distance``.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import tempfile
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np
import torch

from torchpwlfd._c_output import _import_pybullet_quietly
from torchpwlfd._validation import as_float_tensor, check_last_dim, check_times, check_unit_quaternion
from torchpwlfd.sim import trust as _trust

__all__ = [
    "check_in_pybullet",
    "SimulationReport",
    "BatchSimulationReport",
    "Collision",
    "JointLimitViolation",
    "ObstacleDistance",
    "PHYSICS_HZ",
]

logger = logging.getLogger(__name__)

PHYSICS_HZ = 240.0
_QUERY_MARGIN = 0.01  # m, see _World.contacts
_UNLIMITED_FORCE = 1e4  # N or N m for joints whose URDF gives no effort limit
DEFAULT_SAMPLE_PERIOD = 0.01  # s, used when no times are given
DEFAULT_OBSTACLE_QUERY_DISTANCE = 1.0  # m, farthest robot-obstacle distance resolved


def _pybullet():
    _import_pybullet_quietly()  # no build-time banner on the user's terminal
    try:
        import pybullet
    except ImportError as error:  # pragma: no cover - depends on the environment
        raise ImportError("the simulation check needs pybullet: pip install 'torchpwlfd[sim]'") from error
    return pybullet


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


# ---------------------------------------------------------------------------------------- world
@dataclass
class _Obstacle:
    body: int
    name: str
    link_names: dict[int, str] = field(default_factory=dict)


class _World:
    """A PyBullet DIRECT client holding the robot (and obstacles); a context manager."""

    def __init__(self, robot: Any, obstacles: Sequence[Any] = (), physics_hz: float = PHYSICS_HZ,
                 query_distance: float = DEFAULT_OBSTACLE_QUERY_DISTANCE):
        self.p = _pybullet()
        self.robot = robot
        self.physics_hz = float(physics_hz)
        self.query_distance = float(query_distance)
        self.obstacle_specs = list(obstacles)
        self.client = -1

    def __enter__(self) -> "_World":
        p = self.p
        self.client = p.connect(p.DIRECT)
        try:
            self._setup()
        except Exception:
            p.disconnect(physicsClientId=self.client)
            raise
        return self

    def __exit__(self, *exc: Any) -> None:
        self.p.disconnect(physicsClientId=self.client)

    def _setup(self) -> None:
        p, c = self.p, self.client
        p.setGravity(0, 0, -9.81, physicsClientId=c)
        p.setTimeStep(1.0 / self.physics_hz, physicsClientId=c)
        self.body = self._load_robot()
        self._read_links()
        self._hold_other_joints()
        self.self_pairs = self._self_collision_pairs()
        self.obstacles = [self._load_obstacle(spec, i) for i, spec in enumerate(self.obstacle_specs)]
        self.link_columns = {link: column for column, link in enumerate(sorted(self.link_names))}
        effort = torch.nan_to_num(self.robot.effort_limit.double(), posinf=_UNLIMITED_FORCE).abs()
        self.effort = torch.where(effort > 0, effort, torch.full_like(effort, _UNLIMITED_FORCE)).tolist()

    def _load_robot(self) -> int:
        """Load the arm's URDF (meshes resolved or dropped, see :meth:`~torchpwlfd.robots.Arm.pybullet_urdf`)
        with its root link where the arm's base pose puts it."""
        p, c, robot = self.p, self.client, self.robot
        position, quaternion = robot.base_position.tolist(), robot.base_quaternion.tolist()
        if hasattr(robot, "root_position"):
            position, quaternion = p.multiplyTransforms(
                position, quaternion, robot.root_position.tolist(), robot.root_quaternion.tolist()
            )
        prepared = robot.pybullet_urdf() if hasattr(robot, "pybullet_urdf") else None
        if prepared is None or prepared.text is None:
            return p.loadURDF(robot.urdf_path, position, quaternion, useFixedBase=True, physicsClientId=c)
        # PyBullet loads only from files: the prepared text goes to a temporary file next to nothing
        # (its mesh paths are absolute).
        with tempfile.TemporaryDirectory() as folder:
            path = os.path.join(folder, os.path.basename(robot.urdf_path))
            with open(path, "w", encoding="utf-8") as file:
                file.write(prepared.text)
            return p.loadURDF(path, position, quaternion, useFixedBase=True, physicsClientId=c)

    def _read_links(self) -> None:
        """Joint indices by name, the tool link, each link's parent and collision shapes."""
        p, c, robot = self.p, self.client, self.robot
        names = {}
        self.link_names = {-1: p.getBodyInfo(self.body, physicsClientId=c)[0].decode()}
        self.parents: dict[int, int] = {}
        self.joint_info: dict[int, tuple] = {}
        for j in range(p.getNumJoints(self.body, physicsClientId=c)):
            info = p.getJointInfo(self.body, j, physicsClientId=c)
            names[info[1].decode()] = j
            self.link_names[j] = info[12].decode()
            self.parents[j] = info[16]
            self.joint_info[j] = info
        mimic = getattr(robot, "mimic_joints", ())
        missing = [name for name in list(robot.joint_names) + [m[0] for m in mimic] if name not in names]
        if missing:
            raise ValueError(f"robot: PyBullet's model of {robot.urdf_path} lacks the joints {missing}")
        self.joints = [names[name] for name in robot.joint_names]
        # mimic joints of the chain (Arm.mimic_joints) follow their master: (index, master column, k, b)
        self.mimic = [(names[m], list(robot.joint_names).index(master), k, b) for m, master, k, b in mimic]
        ee = [j for j, name in self.link_names.items() if name == robot.end_effector_link]
        if not ee:
            raise ValueError(f"robot: PyBullet's model lacks the link {robot.end_effector_link}")
        self.ee_link = ee[0]
        self.has_collision = {
            link: bool(p.getCollisionShapeData(self.body, link, physicsClientId=c)) for link in self.link_names
        }

    def _hold_other_joints(self) -> None:
        """Joints outside the arm's chain (fingers, another arm, wheels) are held where they are reset
        (0, or the nearest limit) by stiff position motors; the chain's joints get no default motor
        (Bullet's velocity motors would fight the position motors set later)."""
        p, c = self.p, self.client
        chain = set(self.joints) | {m[0] for m in self.mimic}
        self.other_joints, self.other_values, self.other_forces = [], [], []
        for j, info in self.joint_info.items():
            if j in chain or info[2] == p.JOINT_FIXED:
                continue
            lower, upper = info[8], info[9]
            value = min(max(0.0, lower), upper) if lower <= upper else 0.0
            self.other_joints.append(j)
            self.other_values.append(value)
            self.other_forces.append(info[10] if info[10] > 0 else _UNLIMITED_FORCE)
        for j in chain:
            p.setJointMotorControl2(self.body, j, p.VELOCITY_CONTROL, force=0, physicsClientId=c)

    def _self_collision_pairs(self) -> list[tuple[int, int]]:
        """Pairs of links (with collision geometry) whose relative pose the arm's joints change by
        more than one joint: ``|k_a - k_b| >= 2`` with ``k`` the number of chain joints between the
        root and a link, the chain's mimic joints counted (they move the links below them as the
        arm's joints do). Neighbours across one joint touch by construction; links with equal ``k``
        (the other arm and the torso, both at ``k = 0``; fingers on one hand) never move relative
        to each other. Static parts of the robot (``k = 0``) collide with the arm's far links."""
        chain = set(self.joints) | {m[0] for m in self.mimic}  # PyBullet: joint j moves link j
        depth: dict[int, int] = {-1: 0}

        def k(link: int) -> int:
            if link not in depth:
                depth[link] = k(self.parents[link]) + (link in chain)
            return depth[link]

        links = sorted(link for link in self.link_names if self.has_collision[link])
        moving = [link for link in self.link_names if k(link) > 0]
        self.links_without_collision = tuple(self.link_names[link] for link in sorted(moving) if not self.has_collision[link])
        return [(a, b) for a in links for b in links if a < b and abs(k(a) - k(b)) >= 2]

    def _load_obstacle(self, spec: Any, index: int) -> _Obstacle:
        from torchpwlfd.obstacles.shapes import Obstacle

        p, c = self.p, self.client
        if isinstance(spec, Obstacle):
            from torchpwlfd.sim.obstacle_bodies import create_body

            try:
                body = create_body(spec, c)
            except ValueError as error:
                raise ValueError(f"obstacles[{index}]: {error}") from None
            return _Obstacle(body, f"{type(spec).__name__.lower()}{index}", {-1: "base"})
        if isinstance(spec, (str, os.PathLike)):
            spec = (spec,)
        if isinstance(spec, tuple) and spec and isinstance(spec[0], (str, os.PathLike)):
            path = os.fspath(spec[0])
            if not os.path.isfile(path):
                raise ValueError(f"obstacles[{index}]: URDF file {path!r} not found")
            position = _pose_part(spec[1] if len(spec) > 1 else None, 3, f"obstacles[{index}] position")
            quaternion = _pose_part(spec[2] if len(spec) > 2 else None, 4, f"obstacles[{index}] quaternion")
            body = p.loadURDF(path, basePosition=position, baseOrientation=quaternion, useFixedBase=True, physicsClientId=c)
            obstacle = _Obstacle(body, os.path.basename(path))
            obstacle.link_names[-1] = "base"
            for j in range(p.getNumJoints(body, physicsClientId=c)):
                obstacle.link_names[j] = p.getJointInfo(body, j, physicsClientId=c)[12].decode()
            return obstacle
        if not isinstance(spec, (tuple, list)) or len(spec) != 3:
            raise TypeError(
                f"obstacles[{index}] must be a tp.obstacles Sphere, Box or Capsule, a box (half_extents, position, "
                f"quaternion) or a URDF path (or (path, position, quaternion)), got {type(spec).__name__}"
            )
        half_extents = _pose_part(spec[0], 3, f"obstacles[{index}] half_extents")
        if min(half_extents) <= 0:
            raise ValueError(f"obstacles[{index}] half_extents must be positive, got {half_extents}")
        position = _pose_part(spec[1], 3, f"obstacles[{index}] position")
        quaternion = _pose_part(spec[2], 4, f"obstacles[{index}] quaternion")
        shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=half_extents, physicsClientId=c)
        body = p.createMultiBody(
            baseMass=0,
            baseCollisionShapeIndex=shape,
            basePosition=position,
            baseOrientation=quaternion,
            physicsClientId=c,
        )
        return _Obstacle(body, f"box{index}", {-1: "base"})

    # ---------------------------------------------------------------- state
    def _mimic_targets(self, q: np.ndarray) -> tuple[list[int], list[float]]:
        """The chain's mimic joints and their positions ``k q_master + b`` for arm joints ``q``."""
        return [m[0] for m in self.mimic], [m[2] * float(q[m[1]]) + m[3] for m in self.mimic]

    def reset(self, q: np.ndarray) -> None:
        mimic_joints, mimic_values = self._mimic_targets(q)
        for joint, value in zip(self.joints + mimic_joints + self.other_joints,
                                list(q) + mimic_values + self.other_values):
            self.p.resetJointState(self.body, joint, float(value), targetVelocity=0.0, physicsClientId=self.client)
        if self.other_joints:
            self.p.setJointMotorControlArray(
                self.body,
                self.other_joints,
                self.p.POSITION_CONTROL,
                targetPositions=self.other_values,
                forces=self.other_forces,
                physicsClientId=self.client,
            )

    def command(self, q: np.ndarray, position_gain: float, velocity_gain: float) -> None:
        self.p.setJointMotorControlArray(
            self.body,
            self.joints,
            self.p.POSITION_CONTROL,
            targetPositions=[float(v) for v in q],
            targetVelocities=[0.0] * len(self.joints),
            forces=self.effort,
            positionGains=[position_gain] * len(self.joints),
            velocityGains=[velocity_gain] * len(self.joints),
            physicsClientId=self.client,
        )
        if self.mimic:
            joints, targets = self._mimic_targets(q)
            self.p.setJointMotorControlArray(
                self.body, joints, self.p.POSITION_CONTROL, targetPositions=targets,
                forces=[self.joint_info[j][10] if self.joint_info[j][10] > 0 else _UNLIMITED_FORCE for j in joints],
                positionGains=[position_gain] * len(joints), velocityGains=[velocity_gain] * len(joints),
                physicsClientId=self.client,
            )

    def step(self) -> None:
        self.p.stepSimulation(physicsClientId=self.client)

    def joint_positions(self) -> list[float]:
        states = self.p.getJointStates(self.body, self.joints, physicsClientId=self.client)
        return [s[0] for s in states]

    def tool_pose(self) -> tuple[list[float], list[float]]:
        """World pose of the tool frame: the link frame (not the inertial frame) times the tool offset."""
        p = self.p
        state = p.getLinkState(self.body, self.ee_link, computeForwardKinematics=True, physicsClientId=self.client)
        position, quaternion = state[4], state[5]  # worldLinkFramePosition / Orientation
        position, quaternion = p.multiplyTransforms(
            position, quaternion, self.robot.tool_position.tolist(), self.robot.tool_quaternion.tolist()
        )
        return list(position), list(quaternion)

    def contacts(self) -> tuple[list[tuple[str, str, str, str, float]], np.ndarray]:
        """(kind, link, other, other_link, distance) for every pair at distance <= 0 now, and the
        closest distance `(O, L)` of every robot link (columns :attr:`link_columns`) to each
        obstacle (``inf`` beyond the query distance)."""
        p, c, found = self.p, self.client, []
        distances = np.full((len(self.obstacles), len(self.link_columns)), np.inf)
        for a, b in self.self_pairs:
            # Queried with a small margin and filtered: between links of one body, Bullet's query
            # with distance 0 misses deep penetrations (a link pushed through another branch's box).
            points = p.getClosestPoints(
                self.body, self.body, _QUERY_MARGIN, linkIndexA=a, linkIndexB=b, physicsClientId=c
            )
            touching = [point[8] for point in points if point[8] <= 0.0]
            if touching:
                found.append(("self", self.link_names[a], "robot", self.link_names[b], min(touching)))
        for k, obstacle in enumerate(self.obstacles):
            for point in p.getClosestPoints(self.body, obstacle.body, self.query_distance, physicsClientId=c):
                column = self.link_columns[point[3]]
                distances[k, column] = min(distances[k, column], point[8])
                if point[8] <= 0.0:
                    found.append(
                        ("obstacle", self.link_names[point[3]], obstacle.name,
                         obstacle.link_names.get(point[4], str(point[4])), point[8])
                    )
        return found, distances


def _obstacle_list(obstacles: Any) -> list[Any]:
    """``obstacles`` as a list: one shape or one URDF path alone counts as a list of one."""
    from torchpwlfd.obstacles.shapes import Obstacle

    if obstacles is None:
        return []
    if isinstance(obstacles, (Obstacle, str, os.PathLike)):
        return [obstacles]
    if not isinstance(obstacles, (list, tuple)):
        raise TypeError(f"obstacles must be an obstacle or a list of them, got {type(obstacles).__name__}")
    return list(obstacles)


def _pose_part(value: Any, size: int, name: str) -> list[float]:
    if value is None:
        return [0.0, 0.0, 0.0, 1.0] if size == 4 else [0.0] * size
    tensor = as_float_tensor(value, name, dtype=torch.float64)
    if tuple(tensor.shape) != (size,):
        raise ValueError(f"{name} must have shape ({size},), got {tuple(tensor.shape)}")
    if size == 4:
        tensor = check_unit_quaternion(tensor, name)
    return tensor.tolist()


# ------------------------------------------------------------------------------------ replay
def _interpolate_rows(times: np.ndarray, values: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Linear interpolation of rows ``values (N, D)`` sampled at ``times (N,)`` to ``at (K,)``."""
    index = np.clip(np.searchsorted(times, at, side="right") - 1, 0, len(times) - 2)
    span = times[index + 1] - times[index]
    weight = np.clip((at - times[index]) / span, 0.0, 1.0)[:, None]
    return values[index] * (1 - weight) + values[index + 1] * weight


def _interpolate_quaternions(times: np.ndarray, quaternions: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Normalised linear interpolation of sign-continuous unit quaternions; between 240 Hz
    physics steps it differs from slerp by far less than 1e-9 rad."""
    q = quaternions.copy()
    flips = np.cumsum((np.einsum("ij,ij->i", q[1:], q[:-1]) < 0).astype(int)) % 2
    q[1:] *= (1 - 2 * flips)[:, None]
    out = _interpolate_rows(times, q, at)
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def _geodesic(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    dot = np.abs(np.einsum("...i,...i->...", q1, q2))
    return 2 * np.arccos(np.clip(dot, 0.0, 1.0))


def _aggregate_collisions(events: list[tuple[float, tuple]]) -> list[Collision]:
    pairs: dict[tuple[str, str, str, str], list] = {}
    for time, (kind, link, other, other_link, distance) in events:
        key = (kind, link, other, other_link)
        if key not in pairs:
            pairs[key] = [time, time, 0, math.inf]
        entry = pairs[key]
        entry[1], entry[2], entry[3] = time, entry[2] + 1, min(entry[3], distance)
    return [Collision(*key, *value) for key, value in pairs.items()]


def _obstacle_distances(world: _World, step_times: np.ndarray, distances: np.ndarray) -> list[ObstacleDistance]:
    """Per obstacle, the closest approach over the physics steps ``distances (steps, O, L)``."""
    names = [world.link_names[link] for link in sorted(world.link_columns, key=world.link_columns.get)]
    tool = world.link_columns[world.ee_link]
    others = [column for column in range(len(names)) if column != tool]
    out = []
    for k, obstacle in enumerate(world.obstacles):
        d = distances[:, k, :]  # (steps, L)
        step, column = np.unravel_index(int(np.argmin(d)), d.shape)
        reached = bool(np.isfinite(d[step, column]))
        per_link = d.min(0)
        out.append(ObstacleDistance(
            obstacle=obstacle.name,
            min_distance=float(d[step, column]),
            link=names[column] if reached else "",
            time=float(step_times[step]) if reached else math.nan,
            tool_link_min_distance=float(per_link[tool]),
            other_links_min_distance=float(per_link[others].min()) if others else math.inf,
            link_min_distance={names[j]: float(per_link[j]) for j in range(len(names)) if np.isfinite(per_link[j])},
        ))
    return out


def _nearest_step_minimum(step_times: np.ndarray, distances: np.ndarray, times: np.ndarray) -> np.ndarray:
    """`(T,)` the smallest robot-obstacle distance at the physics step nearest each sample time
    (``inf`` without obstacles: a minimum over nothing)."""
    per_step = distances.reshape(distances.shape[0], -1).min(-1) if distances[0].size else np.full(len(step_times), np.inf)
    nearest = np.clip(np.rint((times - step_times[0]) / (step_times[1] - step_times[0])).astype(int), 0, len(step_times) - 1)
    return per_step[nearest]


def _limit_violations(
    source: str, times: np.ndarray, q: np.ndarray, lower: np.ndarray, upper: np.ndarray, names: list[str], atol: float
) -> list[JointLimitViolation]:
    violations = []
    for j in range(q.shape[1]):
        below = q[:, j] < lower[j] - atol
        above = q[:, j] > upper[j] + atol
        outside = below | above
        if not outside.any():
            continue
        excess = np.where(below, lower[j] - q[:, j], np.where(above, q[:, j] - upper[j], 0.0))
        worst = int(np.argmax(excess))
        limit = lower[j] if below[worst] else upper[j]
        violations.append(
            JointLimitViolation(
                source,
                j,
                names[j],
                float(times[int(np.argmax(outside))]),
                int(outside.sum()),
                float(q[worst, j]),
                float(limit),
                float(excess[worst]),
            )
        )
    return violations


def _replay(
    world: _World,
    q: np.ndarray,
    times: np.ndarray,
    position_gain: float,
    velocity_gain: float,
    mode: str = "dynamic",
) -> dict[str, np.ndarray | list]:
    """Run the replay (``mode``: ``"dynamic"`` or ``"kinematic"``, :mod:`torchpwlfd.sim.trust`);
    return the physics-step records."""
    hz = world.physics_hz
    n_steps = int(math.ceil((times[-1] - times[0]) * hz - 1e-9))
    step_times = times[0] + np.arange(n_steps + 1) / hz
    targets = _interpolate_rows(times, q, np.minimum(step_times, times[-1]))
    world.reset(q[0])
    joints, positions, quaternions, events, distances = [], [], [], [], []

    def record(time: float) -> None:
        joints.append(world.joint_positions())
        position, quaternion = world.tool_pose()
        positions.append(position)
        quaternions.append(quaternion)
        contacts, obstacle_distances = world.contacts()
        events.extend((time, contact) for contact in contacts)
        distances.append(obstacle_distances)

    record(float(step_times[0]))
    if mode == "kinematic":
        _trust.kinematic_steps(world, targets, step_times, record)
    else:
        for k in range(1, n_steps + 1):
            world.command(targets[k], position_gain, velocity_gain)
            world.step()
            record(float(step_times[k]))
    return {
        "step_times": step_times,
        "q": np.asarray(joints),
        "position": np.asarray(positions),
        "quaternion": np.asarray(quaternions),
        "events": events,
        "distances": np.asarray(distances).reshape(len(distances), len(world.obstacles), len(world.link_columns)),
    }


def _via_point_arrays(via_points: Any, batch: tuple[int, ...]):
    """Normalise ``via_points`` to ``t (n, M)``, ``position (n, M, 3)``, ``quaternion (n, M, 4)``
    numpy arrays (NaN = that part is free), ``n = prod(batch)``."""
    n = math.prod(batch)
    if via_points is None:
        return np.zeros((n, 0)), np.zeros((n, 0, 3)), np.zeros((n, 0, 4))
    if all(hasattr(via_points, name) for name in ("t", "position", "quaternion")):
        t, position, quaternion = via_points.t, via_points.position, via_points.quaternion
    else:
        try:
            rows = list(via_points)
            t = [row[0] for row in rows]
            position = [row[1] for row in rows]
            quaternion = [row[2] for row in rows]
        except (TypeError, IndexError) as error:
            raise TypeError(
                "via_points must have .t, .position, .quaternion (e.g. tp.PoseViaPoints) or be a sequence of "
                "(time, position, quaternion)"
            ) from error
        if not rows:
            return np.zeros((n, 0)), np.zeros((n, 0, 3)), np.zeros((n, 0, 4))
    t = as_float_tensor(t, "via_points.t", dtype=torch.float64)
    position = as_float_tensor(position, "via_points.position", dtype=torch.float64, allow_nan=True)
    quaternion = as_float_tensor(quaternion, "via_points.quaternion", dtype=torch.float64, allow_nan=True)
    check_last_dim(position, "via_points.position", 3)
    check_last_dim(quaternion, "via_points.quaternion", 4)
    quaternion = check_unit_quaternion(quaternion, "via_points.quaternion", allow_nan=True)
    M = t.shape[-1] if t.dim() else 0
    try:
        t = torch.broadcast_to(t, batch + (M,))
        position = torch.broadcast_to(position, batch + (M, 3))
        quaternion = torch.broadcast_to(quaternion, batch + (M, 4))
    except RuntimeError as error:
        raise ValueError(
            f"via_points must have t (M,) or (*B, M), position (*B, M, 3), quaternion (*B, M, 4) with "
            f"*B = {batch}; got {tuple(t.shape)}, {tuple(position.shape)}, {tuple(quaternion.shape)}"
        ) from error
    return (
        t.reshape(n, M).numpy().copy(),
        position.reshape(n, M, 3).numpy().copy(),
        quaternion.reshape(n, M, 4).numpy().copy(),
    )


def _commanded_poses(robot: Any, q64: torch.Tensor, position: Any, quaternion: Any, batch: tuple[int, ...], T: int):
    """The poses tracking is measured against: the given ones (checked) or forward kinematics of ``q``."""
    if (position is None) != (quaternion is None):
        raise ValueError("position and quaternion must be given together (or neither)")
    if position is None:
        return robot.forward_kinematics(q64)
    commanded_p = as_float_tensor(position, "position", dtype=torch.float64, device="cpu")
    commanded_q = as_float_tensor(quaternion, "quaternion", dtype=torch.float64, device="cpu")
    if tuple(commanded_p.shape) != batch + (T, 3):
        raise ValueError(f"position must have shape {batch + (T, 3)} to match q, got {tuple(commanded_p.shape)}")
    if tuple(commanded_q.shape) != batch + (T, 4):
        raise ValueError(f"quaternion must have shape {batch + (T, 4)} to match q, got {tuple(commanded_q.shape)}")
    return commanded_p, check_unit_quaternion(commanded_q, "quaternion")


def _sample_times(times: Any, batch: tuple[int, ...], T: int) -> torch.Tensor:
    """`(*B, T)` checked sample times (default ``0.01 * arange(T)``)."""
    if times is None:
        times_t = DEFAULT_SAMPLE_PERIOD * torch.arange(T, dtype=torch.float64, device="cpu")
    else:
        times_t = as_float_tensor(times, "times", dtype=torch.float64, device="cpu")
    if times_t.dim() == 1:
        if times_t.shape[0] != T:
            raise ValueError(f"times must have shape (T,) = ({T},) or (*B, T), got {tuple(times_t.shape)}")
        check_times(times_t, "times")
        return times_t.expand(*batch, T)
    if tuple(times_t.shape) == batch + (T,):
        for row in times_t.reshape(-1, T):
            check_times(row, "times")
        return times_t
    raise ValueError(f"times must have shape (T,) or (*B, T) = {batch + (T,)}, got {tuple(times_t.shape)}")


def _via_errors(step_times: np.ndarray, record: dict, vias: tuple, tolerance: tuple[float, float]):
    """Simulated pose at each via time against the via-point: position and orientation errors
    (NaN where that part is free) and whether each was reached."""
    vt, vp_target, vq_target = vias
    if not vt.size:
        return np.zeros(0), np.zeros(0), np.zeros(0, dtype=bool)
    vp = _interpolate_rows(step_times, record["position"], vt)
    vq = _interpolate_quaternions(step_times, record["quaternion"], vt)
    position_error = np.linalg.norm(vp - vp_target, axis=-1)  # NaN where free
    free_q = np.isnan(vq_target).any(-1)
    orientation_error = np.where(free_q, np.nan, _geodesic(vq, np.nan_to_num(vq_target)))
    reached = (np.isnan(position_error) | (position_error <= tolerance[0])) & (
        np.isnan(orientation_error) | (orientation_error <= tolerance[1])
    )
    return position_error, orientation_error, reached


def _report(record, times, q, commanded_p, commanded_q, vias, limits, tolerance, world, out_dtype) -> SimulationReport:
    """One trajectory's :class:`SimulationReport` from its physics-step record."""
    lower, upper, names, joint_limit_tolerance = limits
    step_times = record["step_times"]
    sim_p = _interpolate_rows(step_times, record["position"], times)
    sim_quat = _interpolate_quaternions(step_times, record["quaternion"], times)
    violations = _limit_violations("target", times, q, lower, upper, names, joint_limit_tolerance) + _limit_violations(
        "simulated", step_times, record["q"], lower, upper, names, joint_limit_tolerance
    )
    via_position_error, via_orientation_error, reached = _via_errors(step_times, record, vias, tolerance)

    def tensor(array: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(array)).to(out_dtype)

    return SimulationReport(
        times=tensor(times),
        target_q=tensor(q),
        simulated_q=tensor(_interpolate_rows(step_times, record["q"], times)),
        simulated_position=tensor(sim_p),
        simulated_quaternion=tensor(sim_quat),
        commanded_position=tensor(commanded_p),
        commanded_quaternion=tensor(commanded_q),
        position_error=tensor(np.linalg.norm(sim_p - commanded_p, axis=-1)),
        orientation_error=tensor(_geodesic(sim_quat, commanded_q)),
        joint_limit_violations=violations,
        collisions=_aggregate_collisions(record["events"]),
        via_points_reached=torch.from_numpy(reached.copy()),
        via_point_position_error=tensor(via_position_error),
        via_point_orientation_error=tensor(via_orientation_error),
        tolerance=(float(tolerance[0]), float(tolerance[1])),
        links_without_collision=world.links_without_collision,
        obstacle_distances=_obstacle_distances(world, step_times, record["distances"]),
        min_obstacle_distance=tensor(_nearest_step_minimum(step_times, record["distances"], times)),
    )


def _check_arguments(robot: Any, q: Any, tolerance: tuple[float, float], physics_hz: float,
                     obstacle_query_distance: float) -> torch.Tensor:
    """``q`` as a float tensor `(*B, T, J)`, after the scalar arguments are checked."""
    q = as_float_tensor(q, "q")
    J = robot.n_joints
    if q.dim() < 2 or q.shape[-1] != J:
        raise ValueError(
            f"q must have shape (*B, T, J) with J = {J} (the joints {robot.joint_names}), got {tuple(q.shape)}"
        )
    if q.shape[-2] < 2:
        raise ValueError(f"q must hold at least 2 samples (T >= 2), got {q.shape[-2]}")
    if not (tolerance[0] > 0 and tolerance[1] > 0):
        raise ValueError(f"tolerance must be positive (m, rad), got {tolerance}")
    if physics_hz <= 0:
        raise ValueError(f"physics_hz must be positive, got {physics_hz}")
    if not (isinstance(obstacle_query_distance, (int, float)) and math.isfinite(obstacle_query_distance)
            and obstacle_query_distance > 0):
        raise ValueError(f"obstacle_query_distance must be a positive number of metres, got {obstacle_query_distance!r}")
    return q


def _check_via_times(via_t: Any, times_np: Any) -> None:
    """Every via time `(n, M)` inside its trajectory's time range `(n, T)` (1 ns slack for rounding)."""
    for i in range(times_np.shape[0]):
        if via_t.shape[1] and (via_t[i].min() < times_np[i, 0] - 1e-9 or via_t[i].max() > times_np[i, -1] + 1e-9):
            raise ValueError(
                f"via_points.t must lie in the trajectory's time range [{times_np[i, 0]}, {times_np[i, -1]}] s, "
                f"got {via_t[i].tolist()}"
            )


def _replay_trust(world: _World, mode: str) -> tuple[_trust.ReplayTrust, str]:
    """What PyBullet's model of the arm lacks, the replay mode that runs, and one warning where
    the replay cannot be trusted."""
    trust = _trust.assess(world)
    chosen = _trust.choose_mode(mode, trust)
    if not trust.trustworthy:
        logger.warning("check_in_pybullet (%s replay): %s", chosen, " ".join(w + "." for w in trust.warnings(chosen)))
    return trust, chosen


def check_in_pybullet(
    robot: Any,
    q: Any,
    position: Any = None,
    quaternion: Any = None,
    times: Any = None,
    obstacles: Sequence[Any] = (),
    via_points: Any = None,
    tolerance: tuple[float, float] = (5e-3, 0.05),
    *,
    joint_limit_tolerance: float = 1e-6,
    position_gain: float = 1.0,
    velocity_gain: float = 1.0,
    physics_hz: float = PHYSICS_HZ,
    obstacle_query_distance: float = DEFAULT_OBSTACLE_QUERY_DISTANCE,
    mode: str = "auto",
) -> SimulationReport | BatchSimulationReport:
    """Replay joint targets in PyBullet and report tracking error, limits, collisions and via-points.

    Args:
        robot: a :class:`torchpwlfd.robots.Arm` (its URDF, base pose, tool frame, joints by name and
            limits are used).
        q: `(T, J)` or `(*B, T, J)` joint targets (rad). Targets outside the joint limits are
            reported in ``joint_limit_violations`` (source ``"target"``), not clamped here.
        position: `(*B, T, 3)` commanded tool positions (m, world frame), e.g. the adapted
            trajectory the targets came from; default forward kinematics of ``q``.
        quaternion: `(*B, T, 4)` commanded unit xyzw orientations; default from ``q``.
            Give both or neither.
        times: `(T,)` or `(*B, T)` strictly increasing sample times (s); default
            ``0.01 * arange(T)``. The replay follows this clock; targets between samples are
            interpolated linearly.
        obstacles: an obstacle or a sequence of them, all fixed in the world: unbatched 3-D
            :class:`~torchpwlfd.obstacles.Sphere` / :class:`~torchpwlfd.obstacles.Box` /
            :class:`~torchpwlfd.obstacles.Capsule` (m, the shapes ``model.adapt(...,
            obstacles=...)`` avoids), boxes ``(half_extents (3,), position (3,), quaternion (4,))``
            (m, xyzw) and/or URDF paths (or ``(path, position, quaternion)``). Contacts with them
            are in ``collisions``, the closest approach to each in ``obstacle_distances``.
        via_points: an object with ``.t (M,)|(*B, M)``, ``.position (*B, M, 3)``,
            ``.quaternion (*B, M, 4)`` (e.g. ``tp.PoseViaPoints``; NaN = that part free) or a
            sequence of ``(time, position, quaternion)``; each is checked against the simulated
            pose at its time.
        tolerance: (position m, orientation rad) for via-points and for ``report.ok``'s tracking check.
        joint_limit_tolerance: rad; values beyond a limit by more than this are violations.
        position_gain, velocity_gain: PyBullet motor gains (see the module docstring).
        physics_hz: physics rate (Hz).
        obstacle_query_distance: m, robot-obstacle distances up to this are resolved (farther
            ones are reported as ``inf``); larger costs more per physics step.
        mode: ``"dynamic"`` (the motors above, physics stepped), ``"kinematic"`` (the joints set
            to the interpolated targets at every physics step, then the same collision queries) or
            ``"auto"``: kinematic where PyBullet's model has degenerate inertias (links whose
            meshes were dropped: :mod:`torchpwlfd.sim.trust` explains why), else dynamic. The
            report's ``mode``, ``trustworthy`` and ``warnings`` say what ran and what to doubt.

    Returns:
        A :class:`SimulationReport` for `(T, J)` input, a :class:`BatchSimulationReport` for a batch.
        Tensors are in ``q``'s dtype (CPU).

    Raises:
        ValueError: shapes that do not agree, T < 2, NaN/Inf, non-unit quaternions, bad times,
            via-point times outside the trajectory's time range, bad obstacles, non-positive
            tolerances, an unknown ``mode``.
        TypeError: non-numeric input, malformed obstacles or via-points.
        ImportError: pybullet is not installed.
    """
    q = _check_arguments(robot, q, tolerance, physics_hz, obstacle_query_distance)
    _trust.choose_mode(mode, _trust.ReplayTrust((), ()))  # checks mode before PyBullet starts
    out_dtype, J = q.dtype, robot.n_joints
    batch, T = tuple(q.shape[:-2]), q.shape[-2]
    obstacles = _obstacle_list(obstacles)
    q64 = q.detach().to(device="cpu", dtype=torch.float64)
    commanded_p, commanded_q = _commanded_poses(robot, q64, position, quaternion, batch, T)
    times_t = _sample_times(times, batch, T)
    via_t, via_p, via_q = _via_point_arrays(via_points, batch)

    n = math.prod(batch)
    q_np = q64.reshape(n, T, J).numpy()
    times_np = times_t.reshape(n, T).numpy()
    _check_via_times(via_t, times_np)
    cp_np = commanded_p.reshape(n, T, 3).numpy()
    cq_np = commanded_q.reshape(n, T, 4).numpy()
    lower, upper = robot.joint_lower.double().cpu().numpy(), robot.joint_upper.double().cpu().numpy()

    reports = []
    with _World(robot, obstacles, physics_hz, obstacle_query_distance) as world:
        trust, chosen = _replay_trust(world, mode)
        for i in range(n):
            record = _replay(world, q_np[i], times_np[i], position_gain, velocity_gain, chosen)
            limits = (lower, upper, robot.joint_names, joint_limit_tolerance)
            vias = (via_t[i], via_p[i], via_q[i])
            report = _report(record, times_np[i], q_np[i], cp_np[i], cq_np[i], vias, limits, tolerance, world, out_dtype)
            reports.append(dataclasses.replace(
                report, mode=chosen, trustworthy=trust.trustworthy, warnings=trust.warnings(chosen),
                links_with_degenerate_inertia=trust.links_with_degenerate_inertia,
            ))
    if not batch:
        return reports[0]
    return BatchSimulationReport(reports, batch)
