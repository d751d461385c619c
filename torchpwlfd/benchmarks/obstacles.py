"""Obstacle benchmark behind ``torchpwlfd bench --only obstacles``.

Scenes (2-D): every LASA shape (30), its first demonstration learned, start and goal moved by
up to 10 % of the shape's extent; ``n_obstacles`` circles of radius 4-10 % of the extent centred
on points of the obstacle-free adapted path, none within ``radius + 3 x clearance`` of a
via-point; clearance 2 % of the extent; a 1000-point check grid. Three methods on the same scenes:

- ``plain``: the obstacle-free adaptation (how often it collides);
- ``naive``: a value via-point pushed out of the deepest penetration, re-adapt, up to 40 rounds;
- ``ours``: :func:`torchpwlfd.obstacles.adapt`.

Per method: solved % (clear on the grid), median and p99 time per scene (one thread), the
largest acceleration over the obstacle-free path's (median and worst over solved scenes).
Batched: 256 scenes of one shape in one call against a loop over them. 3-D: the iiwa pose
demonstrations (``iiwa/obstacle_*.csv`` of the recordings folder ``$TORCHPWLFD_DATA``, see
:mod:`torchpwlfd.benchmarks.recordings`; skipped without it) with boxes and spheres on the tool path.

The 2-D scenes, the naive baseline and the batched run live in
:mod:`torchpwlfd.benchmarks.obstacles_2d` (re-exported here); the 3-D pose part is below.
"""

from __future__ import annotations

import logging
import math
import time
from pathlib import Path
from typing import Any

import torch

from torchpwlfd._validation import torch_threads
from torchpwlfd.benchmarks.obstacles_2d import _percentile, _summarise, bench_2d, bench_batched, lasa_model, make_scene, naive_loop

logger = logging.getLogger(__name__)

__all__ = ["run_obstacle_benchmark", "format_obstacles", "make_scene", "naive_loop", "lasa_model"]


#: Where the iiwa's base goes for the ``obstacle_*.csv`` recordings (m): they were made on a
#: larger iiwa, and from the origin the pybullet_data iiwa reaches none of their poses; from here
#: every recorded pose is reachable with every joint 11-79 % into its range.
POSE_BASE_POSITION = (0.25, -0.08, 0.0)


def _draw_obstacle(kind: str, pos, pv, extent: float, clearance: float, g, below: bool):
    """One box or sphere of size 4-10 % of ``extent`` centred on a point of the tool path ``pos (T, 3)``
    at least ``sqrt(3) size + 3 clearance`` from every via-position (None where no point is that far)."""
    from torchpwlfd.obstacles import Box, Sphere

    size = (0.04 + 0.06 * float(torch.rand((), generator=g))) * extent
    far = ((pos.unsqueeze(1) - pv.position.unsqueeze(0)).norm(dim=-1) > math.sqrt(3) * size + 3 * clearance).all(-1)
    cand = torch.nonzero(far).reshape(-1)
    if cand.numel() == 0:
        return None
    centre = pos[cand[int(torch.randint(cand.numel(), (), generator=g))]].clone()
    if kind == "sphere":
        if below:
            centre[2] -= 0.75 * size
        return Sphere(centre, size)
    q = torch.randn(4, generator=g, dtype=torch.float64)
    box = Box(torch.full((3,), size, dtype=torch.float64), centre, q / q.norm())
    if below:  # the box's highest point is sum_j |R_zj| h_j above its centre
        centre[2] -= float((box.rotation[2].abs() * box.half_extents).sum()) - 0.25 * size
        box = Box(box.half_extents, centre, q / q.norm())
    return box


def _pose_scene(model, demo, grid, extent, clearance, g, below: bool = False, keep_clear=None, tries: int = 30):
    """Via-poses (start and goal moved) and a box and a sphere on the adapted tool path, none
    within ``sqrt(3) size + 3 clearance`` of a via-point; ``below``: each lowered until only its
    top quarter (``size / 4`` in the box's case, over its highest point) stands above the path
    point, an obstacle reaching up into the path from below. ``keep_clear(pv)``: a test
    ``obstacle -> bool`` for these via-poses (see :func:`_arm_keeps_clear`); each obstacle is drawn
    again, up to ``tries`` times, until it passes (left out if none does). Without it the draws,
    and so the scenes of a seed, are those of the tool-point settings."""
    import torchpwlfd as tp

    lo, hi = model.time_range
    offsets = (torch.rand((2, 3), generator=g, dtype=torch.float64) * 2 - 1) * 0.1 * extent
    pv = tp.PoseViaPoints(t=torch.tensor([lo, hi], dtype=torch.float64),
                          position=torch.stack([demo.position[0], demo.position[-1]]) + offsets,
                          quaternion=torch.stack([demo.quaternion[0], demo.quaternion[-1]]))
    pos, _ = model.adapt(pv)(grid)
    accept = None if keep_clear is None else keep_clear(pv)
    obstacles = []
    for kind in ("box", "sphere"):
        for _ in range(1 if accept is None else tries):
            obstacle = _draw_obstacle(kind, pos, pv, extent, clearance, g, below)
            if obstacle is None or accept is None or accept(obstacle):
                break
            obstacle = None
        if obstacle is not None:
            obstacles.append(obstacle)
    return pv, obstacles


def tool_link_reach(arm, n_directions: int = 200) -> float:
    """How far (m) the collision geometry of the arm's tool link reaches from the tool point: the
    largest support distance ``h(u) = max_{x in link} u . (x - tool point)`` over ``n_directions``
    Fibonacci directions, each measured in PyBullet as the distance from the link to a small
    probe sphere 1 m away along ``u`` (the link's convex hull as Bullet sees it). A tool-point
    clearance below this lets the link itself touch an obstacle the point avoids."""
    from torchpwlfd._c_output import _import_pybullet_quietly

    _import_pybullet_quietly()
    import pybullet as p

    client = p.connect(p.DIRECT)
    try:
        body = p.loadURDF(arm.urdf_path, useFixedBase=True, physicsClientId=client)
        link = next(j for j in range(p.getNumJoints(body, physicsClientId=client))
                    if p.getJointInfo(body, j, physicsClientId=client)[12].decode() == arm.end_effector_link)
        state = p.getLinkState(body, link, computeForwardKinematics=True, physicsClientId=client)
        tool, _ = p.multiplyTransforms(state[4], state[5], arm.tool_position.tolist(), arm.tool_quaternion.tolist())
        probe_radius, distance = 1e-3, 1.0
        probe = p.createMultiBody(0, p.createCollisionShape(p.GEOM_SPHERE, radius=probe_radius, physicsClientId=client),
                                  physicsClientId=client)
        k = torch.arange(n_directions, dtype=torch.float64) + 0.5
        z = 1 - 2 * k / n_directions
        angle = math.pi * (1 + math.sqrt(5)) * k
        directions = torch.stack([(1 - z * z).sqrt() * angle.cos(), (1 - z * z).sqrt() * angle.sin(), z], -1)
        reach = 0.0
        for u in directions.tolist():
            at = [tool[i] + distance * u[i] for i in range(3)]
            p.resetBasePositionAndOrientation(probe, at, [0, 0, 0, 1], physicsClientId=client)
            points = p.getClosestPoints(body, probe, 2 * distance, linkIndexA=link, physicsClientId=client)
            if points:
                reach = max(reach, distance - probe_radius - min(point[8] for point in points))
        return reach
    finally:
        p.disconnect(client)


#: samples of the IK'd pose recording the joint-space primitive learns from (evenly spaced, both
#: ends kept): the recordings have ~1300, and a third of them keeps the fit under a second here
JOINT_DEMO_SAMPLES = 450


def _joint_model(arm, demo, n_samples: int = JOINT_DEMO_SAMPLES):
    """The pose demonstration as a joint demonstration: the IK of every recorded pose (one call,
    continuous along the recording), a :class:`~torchpwlfd.JointMovementPrimitive` learned from
    ``n_samples`` of them. Returns ``(model, fraction of the recorded poses the IK reached)``."""
    import torchpwlfd as tp

    ik = arm.inverse_kinematics(demo.position, demo.quaternion, times=demo.t)
    n = demo.t.shape[0]
    index = torch.linspace(0, n - 1, min(n_samples, n), dtype=torch.float64, device=demo.t.device).round().long()
    model = tp.JointMovementPrimitive(arm).fit([tp.Demonstration(demo.t[index], ik.q[index])])
    return model, float(ik.reachable.double().mean())


def _arm_keeps_clear(joint_model, clearance: float):
    """``pv -> (obstacle -> bool)``: the arm at the via-poses (the IK solutions the whole-arm route
    meets, those of the obstacle-free joint adaptation) more than ``3 x clearance`` from the
    obstacle, the whole-arm counterpart of the scenes' ``3 x clearance`` from a via-point."""
    from torchpwlfd.obstacles.arm_distance import arm_signed_distances

    def for_vias(pv):
        via_joints = joint_model.adapt(pv).via_joints

        def accept(obstacle) -> bool:
            phi, _ = arm_signed_distances(joint_model.arm, via_joints, [obstacle])
            return bool(phi.min() > 3 * clearance)

        return accept

    return for_vias


def _via_errors(position, quaternion, pv) -> dict[str, float]:
    """Largest distance (m) and geodesic angle (rad) between the poses at ``pv.t`` and the via-poses."""
    from torchpwlfd.orientation import geodesic_distance

    return dict(via_error_m=float((position - pv.position).norm(dim=-1).max()),
                via_error_rad=float(geodesic_distance(quaternion, pv.quaternion).max()))


def _tool_route(model, pv, obstacles, clearance: float, grid):
    """``adapt_pose`` (tool-point clearance): ``(row, result)``, None where a via-point is within the clearance."""
    from torchpwlfd.obstacles import adapt_pose

    begin = time.perf_counter()
    try:
        result = adapt_pose(model, pv, obstacles, clearance, t=grid, on_failure="flag")
    except ValueError:  # a via-point within the (larger) clearance of an obstacle: no scene
        return None
    result(grid)
    row = dict(solved=bool(result.report.solved), time_s=time.perf_counter() - begin,
               accel_ratio=float(result.report.max_acceleration_ratio), deviation=0.0,
               iterations=int(result.report.iterations), **_via_errors(*result(pv.t), pv))
    return row, result


def _arm_route(joint_model, pv, obstacles, clearance: float, grid):
    """The joint-space primitive adapted to the via-poses with every link ``clearance`` away:
    ``(row, joints (T, J) on grid)``, None where the arm at a via-pose is within the clearance."""
    begin = time.perf_counter()
    try:
        result = joint_model.adapt(pv, obstacles=obstacles, clearance=clearance, t=grid, on_failure="flag")
    except ValueError:  # the arm at a via-pose inside an obstacle or within the clearance
        return None
    q = result(grid)
    row = dict(solved=bool(result.report.solved), time_s=time.perf_counter() - begin,
               accel_ratio=float(result.report.max_acceleration_ratio), deviation=0.0,
               min_clearance=float(result.report.min_clearance), iterations=int(result.report.iterations),
               **_via_errors(*result.pose(pv.t), pv))
    return row, q


def _replay_row(arm, report, reachable: float) -> dict[str, Any]:
    """What one PyBullet replay says about the obstacles: tool link and other links apart."""
    tool_hits = [c for c in report.obstacle_collisions if c.link == arm.end_effector_link]
    return dict(collided=bool(report.obstacle_collisions), tool_link_collided=bool(tool_hits),
                other_links_collided=len(tool_hits) < len(report.obstacle_collisions),
                tool_link_min_distance=min(d.tool_link_min_distance for d in report.obstacle_distances),
                other_links_min_distance=min(d.other_links_min_distance for d in report.obstacle_distances),
                reachable=reachable, tracking=report.max_position_error_m,
                links=sorted({c.link for c in report.obstacle_collisions}))


def _replay(arm, results: list[tuple], grid: torch.Tensor, every: int) -> list[dict[str, Any]]:
    """IK (one batched call) of every solved result on every ``every``-th grid point, each
    replayed in PyBullet with its obstacles loaded: collisions of the tool's link and of the others."""
    import torchpwlfd as tp
    from torchpwlfd._c_output import _c_output_discarded

    if not results:
        return []
    t = grid[::every]
    poses = [result(t) for result, _ in results]
    position, quaternion = torch.stack([pp for pp, _ in poses]), torch.stack([qq for _, qq in poses])
    ik = arm.inverse_kinematics(position, quaternion, times=t)
    rows = []
    for b, (_, obstacles) in enumerate(results):
        with _c_output_discarded():
            report = tp.sim.check_in_pybullet(arm, ik.q[b], position=position[b], quaternion=quaternion[b],
                                              times=t - t[0], obstacles=obstacles)
        rows.append(_replay_row(arm, report, float(ik.reachable[b].double().mean())))
    return rows


def _replay_joints(arm, q: torch.Tensor, grid: torch.Tensor, every: int, obstacles) -> dict[str, Any]:
    """The whole-arm result's joints ``q (T, J)`` on every ``every``-th grid point replayed in
    PyBullet with the obstacles loaded (no IK: the joints are the result; reachable = 1)."""
    import torchpwlfd as tp
    from torchpwlfd._c_output import _c_output_discarded

    t = grid[::every]
    with _c_output_discarded():
        report = tp.sim.check_in_pybullet(arm, q[::every], times=t - t[0], obstacles=obstacles)
    return _replay_row(arm, report, 1.0)


def _replay_summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Collision rates over the replays; ``reachable_*`` over those whose every pose IK reached
    (an unreachable pose leaves the arm off the adapted path, so its collisions are not the path's)."""
    n = len(rows)
    reachable = [r for r in rows if r["reachable"] == 1.0]

    def percent(key: str, among: list[dict[str, Any]] = rows) -> float | None:
        return 100.0 * sum(r[key] for r in among) / len(among) if among else None

    return dict(replayed=n, fully_reachable=len(reachable), reachable_collision_percent=percent("collided", reachable),
                reachable_other_links_collision_percent=percent("other_links_collided", reachable),
                collision_percent=percent("collided"), tool_link_collision_percent=percent("tool_link_collided"),
                other_links_collision_percent=percent("other_links_collided"),
                tool_link_min_distance_m=min((r["tool_link_min_distance"] for r in rows), default=None),
                other_links_min_distance_m=min((r["other_links_min_distance"] for r in rows), default=None),
                ik_reachable_min=min((r["reachable"] for r in rows), default=None),
                tracking_max_m=max((r["tracking"] for r in rows), default=None),
                colliding_links=sorted({link for r in rows for link in r["links"]}))


#: the settings of :func:`bench_pose` in order; the whole-arm route runs on the first and the last
POSE_SETTINGS = ("tool_point", "tool_link", "tool_link_below", "arm_clear")


def _pose_demos(arm, paths, whole_arm: bool) -> list[dict[str, Any]]:
    """Per recording: the demonstration, its pose primitive, the 1000-point grid, the extent and
    (``whole_arm``) the joint-space primitive learned from its IK (:func:`_joint_model`)."""
    import torchpwlfd as tp

    demos = []
    for path in paths:
        demo = tp.data.load_pose_csv(path)
        model = tp.PoseMovementPrimitive().fit([demo])
        grid = torch.linspace(*model.time_range, 1000, dtype=torch.float64)
        extent = float((demo.position.amax(0) - demo.position.amin(0)).norm())
        joint_model, ik_reached = _joint_model(arm, demo) if whole_arm else (None, None)
        demos.append(dict(demo=demo, model=model, grid=grid, extent=extent, joint_model=joint_model,
                          ik_reached=ik_reached))
    return demos


def _route_summary(rows: list[dict], replays: list[dict] | None) -> dict[str, Any]:
    out = {**_summarise(rows), "via_error_max_m": max((r["via_error_m"] for r in rows), default=None),
           "via_error_max_rad": max((r["via_error_rad"] for r in rows), default=None)}
    if rows:  # over every attempt of the arm's ladder (see torchpwlfd.obstacles.arm)
        out["iterations_median"] = _percentile([r["iterations"] for r in rows], 0.5)
    if rows and "min_clearance" in rows[0]:
        out["min_clearance_min_m"] = min((r["min_clearance"] for r in rows if r["solved"]), default=None)
    if replays is not None:
        out["pybullet"] = _replay_summary(replays)
    return out


def _pose_setting(arm, demos, setting: str, reach: float, n_scenes: int, seed: int, replay: bool, every: int,
                  whole_arm: bool) -> dict[str, Any]:
    """One setting of :func:`bench_pose`: its scenes, the tool-point route on each (and the whole-arm
    route on the same scenes where ``whole_arm`` and the setting is ``tool_point`` or ``arm_clear``)."""
    g = torch.Generator().manual_seed(seed)
    arm_too = whole_arm and setting in ("tool_point", "arm_clear")
    rows, replays = {"tool": [], "arm": []}, {"tool": [], "arm": []}
    skipped = blocked = 0
    for d in demos:
        clearance = 0.02 * d["extent"] + (reach if setting in ("tool_link", "tool_link_below") else 0.0)
        keep_clear = _arm_keeps_clear(d["joint_model"], clearance) if setting == "arm_clear" else None
        solved = []
        for _ in range(n_scenes):
            pv, obstacles = _pose_scene(d["model"], d["demo"], d["grid"], d["extent"], clearance, g,
                                        below=setting == "tool_link_below", keep_clear=keep_clear)
            tool = _tool_route(d["model"], pv, obstacles, clearance, d["grid"]) if len(obstacles) == 2 else None
            if tool is None:  # no room for a box and a sphere that far from the via-points
                skipped += 1
                continue
            rows["tool"].append(tool[0])
            if tool[0]["solved"]:
                solved.append((tool[1], obstacles))
            arm_result = _arm_route(d["joint_model"], pv, obstacles, clearance, d["grid"]) if arm_too else None
            if arm_too and arm_result is None:
                blocked += 1
            if arm_result is not None:
                rows["arm"].append(arm_result[0])
                if replay and arm_result[0]["solved"]:
                    replays["arm"].append(_replay_joints(arm, arm_result[1], d["grid"], every, obstacles))
        if replay:
            replays["tool"] += _replay(arm, solved, d["grid"], every)
    out = {**_route_summary(rows["tool"], replays["tool"] if replay else None), "skipped_scenes": skipped,
           "clearance": "2 % of the extent" + (" + tool link reach" if setting in ("tool_link", "tool_link_below") else "")}
    if arm_too:
        out["whole_arm"] = {**_route_summary(rows["arm"], replays["arm"] if replay else None),
                            "blocked_at_via_scenes": blocked}
    return out


def bench_pose(n_scenes_per_demo: int = 20, seed: int = 3, replay: bool = True, replay_every: int = 5,
               whole_arm: bool = True) -> dict[str, Any] | None:
    """iiwa pose demonstrations with a box and a sphere on the adapted tool path.

    Four settings, each on its own scenes (:data:`POSE_SETTINGS`): ``tool_point`` (clearance 2 %
    of the extent, kept by the tool point only), ``tool_link`` (:func:`tool_link_reach` of the
    iiwa's last link plus 2 % of the extent, so that link keeps 2 % too), ``tool_link_below``
    (that clearance, the obstacles lowered to reach up into the path from below, see
    :func:`_pose_scene`) and ``arm_clear`` (clearance 2 %, each obstacle drawn again until the arm
    at the via-poses is more than 3 clearances from it, :func:`_arm_keeps_clear`: obstacles on
    the tool path leave the arm at a via-pose inside them in most ``tool_point`` scenes).

    Two routes: the tool point (``adapt_pose`` of the pose primitive; its IK replayed) on every
    setting, and, with ``whole_arm``, the whole arm on the ``tool_point`` and ``arm_clear`` scenes:
    the recording turned into joints by the arm's IK, a joint-space primitive learned from them
    (:func:`_joint_model`), adapted to the same via-poses with every link of the arm keeping the
    clearance (``JointMovementPrimitive.adapt(pv, obstacles=..., clearance=...)``); its joints
    replayed directly. With ``replay``, every solved result (on every ``replay_every``-th point of
    the 1000-point grid) is replayed in PyBullet with the obstacles loaded
    (``check_in_pybullet(..., obstacles=...)``), the iiwa's base at :data:`POSE_BASE_POSITION`;
    collisions of the tool's link and of the other links are counted apart.
    """
    import torchpwlfd as tp

    from torchpwlfd.benchmarks.recordings import data_dir

    root = data_dir()
    paths = sorted((root / "iiwa").glob("obstacle_*.csv")) if root is not None and (root / "iiwa").is_dir() else []
    if not paths:
        return None
    arm = tp.robots.IIWA(base_position=POSE_BASE_POSITION)
    reach = tool_link_reach(arm)
    demos = _pose_demos(arm, paths, whole_arm)
    out: dict[str, Any] = {"tool_link_reach_m": reach, "base_position_m": list(POSE_BASE_POSITION)}
    if whole_arm:
        out["joint_demo_ik_reached_min"] = min(d["ik_reached"] for d in demos)
    for setting in POSE_SETTINGS if whole_arm else POSE_SETTINGS[:-1]:  # arm_clear's scenes need the joint model
        out[setting] = _pose_setting(arm, demos, setting, reach, n_scenes_per_demo, seed, replay, replay_every, whole_arm)
    # the earlier flat keys (the tool-point setting), for format_obstacles and older readers
    out.update({k: v for k, v in out["tool_point"].items() if k not in ("clearance", "skipped_scenes", "whole_arm")})
    return out


def run_obstacle_benchmark(quick: bool = False) -> dict[str, Any]:
    """Every section above; ``quick``: 3 shapes, 2 scenes each, 32 batched scenes."""
    from torchpwlfd.data.loaders import lasa_shapes

    shapes = list(lasa_shapes())
    if quick:
        shapes = shapes[:3]
    per_shape = 2 if quick else 4
    with torch_threads(1):
        models = {}
        for shape in shapes:
            models[shape] = lasa_model(shape)
        out: dict[str, Any] = {"shapes": len(shapes), "scenes_per_shape": per_shape, "torch_threads": 1}
        out["three_obstacles"] = bench_2d(3, shapes, per_shape, models=models)
        out["five_obstacles"] = bench_2d(5, shapes, per_shape, models=models)
        out["batched"] = bench_batched(shapes[0] if quick else "Sshape", 32 if quick else 256, models=models,
                                       repeats=1 if quick else 3)
        out["pose_3d"] = bench_pose(2 if quick else 20)
    return out


def _ms(x: float | None) -> str:
    return "n/a" if x is None else f"{1e3 * x:.2f} ms"


def format_obstacles(result: dict[str, Any]) -> list[str]:
    """Lines of the readable report."""
    lines = ["", f"obstacles ({result['shapes']} LASA shapes x {result['scenes_per_shape']} scenes, T = 1000, one thread):"]
    for key, label in (("three_obstacles", "3 obstacles"), ("five_obstacles", "5 obstacles")):
        lines.append(f"  {label}:")
        for name, r in result[key].items():
            acc = "" if r["accel_ratio_max"] is None else f", accel x{r['accel_ratio_median']:.2f} median / x{r['accel_ratio_max']:.1f} max"
            lines.append(f"    {name:6s} solved {r['solved_percent']:5.1f} %  median {_ms(r['median_s'])}  p99 {_ms(r['p99_s'])}{acc}")
    b = result["batched"]
    lines.append(f"  batched {b['scenes']} scenes: {_ms(b['batched_s'])} vs loop {_ms(b['loop_s'])} (x{b['speedup']:.1f},"
                 f" medians of {b.get('repeats', 1)}),"
                 f" solved {b['batched_solved_percent']:.1f} %, max difference {b['max_difference']:.1e}")
    p = result.get("pose_3d")
    if p is not None:
        lines.append(f"  3-D iiwa pose, box + sphere: solved {p['solved_percent']:.1f} % of {p['scenes']}, median {_ms(p['median_s'])},"
                     f" p99 {_ms(p['p99_s'])}")
        lines += _format_pose_replays(p)
    return lines


def _format_replay(b: dict[str, Any]) -> str:
    return (f"PyBullet replay of {b['replayed']}: collisions {b['collision_percent']:.0f} % (tool link {b['tool_link_collision_percent']:.0f} %,"
            f" other links {b['other_links_collision_percent']:.0f} %), closest tool link {1e3 * b['tool_link_min_distance_m']:.1f} mm,"
            f" other links {1e3 * b['other_links_min_distance_m']:.1f} mm")


def _format_pose_replays(p: dict[str, Any]) -> list[str]:
    """The PyBullet replay lines of :func:`bench_pose`: per setting that was replayed the tool-point
    route, and the whole-arm route where it ran on that setting's scenes."""
    lines = []
    for setting in POSE_SETTINGS:
        r = p.get(setting, {})
        b = r.get("pybullet")
        if b and b["replayed"]:
            lines.append(f"    {setting:15s} ({r['clearance']}): tool point solved {r['solved_percent']:5.1f} % of {r['scenes']}; "
                         + _format_replay(b)
                         + (f"; IK-reachable {b['fully_reachable']}: collisions {b['reachable_collision_percent']:.0f} %"
                            if b.get("fully_reachable") else ""))
        a = r.get("whole_arm")
        if a is None:
            continue
        line = (f"    {'':15s} whole arm, same scenes: {a['blocked_at_via_scenes']} with the arm at a via-pose within the clearance"
                f" (raise); solved {a['solved_percent']:5.1f} % of {a['scenes']}")
        if a["scenes"]:
            line += (f", median {_ms(a['median_s'])}, p99 {_ms(a['p99_s'])}, iterations {a['iterations_median']:.0f} median /"
                     f" {a['iterations_max']} max, via error <= {a['via_error_max_m']:.1e} m / {a['via_error_max_rad']:.1e} rad")
        if a.get("pybullet") and a["pybullet"]["replayed"]:
            line += "; " + _format_replay(a["pybullet"])
        lines.append(line)
    return lines


def save_figure(path: str | Path, shape: str = "Sshape", n_obstacles: int = 3, seed: int = 11) -> Path:
    """The README figure: a 2-D benchmark scene with the learned motion, the plain adaptation
    through the obstacles and the obstacle-aware one around them
    (:func:`torchpwlfd.benchmarks.obstacles_figure.scene_figure`, matplotlib without pyplot)."""
    from torchpwlfd.benchmarks.obstacles_figure import scene_figure
    from torchpwlfd.obstacles import adapt

    model, demo = lasa_model(shape)
    grid = torch.linspace(float(demo.t[0]), float(demo.t[-1]), 1000, dtype=demo.t.dtype)
    vias, obstacles, clearance, _ = make_scene(model, demo, n_obstacles, torch.Generator().manual_seed(seed), grid=grid)
    result = adapt(model, vias, obstacles, clearance, t=grid)
    paths = (model.predict(grid)[0], result.base(grid), result(grid))
    path = Path(path)
    scene_figure(paths, vias.y, obstacles, clearance, result.report, shape).savefig(path)
    return path
