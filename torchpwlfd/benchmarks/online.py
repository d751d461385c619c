"""Benchmark of the real-time loop: markers that move while the robot moves, seen by a camera.

A pose primitive is learned from the shipped iiwa recording (``torchpwlfd/assets``). ArUco
markers give the via-points; they move (translation and a turn about the vertical) while the
robot executes, each settling before its via time. Every control tick renders a camera image of
the markers at their true poses (:func:`~torchpwlfd.perception.render_markers`, with sensor
noise), and :class:`~torchpwlfd.online.OnlineAdaptationLoop` detects them, re-adapts the
primitive and re-solves the IK of the remaining horizon. Along the way one marker is hidden for a
while (dropped detections) and another shows up across the workspace for two frames (a glitch
the loop must reject). The executed joint targets are finally replayed in PyBullet
(:func:`~torchpwlfd.sim.check_in_pybullet`) and the simulated tool is checked against the
markers' final poses at the via times.

The tick time counts detection, adaptation and IK; rendering the simulated camera image is the
camera's work (a real camera delivers the image) and is reported apart (``render_ms_p50``). The
ticks run on one torch and one OpenCV thread, with the heap built before them frozen
(``gc.freeze``, the collector still on), as a real-time loop would; the detector thresholds with one
window sized for these markers (``_THRESHOLD_WINDOW``) instead of OpenCV's sweep of three. The robot is kinematic during the run (it reaches each
target), so the replay is what measures the dynamics.

:func:`run_online_benchmarks` runs the same measurement for each robot preset
(:data:`torchpwlfd.robots.PRESETS`), each with a scene in its reach: the iiwa and the Panda (placed
as the demo places it) learn the shipped iiwa recording; ADAM's right arm learns a reach generated
from the demo's joint waypoints (its tool frame turned to point down at the reach's middle, smaller
markers set around the via-points, the camera 0.88 m above them). ADAM is skipped, with a note,
when its model (``adam_urdf_path`` or ``$TORCHPWLFD_ADAM_URDF``, :mod:`torchpwlfd.benchmarks.recordings`)
is not given.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import time
from dataclasses import dataclass
from typing import Any, Callable

import torch

from torchpwlfd.benchmarks.online_summary import summarise_run
from torchpwlfd.orientation import quaternion_exp, quaternion_inverse, quaternion_log, quaternion_multiply

__all__ = ["run_online_benchmark", "run_online_benchmarks", "moving_marker_scene"]

logger = logging.getLogger(__name__)

_CAMERA_HEIGHT = 1.35  # m above the robot base (iiwa, Panda)
_CAMERA_CLEARANCE = 0.88  # m above the markers' mean height, for ADAM (the iiwa scene: 1.35 - 0.47)
_MARKER_IDS = (3, 8, 12, 21, 30)
_MARKER_SIDE_OFFSET = 0.15  # m, markers beside the path
_MIN_MARKER_DISTANCE = 0.26  # m between marker centres, so quiet zones never overlap in the image
_SCENE_ATTEMPTS = 20
_MARKER_LENGTH = 0.15  # m, the markers' side (the distance above is for it; it scales with the side)
_ADAM_MARKER_LENGTH = 0.12  # m (0.10: the detected turn of the via-0 marker, 0.09 rad on a 0.15 m lever arm, put that via 1.1 cm off)
# px: one adaptive-threshold pass sized for these markers (60-95 px sides, 10-16 px cells) finds
# every marker OpenCV's three-window sweep finds in these images, at the same corners, in half the time
_THRESHOLD_WINDOW = 23
# Elbow up, tool down, in front of the robot (the shipped recording starts here).
_HOME = (0.0, 0.55, 0.0, -1.45, 0.0, 1.15, 0.0)


def _minimum_jerk(s: float) -> float:
    s = min(max(s, 0.0), 1.0)
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def moving_marker_scene(
    primitive: Any,
    via_times: torch.Tensor,
    *,
    max_offset: float = 0.04,
    max_yaw: float = math.radians(15),
    settle_before: float = 0.5,
    start_moving: float = 0.2,
    generator: torch.Generator | None = None,
):
    """Initial and final via poses near the learned mean, and the markers' motion between them.

    Each via pose starts at the primitive's mean pose at its time moved by a random offset (up to
    ``max_offset`` m per axis) and turned about the vertical (up to ``max_yaw`` rad), and ends at
    another such pose. It moves with a minimum-jerk profile from ``start_moving`` until
    ``settle_before`` s before its via time.

    Returns:
        ``(via_pose_at, final_position (M, 3), final_quaternion (M, 4))`` with ``via_pose_at(t)``
        -> ``(position (M, 3), quaternion (M, 4))`` the via poses at time ``t`` (base frame).
    """
    m = via_times.numel()
    mean_p, mean_q = primitive.predict(via_times)

    def random_pose():
        offset = (2 * torch.rand(m, 3, generator=generator, dtype=torch.float64) - 1) * max_offset
        yaw = (2 * torch.rand(m, generator=generator, dtype=torch.float64) - 1) * max_yaw
        turn = quaternion_exp(torch.stack([torch.zeros(m), torch.zeros(m), yaw], -1).to(torch.float64))
        return mean_p + offset, quaternion_multiply(turn, mean_q)

    start_p, start_q = random_pose()
    final_p, final_q = random_pose()
    # rotation vector (world frame) from start to final orientation of each via

    rotation = quaternion_log(quaternion_multiply(final_q, quaternion_inverse(start_q)))
    ends = via_times - settle_before

    def via_pose_at(t: float) -> tuple[torch.Tensor, torch.Tensor]:
        s = torch.tensor(
            [_minimum_jerk((t - start_moving) / max(float(end) - start_moving, 1e-6)) for end in ends],
            dtype=torch.float64,
        ).unsqueeze(-1)
        position = start_p + s * (final_p - start_p)
        quaternion = quaternion_multiply(quaternion_exp(s * rotation), start_q)
        return position, quaternion

    return via_pose_at, final_p, final_q


def _free_spot(marker_p: torch.Tensor, K: torch.Tensor, image_size: tuple[int, int], marker_length: float) -> torch.Tensor:
    """The point in view, at the markers' mean depth, farthest from every marker (camera frame)."""
    width, height = image_size
    depth = float(marker_p[:, 2].mean())
    margin = 1.2 * marker_length
    half_w = depth * (width / 2) / float(K[0, 0]) - margin
    half_h = depth * (height / 2) / float(K[1, 1]) - margin
    xs = torch.linspace(-half_w, half_w, 9, dtype=torch.float64)
    ys = torch.linspace(-half_h, half_h, 7, dtype=torch.float64)
    grid = torch.stack(torch.meshgrid(xs, ys, indexing="ij"), -1).reshape(-1, 2)
    distance = torch.cdist(grid, marker_p[:, :2]).min(-1).values
    best = grid[int(distance.argmax())]
    return torch.stack([best[0], best[1], torch.tensor(depth, dtype=torch.float64)])


def _scene_is_usable(primitive, robot, mapper, K, image_size, marker_length, t_start, t_end, via_poses) -> bool:
    """Markers apart and inside the view, and the adapted motion reachable, at the start and end poses."""
    from torchpwlfd.pose import PoseViaPoints

    width, height = image_size
    grid = torch.linspace(t_start, t_end, 40, dtype=torch.float64)
    for position, quaternion in via_poses:
        marker_p, _ = mapper.marker_poses_in_camera(position, quaternion)
        if marker_p.shape[0] > 1 and torch.pdist(marker_p[:, :2]).min() < _MIN_MARKER_DISTANCE * marker_length / _MARKER_LENGTH:
            return False
        # the quiet zone's outer corners, roughly, must project inside the image
        half = marker_length * 0.8
        for dx in (-half, half):
            for dy in (-half, half):
                corner = marker_p + torch.tensor([dx, dy, 0.0], dtype=torch.float64)
                u = K[0, 0] * corner[:, 0] / corner[:, 2] + K[0, 2]
                v = K[1, 1] * corner[:, 1] / corner[:, 2] + K[1, 2]
                if (u < 2).any() or (u > width - 3).any() or (v < 2).any() or (v > height - 3).any():
                    return False
        adapted_p, adapted_q = primitive.adapt(PoseViaPoints(t=mapper.t, position=position, quaternion=quaternion))(grid)
        if not robot.inverse_kinematics(adapted_p, adapted_q).all_reachable:
            return False
    return True


def run_online_benchmark(
    *,
    demonstration: Any = None,
    n_markers: int = 3,
    control_hz: float = 30.0,
    duration: float | None = None,
    image_size: tuple[int, int] = (640, 480),
    horizontal_fov: float = math.radians(60),
    marker_length: float | None = None,
    noise_std: float = 3.0,
    hide_marker: tuple[int, float, float] | None = (0, 0.6, 1.0),
    glitch: tuple[int, float, int] | None = (1, 1.5, 2),
    horizon_points: int = 10,
    ik_iterations: int = 4,
    replay: bool = True,
    num_threads: int | None = 1,
    seed: int = 0,
    robot: str = "iiwa",
    urdf_path: str | None = None,
) -> dict[str, Any]:
    """Run the simulated camera-in-the-loop scenario and report tick times and accuracy.

    Args:
        demonstration: a :class:`~torchpwlfd.PoseDemonstration` to learn from; default the
            shipped iiwa recording (4.2 s).
        n_markers: via-points (markers), spread over the interior of the motion (1-5).
        control_hz: tick rate (trajectory time between ticks is ``1 / control_hz``).
        duration: stop after this much trajectory time, s (default: the whole motion).
        image_size: ``(width, height)`` of the simulated camera, pixels.
        horizontal_fov: camera field of view, rad.
        marker_length: marker side, m (default 0.15; 0.12 for ADAM, whose UR3 reach is short:
            the markers must stay apart in the image).
        noise_std: image noise, grey levels.
        hide_marker: ``(marker index, from s, to s)``: that marker is not rendered (occluded) then.
        glitch: ``(marker index, at s, ticks)``: that marker appears at the free spot of the
            view farthest from every marker for ``ticks`` frames.
        horizon_points: coarse horizon samples per tick (see the loop).
        ik_iterations: most DLS steps per tick.
        replay: replay the executed targets in PyBullet (needs pybullet).
        num_threads: torch and OpenCV threads during the run (restored afterwards); ``None``
            leaves them.
        seed: seed of the marker motion and the image noise.
        robot: a preset of :data:`torchpwlfd.robots.PRESETS`: ``"iiwa"`` (base at the origin),
            ``"panda"`` (placed as the demo places it, :data:`torchpwlfd.robots.presets.PANDA_BASE_POSITION`,
            :data:`~torchpwlfd.robots.presets.PANDA_TOOL_QUATERNION`, for the same iiwa recording) or
            ``"adam"`` (right arm; default demonstration generated from
            :data:`torchpwlfd.robots.presets.ADAM_JOINT_WAYPOINTS`, needs ``urdf_path``).
        urdf_path: the robot's URDF (required for ADAM; default the preset's).

    Returns:
        A JSON-ready dict: ``tick_ms`` (p50/p90/p99/max over the ticks after the cold start),
        ``detection_ms``, ``adaptation_ms``, ``ik_ms`` (p50/p99), ``render_ms_p50``,
        ``cold_start_ms``, ``meets_30hz`` (p99 tick <= 1000/30 ms), ``events`` (counts by kind),
        ``ik_failures``, ``kinematic_via_error_m`` (forward kinematics of the executed targets
        vs. the markers' final via poses, per via), and with ``replay`` ``replay`` (PyBullet:
        ``via_position_error_m``, ``max_tracking_error_m``, joint-limit violations, collisions)
        and ``passes_final_markers_within_1cm``.
    """
    if not 1 <= n_markers <= len(_MARKER_IDS):
        raise ValueError(f"n_markers must be in [1, {len(_MARKER_IDS)}], got {n_markers}")
    if marker_length is None:
        marker_length = _ADAM_MARKER_LENGTH if robot == "adam" else _MARKER_LENGTH
    with _torch_threads(num_threads):
        generator = torch.Generator().manual_seed(seed)
        scene = _build_scene(demonstration, n_markers, image_size, horizontal_fov, marker_length, generator,
                             robot=robot, urdf_path=urdf_path)
        run = _run_ticks(scene, control_hz, duration, image_size, marker_length, noise_std, hide_marker, glitch,
                         horizon_points, ik_iterations, generator)
        result = summarise_run(scene, run, control_hz, replay)
        result["robot"] = robot
        return result


def run_online_benchmarks(robots: Any = None, *, quick: bool = False, adam_urdf_path: Any = None,
                          **kwargs: Any) -> dict[str, Any]:
    """:func:`run_online_benchmark` for each robot preset, with the same measurement.

    Args:
        robots: preset names (default every preset of :data:`torchpwlfd.robots.PRESETS`; ADAM is
            skipped, with a note, when its URDF is absent).
        quick: a short run (the first 2 s of each motion) for smoke tests.
        adam_urdf_path: ADAM's URDF (default ``$TORCHPWLFD_ADAM_URDF``; it cannot ship with the package).
        **kwargs: passed to :func:`run_online_benchmark`.

    Returns:
        The iiwa's result at the top level (the keys of :func:`run_online_benchmark`, when the iiwa
        is among ``robots``) and ``robots``: ``{name: result}``, or ``{name: {"skipped": note}}``.
    """
    import torchpwlfd as tp

    names = list(tp.robots.PRESETS) if robots is None else ([robots] if isinstance(robots, str) else list(robots))
    unknown = [name for name in names if name not in tp.robots.PRESETS]
    if unknown:
        raise ValueError(f"unknown robot preset(s) {unknown}; choose from {', '.join(tp.robots.PRESETS)}")
    if quick:
        kwargs.setdefault("duration", 2.0)
    per_robot: dict[str, Any] = {}
    for name in names:
        urdf_path = None
        if name == "adam":
            from torchpwlfd.benchmarks.recordings import ADAM_URDF_ENV, adam_urdf

            path = adam_urdf(adam_urdf_path)
            if path is None or not os.path.isfile(path):
                where = f"looked for {str(path)!r}" if path is not None else f"pass adam_urdf_path or set ${ADAM_URDF_ENV}"
                per_robot[name] = {"skipped": f"ADAM's model robotDummy.urdf is absent ({where}); it cannot ship "
                                              "with torchpwlfd"}
                logger.warning("online benchmark: %s", per_robot[name]["skipped"])
                continue
            urdf_path = str(path)
        begin = time.perf_counter()
        per_robot[name] = run_online_benchmark(robot=name, urdf_path=urdf_path, **kwargs)
        logger.info("online benchmark %s took %.1f s", name, time.perf_counter() - begin)
    result: dict[str, Any] = dict(per_robot["iiwa"]) if "iiwa" in per_robot else {}
    result["robots"] = per_robot
    return result


@contextlib.contextmanager
def _torch_threads(num_threads: int | None):
    """Run with ``num_threads`` torch and OpenCV threads (``None``: unchanged), restoring the counts
    afterwards. OpenCV's detection otherwise splits each image over every core: on a machine shared
    with other work, a tick then waits for the slowest of them."""
    import cv2  # the benchmark's camera needs it anyway

    previous_threads, previous_cv = torch.get_num_threads(), cv2.getNumThreads()
    if num_threads is not None:
        torch.set_num_threads(num_threads)
        cv2.setNumThreads(num_threads)
    try:
        yield
    finally:
        torch.set_num_threads(previous_threads)
        cv2.setNumThreads(previous_cv)


@dataclass
class _Scene:
    primitive: Any
    fit_s: float
    robot: Any
    ids: list[int]
    via_times: torch.Tensor
    t_start: float
    t_end: float
    K: torch.Tensor
    mapper: Any
    via_pose_at: Callable[[float], tuple[torch.Tensor, torch.Tensor]]
    final_p: torch.Tensor
    final_q: torch.Tensor
    home: torch.Tensor  # where the robot waits before the start


@dataclass
class _Run:
    reports: list[Any]
    render_s: list[float]
    times: torch.Tensor  # the executed knots
    q: torch.Tensor


def _build_scene(
    demonstration: Any,
    n_markers: int,
    image_size: tuple[int, int],
    horizontal_fov: float,
    marker_length: float,
    generator: torch.Generator,
    robot: str = "iiwa",
    urdf_path: str | None = None,
) -> _Scene:
    """Learn the primitive, place the via times, and draw a usable moving-marker scene and camera."""
    import torchpwlfd as tp
    from torchpwlfd.perception import camera_matrix_from_fov

    robot_name = robot
    arm, demonstration, home = _robot_and_demonstration(tp, robot, urdf_path, demonstration)
    start = time.perf_counter()
    primitive = tp.PoseMovementPrimitive().fit([demonstration])
    fit_s = time.perf_counter() - start
    t_start, t_end = float(demonstration.t[0]), float(demonstration.t[-1])
    span = t_end - t_start
    via_times = t_start + span * torch.linspace(0.3, 0.8, n_markers, dtype=torch.float64)
    if n_markers == 1:
        via_times = torch.tensor([t_start + 0.6 * span], dtype=torch.float64)
    robot = arm
    ids = list(_MARKER_IDS[:n_markers])
    marker_to_via = _marker_to_via(n_markers, ring=robot_name == "adam")
    K = camera_matrix_from_fov(image_size, horizontal_fov)
    via_pose_at, final_p, final_q, mapper = _draw_usable_scene(
        primitive, robot, ids, via_times, marker_to_via, K, image_size, marker_length, t_start, t_end, generator,
        _CAMERA_CLEARANCE if robot_name == "adam" else None,
    )
    return _Scene(primitive, fit_s, robot, ids, via_times, t_start, t_end, K, mapper, via_pose_at, final_p, final_q,
                  home)


def _robot_and_demonstration(tp, robot: str, urdf_path: str | None, demonstration: Any):
    """The arm of preset ``robot``, a demonstration in its reach and the joints it waits at.

    The iiwa and the Panda learn the shipped iiwa recording (the Panda placed as the demo places
    it); ADAM's right arm a reach generated from the demo's joint waypoints (forward kinematics).
    The robot waits at :data:`_HOME` (iiwa), else at the IK of the demonstration's first pose
    from the arm's rest posture (ADAM: the generated motion's first joints).
    """
    from torchpwlfd.robots import presets
    from torchpwlfd.sim import DEFAULT_DEMONSTRATION_CSV

    home = None
    if robot == "iiwa":
        arm = tp.robots.IIWA() if urdf_path is None else tp.robots.IIWA(urdf_path=urdf_path)
        home = torch.tensor(_HOME, dtype=torch.float64)
    elif robot == "panda":
        arm = tp.robots.panda(base_position=presets.PANDA_BASE_POSITION,
                              tool_quaternion=presets.PANDA_TOOL_QUATERNION, urdf_path=urdf_path)
    elif robot == "adam":
        # The tool frame turned so that its z axis points down at the middle of the generated
        # reach: the markers then lie flat under the camera, as in the iiwa scene.
        arm = tp.robots.adam(arm="right", urdf_path=urdf_path)
        middle = torch.tensor(presets.ADAM_JOINT_WAYPOINTS[1], dtype=torch.float64)
        _, hand_q = arm.forward_kinematics(middle)
        tool_down = torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=torch.float64)  # pi about x
        arm = tp.robots.adam(arm="right", urdf_path=urdf_path,
                             tool_quaternion=quaternion_multiply(quaternion_inverse(hand_q), tool_down))
        if demonstration is None:
            demonstration, q_demo = presets.adam_demonstration(arm)
            home = q_demo[0].clone()
    else:
        raise ValueError(f"robot must be one of {', '.join(tp.robots.PRESETS)}, got {robot!r}")
    if demonstration is None:
        demonstration = tp.data.load_pose_csv(DEFAULT_DEMONSTRATION_CSV)
    if home is None:
        ik = arm.inverse_kinematics(demonstration.position[:1], demonstration.quaternion[:1])
        if not ik.all_reachable:
            raise RuntimeError(f"the demonstration's first pose is out of the {robot}'s reach")
        home = ik.q[0].clone()
    return arm, demonstration, home


def _marker_to_via(n_markers: int, ring: bool = False) -> torch.Tensor:
    # The tool's z axis points into the marker: the via frame is the marker frame turned by
    # pi about x. The markers sit beside the path, alternately to either side (along the
    # marker's x axis), so that their images do not overlap. With ``ring`` (a short path, whose
    # via-points lie close together: ADAM) they sit on a circle around their via-points instead,
    # each in its own direction.
    marker_to_via = torch.eye(4, dtype=torch.float64).repeat(n_markers, 1, 1)
    marker_to_via[:, :3, :3] = torch.diag(torch.tensor([1.0, -1.0, -1.0], dtype=torch.float64))
    if ring:
        angle = 2 * math.pi * torch.arange(n_markers, dtype=torch.float64) / n_markers
        marker_to_via[:, 0, 3] = _MARKER_SIDE_OFFSET * torch.cos(angle)
        marker_to_via[:, 1, 3] = _MARKER_SIDE_OFFSET * torch.sin(angle)
    else:
        marker_to_via[:, 0, 3] = torch.tensor([(-1.0) ** i * _MARKER_SIDE_OFFSET for i in range(n_markers)],
                                              dtype=torch.float64)
    return marker_to_via


def _draw_usable_scene(primitive, robot, ids, via_times, marker_to_via, K, image_size, marker_length, t_start, t_end, generator,
                       camera_clearance=None):
    """Draw marker motions until one passes :func:`_scene_is_usable`; return it with its mapper."""
    from torchpwlfd.perception import MarkerViaPointMapper

    for attempt in range(_SCENE_ATTEMPTS):
        via_pose_at, final_p, final_q = moving_marker_scene(primitive, via_times, generator=generator)
        start_p, start_q = via_pose_at(t_start)
        camera_pose = _camera_above(torch.cat([start_p, final_p]).mean(0), camera_clearance)
        mapper = MarkerViaPointMapper(ids, via_times, camera_pose, marker_to_via)
        if _scene_is_usable(primitive, robot, mapper, K, image_size, marker_length, t_start, t_end,
                            [(start_p, start_q), (final_p, final_q)]):
            return via_pose_at, final_p, final_q, mapper
        logger.debug("scene %d rejected (markers overlap, leave the view or vias unreachable)", attempt)
    raise RuntimeError(f"no usable marker scene in {_SCENE_ATTEMPTS} draws; change seed or offsets")


def _camera_above(marker_centres: torch.Tensor, clearance: float | None = None) -> torch.Tensor:
    # Camera above the markers looking straight down: x_cam = -y_base, y_cam = -x_base.
    camera_pose = torch.eye(4, dtype=torch.float64)
    camera_pose[:3, :3] = torch.tensor([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]], dtype=torch.float64)
    height = _CAMERA_HEIGHT if clearance is None else float(marker_centres[2]) + clearance
    camera_pose[:3, 3] = torch.stack([marker_centres[0], marker_centres[1], torch.tensor(height, dtype=torch.float64)])
    return camera_pose


def _run_ticks(
    scene: _Scene,
    control_hz: float,
    duration: float | None,
    image_size: tuple[int, int],
    marker_length: float,
    noise_std: float,
    hide_marker: tuple[int, float, float] | None,
    glitch: tuple[int, float, int] | None,
    horizon_points: int,
    ik_iterations: int,
    generator: torch.Generator,
) -> _Run:
    """Tick the online loop on rendered camera images; collect its reports and the executed path."""
    from torchpwlfd.online import OnlineAdaptationLoop
    from torchpwlfd.perception import MarkerDetector

    t_start, t_end, K = scene.t_start, scene.t_end, scene.K
    detector = MarkerDetector(K, None, marker_length, adaptive_threshold_window=_THRESHOLD_WINDOW)
    loop = OnlineAdaptationLoop(
        scene.primitive, scene.robot, detector=detector, mapper=scene.mapper, time_range=(t_start, t_end),
        control_period=1.0 / control_hz, horizon_points=horizon_points, ik_iterations=ik_iterations,
    )
    dt = 1.0 / control_hz
    stop = t_end if duration is None else min(t_end, t_start + float(duration))
    n_ticks = int(math.floor((stop - t_start) / dt + 1e-9)) + 1
    reports, render_s = [], []
    exec_t: list[float] = []
    exec_q: list[torch.Tensor] = []
    joints = scene.home.clone()  # the robot waits at home before the start
    with _frozen_heap():
        tick = _tick_all(scene, loop, n_ticks, dt, control_hz, image_size, marker_length, noise_std, hide_marker,
                         glitch, generator, joints, reports, render_s, exec_t, exec_q)
    if exec_t[-1] < tick.t_next - 1e-9:
        exec_t.append(tick.t_next)
        exec_q.append(tick.q_next.clone())
    return _Run(reports, render_s, torch.tensor(exec_t, dtype=torch.float64), torch.stack(exec_q))


@contextlib.contextmanager
def _frozen_heap():
    """Collect once and freeze the heap built so far (``gc.freeze``) for the timed ticks, as a
    real-time Python loop would: the collector then only scans what the ticks allocate, not the
    model, the robot and the libraries loaded before (whose full collections take milliseconds). The
    collector stays on."""
    import gc

    gc.collect()
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()


def _tick_all(scene, loop, n_ticks, dt, control_hz, image_size, marker_length, noise_std, hide_marker, glitch,
              generator, joints, reports, render_s, exec_t, exec_q) -> Any:
    """The ticks of :func:`_run_ticks`: render the camera image, step the loop, record; returns the
    last tick's result."""
    from torchpwlfd.perception import render_markers

    t_start, K = scene.t_start, scene.K
    for k in range(n_ticks):
        t = t_start + k * dt
        marker_p, marker_q, visible = _observed_markers(scene, k, t, control_hz, image_size, marker_length, hide_marker, glitch)
        start = time.perf_counter()
        image = render_markers(
            (marker_p[visible], marker_q[visible]), K, image_size, marker_length,
            [i for i, v in zip(scene.ids, visible.tolist()) if v], noise_std=noise_std, generator=generator,
        )
        render_s.append(time.perf_counter() - start)
        tick = loop.step(t, image=image, current_joints=joints)
        reports.append(tick.report)
        if tick.report.events and logger.isEnabledFor(logging.DEBUG):
            logger.debug("t=%.3f s %s", t, [(e.kind, e.via_index, e.message) for e in tick.report.events])
        _append_executed(tick, t, exec_t, exec_q)
        joints = tick.q_next
    return tick


def _observed_markers(scene, k, t, control_hz, image_size, marker_length, hide_marker, glitch):
    """The markers' poses in the camera frame at tick ``k`` and which are visible, with the scripted
    occlusion and glitch applied."""
    n_markers = len(scene.ids)
    via_p, via_q = scene.via_pose_at(t)
    marker_p, marker_q = scene.mapper.marker_poses_in_camera(via_p, via_q)
    visible = torch.ones(n_markers, dtype=torch.bool)
    if hide_marker is not None and hide_marker[0] < n_markers and hide_marker[1] <= t - scene.t_start < hide_marker[2]:
        visible[hide_marker[0]] = False
    if glitch is not None and glitch[0] < n_markers:
        first = int(round(glitch[1] * control_hz))
        if first <= k < first + glitch[2]:
            # The marker shows up elsewhere (a second print of it held into the view).
            marker_p = marker_p.clone()
            marker_p[glitch[0]] = _free_spot(marker_p, scene.K, image_size, marker_length)
    return marker_p, marker_q, visible


def _append_executed(tick: Any, t: float, exec_t: list[float], exec_q: list[torch.Tensor]) -> None:
    # The executed path of this tick: the plan from now to the next tick, with the via
    # times in between (the plan's knots there are solved exactly).
    inside = (tick.horizon_t >= t - 1e-9) & (tick.horizon_t < tick.t_next - 1e-9)
    for time_knot, q_knot in zip(tick.horizon_t[inside].tolist(), tick.horizon_q[inside]):
        if not exec_t or time_knot > exec_t[-1] + 1e-9:
            exec_t.append(time_knot)
            exec_q.append(q_knot.clone())
