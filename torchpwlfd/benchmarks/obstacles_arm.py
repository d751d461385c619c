"""Whole-arm obstacle benchmark (part of ``torchpwlfd bench --only obstacles``).

Scenes, for the iiwa (its three joint demonstrations ``joint/iiwa/joint_gaussian_*.csv`` of ``$TORCHPWLFD_DATA``,
:mod:`torchpwlfd.benchmarks.recordings`,
at 100 Hz, learned with DTW) and the Panda (a smooth synthetic joint demonstration: a minimum-jerk
move of the arm reaching forward, swinging around its base): start and goal joints moved by up to
0.1 rad; one obstacle placed against a link of the obstacle-free adapted motion, a link in the
middle of the arm (not the base, not the tool links), at a random time in the middle half of the
motion, overlapping that link's capsule by 2-4 cm: in even scenes a box (a pillar: 3-5 cm square,
10-20 cm high, random yaw), in odd ones a sphere (radius 3-5 cm); scenes where the obstacle comes
within ``3 x clearance`` of the arm at a via-point or touches the tool links anywhere along the
obstacle-free motion are drawn again. Clearance 2 cm, 1000-point check grid.

Per robot: the collision rate of the plain (obstacle-free) adaptation, by the capsule model and
in PyBullet; the naive loop's solved rate and acceleration (:func:`naive_arm_loop`, the arm's
counterpart of the 2-D reference); solved rate, median / p99 time (one thread) and acceleration
ratio of :func:`torchpwlfd.obstacles.adapt_joint`; obstacle collisions of the solved scenes replayed in
PyBullet with the obstacle loaded (``check_in_pybullet(..., obstacles=[box or sphere])``, the
:mod:`torchpwlfd.obstacles` shape itself).
"""

from __future__ import annotations

import math
import statistics
import time
import warnings
from typing import Any

import torch

from torchpwlfd._validation import torch_threads
from torchpwlfd.obstacles.solver import _largest_acceleration

__all__ = ["run_arm_obstacle_benchmark", "format_arm_obstacles", "make_arm_scene", "robot_model", "tool_geometry",
           "bench_robot", "naive_arm_loop", "TOOL_LINKS", "MIDDLE_LINKS"]


# links the obstacle is placed against (the middle of the arm) and links it must not touch (the tool)
MIDDLE_LINKS = {"iiwa": ("lbr_iiwa_link_3", "lbr_iiwa_link_4", "lbr_iiwa_link_5"),
                "panda": ("panda_link3", "panda_link4", "panda_link5")}
TOOL_LINKS = {"iiwa": ("lbr_iiwa_link_7",),
              "panda": ("panda_link7", "panda_hand", "panda_leftfinger", "panda_rightfinger")}
CLEARANCE = 0.02  # m
N_GRID = 1000


def _panda_demo():
    """A minimum-jerk joint move over 10 s (200 samples) between two postures around the ready posture."""
    import torchpwlfd as tp
    from torchpwlfd.robots.presets import PANDA_REST

    rest = torch.tensor(PANDA_REST, dtype=torch.float64)
    # shoulder forward and elbow opened: the elbow links swing ~0.6 m around the base
    start = rest + torch.tensor([-0.9, 1.0, 0.0, 0.6, 0.0, 0.5, 0.0], dtype=torch.float64)
    goal = rest + torch.tensor([0.9, 1.2, 0.3, 0.9, 0.2, 0.4, 0.4], dtype=torch.float64)
    t = torch.linspace(0.0, 10.0, 200, dtype=torch.float64)
    s = t / 10.0
    blend = (10 * s**3 - 15 * s**4 + 6 * s**5).unsqueeze(-1)
    return tp.Demonstration(t, start + blend * (goal - start))


def robot_model(robot: str, quick: bool = False):
    """``(arm, fitted JointMovementPrimitive)`` for ``"iiwa"`` (None without the recordings) or ``"panda"``."""
    import torchpwlfd as tp

    if robot == "iiwa":
        from torchpwlfd.benchmarks.recordings import data_dir

        root = data_dir()
        files = [] if root is None else [root / "joint" / "iiwa" / f"joint_gaussian_{i}.csv" for i in ((1,) if quick else (1, 2, 3))]
        if not files or not all(f.is_file() for f in files):
            return None
        arm = tp.robots.IIWA()
        demos = [tp.data.load_joint_csv(f, rate_hz=100.0) for f in files]
    else:
        arm = tp.robots.panda()
        demos = [_panda_demo()]
    return arm, tp.JointMovementPrimitive(arm).fit(demos)


def _uniform(generator, low, high, shape=()):
    return low + (high - low) * torch.rand(shape, generator=generator, dtype=torch.float64)


def tool_geometry(robot: str, arm):
    """The capsules of the tool links (the obstacle must not touch them)."""
    from torchpwlfd.obstacles import LinkGeometry
    from torchpwlfd.obstacles.arm_distance import _default_geometry

    return LinkGeometry(*_subset(_default_geometry(arm), TOOL_LINKS[robot]))


def make_arm_scene(robot: str, arm, model, generator: torch.Generator, grid: torch.Tensor, tries: int = 50,
                   tool=None, kind: str = "box"):
    """One random scene (see the module docstring): ``(vias, obstacle, link)`` or None after ``tries``
    draws; ``tool``: :func:`tool_geometry` if already built; ``kind``: ``"box"`` (a pillar) or ``"sphere"``."""
    import torchpwlfd as tp
    from torchpwlfd.obstacles import Box, Sphere

    if kind not in ("box", "sphere"):
        raise ValueError(f"kind must be 'box' or 'sphere', got {kind!r}")
    from torchpwlfd.obstacles.arm_distance import ArmKinematics, _default_geometry, arm_signed_distances
    from torchpwlfd.orientation import quaternion_exp

    geometry = _default_geometry(arm)
    kin = ArmKinematics.of(arm, geometry, torch.float64, grid.device)
    tool = tool_geometry(robot, arm) if tool is None else tool
    lo, hi = model.time_range
    t_v = torch.tensor([lo, hi], dtype=torch.float64)
    mean = model.predict_derivative(t_v, 0)
    for _ in range(tries):
        y_v = (mean + _uniform(generator, -0.1, 0.1, mean.shape)).clamp(arm.joint_lower + 0.05, arm.joint_upper - 0.05)
        vias = tp.ViaPoints(t=t_v, y=y_v)
        q = model.adapt(vias)(grid)
        a, b, _, _ = kin.capsules(q)
        link = MIDDLE_LINKS[robot][int(torch.randint(len(MIDDLE_LINKS[robot]), (), generator=generator))]
        e = geometry.links.index(link)
        k = int(_uniform(generator, 0.25, 0.75) * (len(grid) - 1))
        centre = 0.5 * (a[k, e] + b[k, e])
        half = torch.stack([_uniform(generator, 0.015, 0.025), _uniform(generator, 0.015, 0.025), _uniform(generator, 0.05, 0.10)])
        yaw = float(_uniform(generator, -math.pi, math.pi))
        quaternion = quaternion_exp(torch.tensor([0.0, 0.0, yaw], dtype=torch.float64))
        # beside the link, horizontally, its face 2-4 cm inside the capsule
        direction = torch.tensor([math.cos(yaw + 1.0), math.sin(yaw + 1.0), 0.0], dtype=torch.float64)
        overlap = float(_uniform(generator, 0.02, 0.04))
        if kind == "box":
            obstacle = Box(half, centre + (float(geometry.radius[e]) + float(half[:2].min()) - overlap) * direction, quaternion)
        else:  # the same random numbers drawn; the radius from the pillar's first half-width
            radius = 2.0 * float(half[0])
            obstacle = Sphere(centre + (float(geometry.radius[e]) + radius - overlap) * direction, radius)
        at_vias, _ = arm_signed_distances(arm, y_v, [obstacle])
        at_tool, _ = arm_signed_distances(arm, q, [obstacle], tool)
        if float(at_vias.min()) > 3 * CLEARANCE and float(at_tool.min()) > CLEARANCE:
            return vias, obstacle, link
    return None


def _subset(geometry, links):
    keep = [i for i, name in enumerate(geometry.links) if name in links]
    index = torch.tensor(keep, dtype=torch.long)
    return [geometry.links[i] for i in keep], geometry.a[index], geometry.b[index], geometry.radius[index]


def _pybullet_collisions(arm, q: torch.Tensor, times: torch.Tensor, obstacle) -> int | None:
    """Obstacle collision events of ``q (T, J)`` replayed in PyBullet with ``obstacle`` (a 3-D
    :mod:`torchpwlfd.obstacles` shape) loaded; None without pybullet."""
    from torchpwlfd.sim import check_in_pybullet

    try:
        report = check_in_pybullet(arm, q, times=times, obstacles=[obstacle])
    except ImportError:
        return None
    return len(report.obstacle_collisions)


def _percentile(values: list[float], q: float) -> float | None:
    if not values:
        return None
    values = sorted(values)
    return values[min(len(values) - 1, max(0, math.ceil(q * len(values)) - 1))]


def naive_arm_loop(model, vias, obstacle, clearance: float, grid: torch.Tensor, rounds: int = 40, margin: float = 0.05):
    """The reference for the arm, as the 2-D one: at the deepest penetration of the arm's capsules
    into ``obstacle``, push the joints along the distance's joint gradient by the Newton step of its
    linearisation to ``clearance x (1 + margin)``, add those joints as a joint via-point, re-adapt;
    up to ``rounds`` times. Returns ``(q (T, J), solved, rounds used)``; a push outside the joint
    limits (the adaptation refuses the via-point) ends it unsolved."""
    import torchpwlfd as tp
    from torchpwlfd.obstacles.arm_distance import arm_signed_distances

    t_v, y_v = vias.t, vias.y
    adapted = model.adapt(vias)
    for used in range(rounds + 1):
        q = adapted(grid)
        phi, grad = arm_signed_distances(model.arm, q, [obstacle])  # (1, T), (1, T, J)
        i = int(phi[0].argmin())
        if float(phi[0, i]) >= clearance:
            return q, True, used
        if used == rounds or bool((t_v == grid[i]).any()):
            break  # out of rounds, or pushed here already: the re-adaptation cannot move it
        g = grad[0, i]
        pushed = q[i] + (clearance * (1 + margin) - phi[0, i]) * g / g.dot(g).clamp_min(1e-12)
        order = torch.argsort(torch.cat([t_v, grid[i:i + 1]]))
        t_v = torch.cat([t_v, grid[i:i + 1]])[order]
        y_v = torch.cat([y_v, pushed.unsqueeze(0)])[order]
        try:
            with warnings.catch_warnings():  # pushes close in time make the via Gram ill-conditioned: expected here
                warnings.simplefilter("ignore", UserWarning)
                adapted = model.adapt(tp.ViaPoints(t=t_v, y=y_v))
        except ValueError:
            break
    return q, False, used


def bench_robot(robot: str, n_scenes: int, seed: int = 0, quick: bool = False, replay: bool = True) -> dict[str, Any] | None:
    """Scenes of one robot (see the module docstring); None where the iiwa's recordings are absent."""
    from torchpwlfd.obstacles.arm_distance import arm_signed_distances

    built = robot_model(robot, quick)
    if built is None:
        return None
    arm, model = built
    grid = torch.linspace(*model.time_range, N_GRID, dtype=torch.float64)
    generator = torch.Generator().manual_seed(seed)
    tool = tool_geometry(robot, arm)
    rows = []
    for i in range(n_scenes):
        scene = make_arm_scene(robot, arm, model, generator, grid, tool=tool, kind="sphere" if i % 2 else "box")
        if scene is None:
            continue
        vias, obstacle, link = scene
        plain = model.adapt(vias)
        plain_q = plain(grid)
        plain_phi, _ = arm_signed_distances(arm, plain_q, [obstacle])
        begin = time.perf_counter()
        naive_q, naive_solved, _ = naive_arm_loop(model, vias, obstacle, CLEARANCE, grid)
        naive_s = time.perf_counter() - begin
        begin = time.perf_counter()
        result = model.adapt(vias, obstacles=[obstacle], clearance=CLEARANCE, t=grid, on_failure="flag")
        q = result(grid)
        elapsed = time.perf_counter() - begin
        solved = bool(result.report.solved)
        row = dict(link=link, kind=type(obstacle).__name__.lower(), plain_collides=bool(plain_phi.min() < 0), solved=solved,
                   time_s=elapsed, naive_solved=naive_solved, naive_time_s=naive_s,
                   naive_accel_ratio=float(_largest_acceleration(naive_q[None]) / _largest_acceleration(plain_q[None])),
                   accel_ratio=float(result.report.max_acceleration_ratio),
                   min_clearance=float(result.report.min_clearance), via_error=float((result(vias.t) - vias.y).abs().max()))
        if replay:
            row["plain_sim_collisions"] = _pybullet_collisions(arm, plain_q, grid, obstacle)
            row["sim_collisions"] = _pybullet_collisions(arm, q, grid, obstacle) if solved else None
        rows.append(row)
    return _summarise(rows)


def _summarise(rows: list[dict]) -> dict[str, Any]:
    n = len(rows)
    solved = [r for r in rows if r["solved"]]
    times = [r["time_s"] for r in rows]
    sim_plain = [r.get("plain_sim_collisions") for r in rows if r.get("plain_sim_collisions") is not None]
    sim_ours = [r.get("sim_collisions") for r in solved if r.get("sim_collisions") is not None]
    return dict(
        scenes=n, sphere_scenes=sum(r.get("kind") == "sphere" for r in rows),
        plain_collision_percent=100.0 * sum(r["plain_collides"] for r in rows) / max(n, 1),
        plain_sim_collision_percent=(100.0 * sum(c > 0 for c in sim_plain) / len(sim_plain)) if sim_plain else None,
        solved_percent=100.0 * len(solved) / max(n, 1),
        median_s=statistics.median(times) if times else None,
        p99_s=_percentile(times, 0.99),
        accel_ratio_max=max((r["accel_ratio"] for r in solved), default=None),
        via_error_max=max((r["via_error"] for r in rows), default=None),
        naive_solved_percent=100.0 * sum(r["naive_solved"] for r in rows) / max(n, 1),
        naive_median_s=statistics.median(r["naive_time_s"] for r in rows) if rows else None,
        naive_accel_ratio_max=max((r["naive_accel_ratio"] for r in rows if r["naive_solved"]), default=None),
        replayed=len(sim_ours),
        replayed_with_collision=sum(c > 0 for c in sim_ours),
    )


def run_arm_obstacle_benchmark(quick: bool = False) -> dict[str, Any]:
    """Both robots; ``quick``: 3 scenes each (one iiwa demonstration), else 20."""
    n = 3 if quick else 20
    with torch_threads(1):
        return {"clearance_m": CLEARANCE, "iiwa": bench_robot("iiwa", n, seed=1, quick=quick),
                "panda": bench_robot("panda", n, seed=2, quick=quick)}


def _ms(x: float | None) -> str:
    return "n/a" if x is None else f"{1e3 * x:.1f} ms"


def format_arm_obstacles(result: dict[str, Any]) -> list[str]:
    """Lines of the readable report."""
    lines = [f"  whole arm (joint-space primitive, a pillar or a sphere against a middle link, clearance {100 * result['clearance_m']:.0f} cm):"]
    for robot in ("iiwa", "panda"):
        r = result.get(robot)
        if r is None:
            lines.append(f"    {robot:5s} skipped (no recordings: set $TORCHPWLFD_DATA)")
            continue
        sim = "n/a" if r["plain_sim_collision_percent"] is None else f"{r['plain_sim_collision_percent']:.0f} %"
        accel = "n/a" if r["accel_ratio_max"] is None else f"x{r['accel_ratio_max']:.2f}"
        lines.append(f"    {robot:5s} {r['scenes']} scenes ({r.get('sphere_scenes', 0)} with a sphere): plain collides {r['plain_collision_percent']:.0f} % (PyBullet {sim}); "
                     f"naive loop solved {r['naive_solved_percent']:.0f} % (median {_ms(r['naive_median_s'])}, accel <= "
                     f"{'n/a' if r['naive_accel_ratio_max'] is None else format(r['naive_accel_ratio_max'], '.2f')}); "
                     f"ours solved {r['solved_percent']:.0f} %, median {_ms(r['median_s'])}, p99 {_ms(r['p99_s'])}, "
                     f"accel <= {accel}, via error <= {r['via_error_max']:.1e} rad; PyBullet replay: "
                     f"{r['replayed_with_collision']}/{r['replayed']} solved scenes collide")
    return lines
