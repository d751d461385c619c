"""Latency beside concurrent work, whatever the torch thread setting (``torchpwlfd bench --only threads``).

Each latency path runs in three modes, in alternating blocks of calls (every mode sees the same
phases of the machine) while another *process* does real work beside it (a two-thread torch
loop of 300 x 300 float64 solves and products: a pure-Python busy loop does not show the
effect):

- ``default``: torch's default thread count, the library's latency scope on (what a user gets);
- ``scope_off``: torch's default thread count, the scope off (the behaviour before the scope);
- ``one_thread``: ``torch.set_num_threads(1)`` (the README's figures).

Reported: p50 / p99 per mode and the ratios to one thread (target <= 2 for ``default``).
Paths: ``model.adapt(vias)(t)`` (2-D LASA, `T = 1000`, `M = 3`, via values moving), the same
with new via times every call, ``Adapter.update``, the first adapt on a new grid, a joint-space
via-pose adaptation of the iiwa, IK of a 15-pose horizon and one online tick (the last three need
``pybullet_data`` for the iiwa's URDF).
"""

from __future__ import annotations

from dataclasses import dataclass

import math
import statistics
import subprocess
import sys
import time
from typing import Any, Callable

import torch

from torchpwlfd._threads import latency_single_thread
from torchpwlfd._validation import torch_threads

__all__ = ["run_thread_benchmark", "format_threads"]

MODES = ("default", "scope_off", "one_thread")

_LOAD = r"""
import torch
torch.set_num_threads(2)
g = torch.Generator().manual_seed(0)
a = torch.randn(300, 300, dtype=torch.float64, generator=g)
a = a @ a.T + 300 * torch.eye(300, dtype=torch.float64)
b = torch.randn(300, 8, dtype=torch.float64, generator=g)
while True:
    x = torch.linalg.solve(a, b)
    c = a @ a
"""


def _in_mode(call: Callable[[], Any], mode: str) -> Callable[[], Any]:
    """``call`` run in one of :data:`MODES` (the process keeps torch's default threads)."""
    if mode == "one_thread":
        def one() -> Any:
            with torch_threads(1):
                return call()
        return one
    if mode == "scope_off":
        def off() -> Any:
            before = latency_single_thread(False)
            try:
                return call()
            finally:
                latency_single_thread(before.enabled)
        return off
    return call


def _blocks(call: Callable[[], Any], repeats: int, block: int) -> dict[str, dict[str, float]]:
    """p50 / p99 (seconds) of ``call`` in each mode, measured in alternating blocks."""
    calls = {mode: _in_mode(call, mode) for mode in MODES}
    times: dict[str, list[float]] = {mode: [] for mode in MODES}
    for wrapped in calls.values():
        wrapped()  # warm-up (first-use work of each mode)
    done = 0
    while done < repeats:
        n = min(block, repeats - done)
        for mode, wrapped in calls.items():
            for _ in range(n):
                begin = time.perf_counter()
                wrapped()
                times[mode].append(time.perf_counter() - begin)
        done += n
    out = {}
    for mode, values in times.items():
        values.sort()
        out[mode] = {"p50_s": float(statistics.median(values)),
                     "p99_s": float(values[min(len(values) - 1, int(0.99 * len(values)))])}
    return out


def _adaptation_paths() -> dict[str, Callable[[], Any]]:
    """The 2-D LASA latency paths of ``bench --only adapt``."""
    import torchpwlfd as tp

    demo = tp.data.load_lasa("heee", n_demos=1)[0]
    model = tp.GPMovementPrimitive().fit([demo])
    t = demo.t
    idx = [0, 500, len(t) - 1]
    t_via = t[idx].clone()
    y_via = demo.y[idx] + torch.tensor([[5.0, -3.0], [4.0, 6.0], [-6.0, 2.0]], dtype=torch.float64)
    g = torch.Generator().manual_seed(0)
    moves = [y_via + torch.randn(3, 2, generator=g, dtype=torch.float64) for _ in range(16)]
    lo, hi = float(t[0]), float(t[-1])
    new_times = [torch.sort(lo + (hi - lo) * torch.rand(3, generator=g, dtype=torch.float64)).values for _ in range(64)]
    step = (hi - lo) / (len(t) - 1)
    counter = {"i": 0}

    def values() -> torch.Tensor:
        counter["i"] += 1
        return moves[counter["i"] % len(moves)]

    def new_grid() -> torch.Tensor:
        # a grid never seen before (the model keeps the learned mean of its last 4 grids)
        counter["i"] += 1
        grid = torch.linspace(lo, hi - (counter["i"] % 100_000 + 1) * 1e-6 * step, len(t), dtype=torch.float64)
        return model.adapt(tp.ViaPoints(t=new_times[counter["i"] % 64], y=values()))(grid)

    adapter = model.adapter(t_via, t)
    return {
        "adapt": lambda: model.adapt(tp.ViaPoints(t=t_via, y=values()))(t),
        "adapt_new_via_times": lambda: model.adapt(tp.ViaPoints(t=new_times[counter["i"] % 64], y=values()))(t),
        "adapter_update": lambda: adapter.update(values()),
        "first_adapt_new_grid": new_grid,
    }


@dataclass(frozen=True)
class RobotScene:
    """The iiwa scene of the robot latency paths: a joint primitive of a smooth in-limit joint
    motion, its via-poses, a 15-pose IK horizon, a pose primitive of a reach and its online loop."""

    arm: Any
    tt: torch.Tensor
    joints: torch.Tensor
    joint_model: Any
    t_v: torch.Tensor
    p_v: torch.Tensor
    q_v: torch.Tensor
    position: torch.Tensor
    quaternion: torch.Tensor
    pose_model: Any
    loop: Any
    loop_times: torch.Tensor
    p_loop: torch.Tensor
    q_loop: torch.Tensor


def robot_scene() -> RobotScene:
    """Build the :class:`RobotScene` (the bench times its paths; ``tests/test_threads.py`` probes them)."""
    import torchpwlfd as tp
    from torchpwlfd.online import OnlineAdaptationLoop
    from torchpwlfd.orientation import quaternion_exp, quaternion_multiply

    arm = tp.robots.IIWA()
    tt = torch.linspace(0.0, 3.0, 121, dtype=torch.float64)
    s = (tt / 3.0).unsqueeze(-1)
    q_home = torch.tensor([0.0, 0.6, 0.0, -1.2, 0.0, 0.9, 0.0], dtype=torch.float64)
    joints = q_home + 0.3 * torch.sin(math.pi * s) * torch.linspace(-1, 1, 7, dtype=torch.float64)
    with torch_threads(1):
        joint_model = tp.JointMovementPrimitive(arm).fit([tp.Demonstration(tt, joints)])
    t_v = torch.tensor([1.0, 2.0], dtype=torch.float64)
    p_v, q_v = joint_model.predict_pose(t_v)
    position, quaternion = arm.forward_kinematics(joints[::8][:15])
    tool_down = torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=torch.float64)
    start = torch.tensor([0.55, -0.2, 0.45], dtype=torch.float64)
    end = torch.tensor([0.5, 0.3, 0.38], dtype=torch.float64)
    reach = tp.PoseDemonstration(tt, start + (10 * s**3 - 15 * s**4 + 6 * s**5) * (end - start),
                                 quaternion_multiply(quaternion_exp(torch.zeros(121, 3, dtype=torch.float64)),
                                                     tool_down.expand(121, 4)))
    pose_model = tp.PoseMovementPrimitive().fit([reach])
    loop_times = torch.tensor([1.2, 2.1], dtype=torch.float64)
    loop = OnlineAdaptationLoop(pose_model, arm, loop_times)
    p_loop, q_loop = pose_model.predict(loop_times)
    return RobotScene(arm, tt, joints, joint_model, t_v, p_v, q_v, position, quaternion, pose_model, loop,
                      loop_times, p_loop, q_loop)


def _robot_paths() -> dict[str, Callable[[], Any]]:
    """Joint via-pose adaptation, IK of a 15-pose horizon and an online tick on the iiwa."""
    import torchpwlfd as tp

    sc = robot_scene()
    arm, tt, joints, joint_model, t_v, p_v, q_v = sc.arm, sc.tt, sc.joints, sc.joint_model, sc.t_v, sc.p_v, sc.q_v
    position, quaternion, loop, p_loop, q_loop = sc.position, sc.quaternion, sc.loop, sc.p_loop, sc.q_loop
    shifts = [torch.tensor([0.02, -0.01 * k, 0.01], dtype=torch.float64) for k in range(4)]
    counter = {"i": 0}

    class _Observation:
        def __init__(self, p: torch.Tensor, q: torch.Tensor):
            self.position, self.quaternion, self.mask = p, q, None

    def joint_adapt() -> torch.Tensor:
        counter["i"] += 1
        vias = tp.PoseViaPoints(t=t_v, position=p_v + shifts[counter["i"] % 4], quaternion=q_v)
        return joint_model.adapt(vias)(tt)

    def tick() -> Any:
        counter["i"] += 1
        return loop.step((counter["i"] % 60) / 30, _Observation(p_loop + 0.01, q_loop))

    return {
        "joint_via_pose_adapt": joint_adapt,
        "ik_15_pose_horizon": lambda: arm.inverse_kinematics(position, quaternion, q0=joints[0]),
        "online_tick": tick,
    }


def _repeats(quick: bool) -> dict[str, int]:
    scale = 0.2 if quick else 1.0
    base = {"adapt": 200, "adapt_new_via_times": 200, "adapter_update": 300, "first_adapt_new_grid": 30,
            "joint_via_pose_adapt": 30, "ik_15_pose_horizon": 30, "online_tick": 60}
    return {name: max(6, int(n * scale)) for name, n in base.items()}


def run_thread_benchmark(quick: bool = False) -> dict[str, Any]:
    """Each latency path in the three :data:`MODES` beside a concurrent two-thread torch process.

    Returns:
        A JSON-serialisable dict: ``torch_threads_default``, ``mechanism``, ``load``, and per path
        ``{mode: {p50_s, p99_s}}`` plus ``ratio_p50`` / ``ratio_p99`` of each mode to one thread.
    """
    paths = _adaptation_paths()
    try:
        import pybullet_data  # noqa: F401

        paths.update(_robot_paths())
        robot_note = None
    except ImportError:
        robot_note = "pybullet_data not installed: joint, IK and online paths skipped"
    repeats = _repeats(quick)
    load = subprocess.Popen([sys.executable, "-c", _LOAD], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        time.sleep(1.0)  # the load process is importing torch; let it reach its loop
        out: dict[str, Any] = {"torch_threads_default": torch.get_num_threads(),
                               "load": "another process: a 2-thread torch loop of 300 x 300 float64 solves"}
        for name, call in paths.items():
            result = _blocks(call, repeats[name], block=max(3, repeats[name] // 10))
            one = result["one_thread"]
            for key in ("p50_s", "p99_s"):
                result[f"ratio_{key[:3]}"] = {mode: result[mode][key] / one[key] for mode in MODES if mode != "one_thread"}
            out[name] = result
        out["load_alive"] = load.poll() is None
    finally:
        load.terminate()
        load.wait(timeout=30)
    out["mechanism"] = latency_single_thread().mechanism
    if robot_note:
        out["note"] = robot_note
    out["target_ratio"] = 2.0
    return out


def format_threads(result: dict[str, Any]) -> list[str]:
    """Readable lines of :func:`run_thread_benchmark`'s result."""
    lines = ["", f"latency beside a concurrent process, torch default threads = {result['torch_threads_default']}"
             f" (scope: {result['mechanism']}); p50 / p99, ratio to one thread:"]
    for name, r in result.items():
        if not isinstance(r, dict) or "one_thread" not in r:
            continue
        ms = lambda m: f"{1e3 * r[m]['p50_s']:.3f} / {1e3 * r[m]['p99_s']:.3f} ms"  # noqa: E731
        lines.append(f"  {name:22s} one thread {ms('one_thread')};"
                     f" default {ms('default')} (x{r['ratio_p50']['default']:.2f} / x{r['ratio_p99']['default']:.2f});"
                     f" scope off {ms('scope_off')} (x{r['ratio_p50']['scope_off']:.2f} / x{r['ratio_p99']['scope_off']:.2f})")
    if "note" in result:
        lines.append(f"  ({result['note']})")
    lines.append("  (target: default <= x2 one thread; 'scope off' is the behaviour before the latency scope)")
    return lines
