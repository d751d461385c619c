"""The PyBullet DIRECT client of :func:`torchpwlfd.sim.check_in_pybullet` and the recorder: the
robot (URDF, base pose, tool frame), the obstacles, and the collision and distance queries
(see :mod:`torchpwlfd.sim.pybullet_check` for what is queried and why)."""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np
import torch

from torchpwlfd._c_output import _import_pybullet_quietly
from torchpwlfd._validation import as_float_tensor, check_unit_quaternion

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
