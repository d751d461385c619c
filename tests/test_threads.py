"""The latency paths open no parallel region whatever torch's thread setting (issue 21, section 3).

The detector needs no loaded machine: in a fresh process with two torch threads, the OpenMP pool
is made to exist (one large operation), left to fall asleep, and then every latency path runs.
A parallel region (ATen's or MKL's) would have to wake a pool worker, which the kernel counts in
``/proc/self/task/TID/schedstat`` (its third field: times scheduled onto a CPU). The paths must
leave every non-main thread unscheduled, and create no thread. Two controls make the check
meaningful: a 1e6-element ``exp`` does wake the pool, and the same paths with the scope switched
off wake it too (on this torch build: MKL's batched gemm, ``exp`` and the LAPACK calls).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
from pathlib import Path

import pytest
import torch

import torchpwlfd as tp
from torchpwlfd import _threads

ROOT = Path(__file__).resolve().parents[1]

linux_only = pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="needs Linux /proc/self/task")

PROBE = r"""
import json, math, os, sys, threading, time
import torch
torch.set_num_threads(2)
import torchpwlfd as tp
from torchpwlfd._threads import latency_single_thread

MAIN = threading.get_native_id()


def scheduled():
    # per non-main thread: times scheduled onto a CPU (schedstat's third field)
    out = {}
    for tid in os.listdir("/proc/self/task"):
        if int(tid) != MAIN:
            try:
                out[tid] = int(open(f"/proc/self/task/{tid}/schedstat").read().split()[2])
            except (FileNotFoundError, ProcessLookupError):
                pass
    return out


def woken(call, repeats=3):
    # call once (first-use work), let the pool fall asleep, then count worker wake-ups
    call()
    time.sleep(0.2)
    before = scheduled()
    for _ in range(repeats):
        call()
    after = scheduled()
    return {"threads_before": len(before), "threads_after": len(after),
            "wakeups": sum(after[tid] - before.get(tid, 0) for tid in after)}


def paths():
    demo = tp.data.load_lasa("heee", n_demos=1)[0]
    model = tp.GPMovementPrimitive().fit([demo])  # fit runs with one thread by default
    t = demo.t
    t_via = t[[1, 500, len(t) - 2]].clone()
    y = demo.y[[1, 500, len(t) - 2]] + 1.0
    adapter = model.adapter(t_via, t)
    shift = {"k": 0}

    def new_grid():
        shift["k"] += 1
        grid = torch.linspace(float(t[0]), float(t[-1]) - 1e-4 * shift["k"], len(t), dtype=torch.float64)
        return model.adapt(tp.ViaPoints(t=t_via + 1e-4 * shift["k"], y=y))(grid)

    calls = {
        "adapt": lambda: model.adapt(tp.ViaPoints(t=t_via, y=y + 0.5))(t),
        "adapt_new_times_and_grid": new_grid,
        "adapter_setup": lambda: model.adapter(t_via + 1e-3, t),
        "adapter_update": lambda: adapter.update(y - 0.5),
        "derivative_variance": lambda: model.adapt(tp.ViaPoints(t=t_via, y=y)).variance(t),
    }
    if os.environ.get("PROBE_ROBOT") == "1":
        calls.update(robot_paths())
    return calls


def robot_paths():
    from torchpwlfd.benchmarks.threads import robot_scene

    sc = robot_scene()  # the bench's scene: the same paths it times
    arm, tt, joints, joint_model, pose_model = sc.arm, sc.tt, sc.joints, sc.joint_model, sc.pose_model
    position, quaternion, loop, loop_times, p_loop, q_loop = (sc.position, sc.quaternion, sc.loop, sc.loop_times,
                                                              sc.p_loop, sc.q_loop)
    pose_vias = tp.PoseViaPoints(t=sc.t_v, position=sc.p_v + 0.02, quaternion=sc.q_v)
    ticks = {"k": 0}

    class Observation:
        def __init__(self, position, quaternion):
            self.position, self.quaternion, self.mask = position, quaternion, None

    def tick():
        ticks["k"] += 1
        return loop.step(ticks["k"] / 30, Observation(p_loop + 0.01, q_loop))

    return {
        "joint_via_pose_adapt": lambda: joint_model.adapt(pose_vias)(tt),
        "joint_pose": lambda: joint_model.adapt(pose_vias).pose(tt),
        "pose_adapt": lambda: pose_model.adapt(tp.PoseViaPoints(t=loop_times, position=p_loop + 0.01,
                                                                quaternion=q_loop))(tt),
        "ik_15_pose_horizon": lambda: arm.inverse_kinematics(position, quaternion, q0=joints[0]),
        "online_tick": tick,
    }


if sys.argv[1] == "off":
    latency_single_thread(False)
calls = paths()
torch.ones(10**6, dtype=torch.float64).exp()  # the OpenMP pool now exists
result = {name: woken(call) for name, call in calls.items()}
result["control_exp_1e6"] = woken(lambda: torch.ones(10**6, dtype=torch.float64).exp())
sys.stdout.write(json.dumps(result))
"""


def run_probe(mode: str, robot: bool) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env["PROBE_ROBOT"] = "1" if robot else "0"
    done = subprocess.run([sys.executable, "-c", PROBE, mode], capture_output=True, text=True, timeout=600, env=env)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def has_robot() -> bool:
    try:
        import pybullet_data  # noqa: F401
    except ImportError:
        return False
    return True


@linux_only
def test_latency_paths_open_no_parallel_region():
    result = run_probe("on", robot=has_robot())
    control = result.pop("control_exp_1e6")
    # the detector works here: a 1e6-element exp with two threads wakes the pool's worker
    assert control["wakeups"] > 0, control
    for name, seen in result.items():
        assert seen["wakeups"] == 0, (name, seen)  # no worker ran: no parallel region, no pool wake-up
        assert seen["threads_after"] == seen["threads_before"], (name, seen)  # no thread created


@linux_only
def test_switched_off_the_same_paths_do_open_regions():
    """The control that makes the test above mean something: without the scope, this torch build
    opens parallel regions on the adaptation paths (as the code before the scope did)."""
    if not torch.backends.openmp.is_available():
        pytest.skip("torch without OpenMP")
    result = run_probe("off", robot=False)
    assert result.pop("control_exp_1e6")["wakeups"] > 0
    if not torch.backends.mkl.is_available():
        pytest.skip("the regions seen on the adaptation paths come from MKL; this build has none")
    assert sum(seen["wakeups"] for seen in result.values()) > 0, result


def test_scope_restores_the_callers_count_and_leaves_other_threads_alone():
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        seen: dict[str, int] = {}
        inside, release = threading.Event(), threading.Event()

        def other_thread():
            torch.ones(1)  # torch's per-thread initialisation before the scope
            inside.wait(10)
            seen["other"] = torch.get_num_threads()
            release.set()

        worker = threading.Thread(target=other_thread)
        worker.start()
        with _threads.latency_scope(0):
            seen["inside"] = torch.get_num_threads()
            with _threads.latency_scope(0):
                seen["nested"] = torch.get_num_threads()
            seen["after_nested"] = torch.get_num_threads()
            inside.set()
            release.wait(10)
        worker.join(10)
        seen["after"] = torch.get_num_threads()
        with _threads.latency_scope(1 << 30):  # large work keeps the caller's threads
            seen["large"] = torch.get_num_threads()
    finally:
        torch.set_num_threads(before)
    assert seen == {"inside": 1, "nested": 1, "after_nested": 1, "other": 2, "after": 2, "large": 2}, seen


def test_switch_off_and_back():
    threads = torch.get_num_threads()
    before = tp.latency_single_thread(False)
    try:
        assert tp.latency_single_thread().enabled is False
        torch.set_num_threads(2)
        with _threads.latency_scope(0):
            assert torch.get_num_threads() == 2
    finally:
        tp.latency_single_thread(before.enabled, max_elements=before.max_elements)
        torch.set_num_threads(threads)
    assert tp.latency_single_thread().enabled is before.enabled


def test_settings_reject_bad_values():
    with pytest.raises(TypeError, match="enabled"):
        tp.latency_single_thread("yes")
    for bad in (0, -5, 2.5, True):
        with pytest.raises(ValueError, match="max_elements"):
            tp.latency_single_thread(max_elements=bad)


def test_results_identical_with_and_without_the_scope():
    """With two torch threads the scoped paths give exactly the one-thread numbers."""
    demo = tp.data.load_lasa("heee", n_demos=1)[0]
    model = tp.GPMovementPrimitive().fit([demo])
    vias = tp.ViaPoints(t=demo.t[[1, 500, -2]], y=demo.y[[1, 500, -2]] + 2.0)
    threads = torch.get_num_threads()
    before = tp.latency_single_thread(False)
    try:
        torch.set_num_threads(1)
        plain = model.adapt(vias)(demo.t), model.adapter(vias.t, demo.t).update(vias.y)
        tp.latency_single_thread(True)
        torch.set_num_threads(2)
        scoped = model.adapt(vias)(demo.t), model.adapter(vias.t, demo.t).update(vias.y)
    finally:
        tp.latency_single_thread(before.enabled)
        torch.set_num_threads(threads)
    for a, b in zip(scoped, plain):
        assert torch.equal(a, b)  # bit-for-bit: the same operations on the same data, one thread each


def test_bench_modes_and_report():
    """The bench's three modes really are what they say, and its report names every path."""
    from torchpwlfd.benchmarks.threads import MODES, _blocks, _in_mode, format_threads

    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        # inside a latency call the scope gives one thread, unless the mode switched it off
        probe = _threads.latency_path()(torch.get_num_threads)
        seen = {mode: _in_mode(probe, mode)() for mode in MODES}
        timings = _blocks(lambda: None, repeats=6, block=3)
    finally:
        torch.set_num_threads(threads)
    assert seen == {"default": 1, "scope_off": 2, "one_thread": 1}
    assert set(timings) == set(MODES) and all(v["p50_s"] >= 0 for v in timings.values())
    row = {mode: {"p50_s": 1e-3, "p99_s": 2e-3} for mode in MODES}
    row["ratio_p50"] = row["ratio_p99"] = {"default": 1.0, "scope_off": 9.0}
    lines = format_threads({"torch_threads_default": 2, "mechanism": _threads.THREAD_LOCAL, "adapt": row})
    assert any(line.strip().startswith("adapt ") and "x9.00" in line for line in lines)
