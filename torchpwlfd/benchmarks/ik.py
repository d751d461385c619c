"""Inverse-kinematics benchmark for every arm preset: one trajectory, and a batch vs. a loop.

:func:`run_ik_benchmark` times :meth:`torchpwlfd.robots.Arm.inverse_kinematics` of the iiwa, the
Panda and ADAM's right arm on `B` smooth pose trajectories of `T` poses each (forward kinematics of
smooth in-limit joint paths, so every pose is reachable): one trajectory alone, all `B` as one
`(B, T)` batch, and trajectory by trajectory in a loop, and checks that batch and loop give the same
joint targets (each trajectory's answer does not depend on its batch).
"""

from __future__ import annotations

import logging
import math
import os
import statistics
import time
from pathlib import Path
from typing import Any

import torch

__all__ = ["run_ik_benchmark", "smooth_pose_trajectories", "smooth_joint_paths", "bench_arm", "ADAM_URDF_ENV"]

ADAM_URDF_ENV = "TORCHPWLFD_ADAM_URDF"
# Postures the joint paths start around (rad): bent away from the singularities of each arm.
BENCH_POSTURES = {
    "panda": (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785),
    "adam": (0.0, -1.2, 1.5, -1.0, -1.5, 0.0),
}

logger = logging.getLogger(__name__)


def smooth_pose_trajectories(robot: Any, B: int, T: int, generator: torch.Generator) -> tuple[torch.Tensor, ...]:
    """`B` reachable tool-pose trajectories of `T` poses and the joint paths they come from.

    Joint paths ``q(s) = q_a + a sin(2 pi s)``, ``s in [0, 1]``: joints 2, 4, 6 start 0.5-1.2 rad
    from 0 (away from the shoulder/elbow/wrist singularities), joints 1, 3, 5, 7 within +-1.2 rad;
    amplitudes up to 0.3 rad; clamped to the joint limits.

    Returns:
        ``position (B, T, 3)``, ``quaternion (B, T, 4)``, ``q (B, T, 7)`` (float64).
    """
    s = torch.linspace(0, 1, T, dtype=torch.float64).unsqueeze(-1)
    sign = torch.where(torch.rand(B, 1, 7, generator=generator) < 0.5, -1.0, 1.0).to(torch.float64)
    start = (0.5 + 0.7 * torch.rand(B, 1, 7, generator=generator, dtype=torch.float64)) * sign
    start[..., [0, 2, 4, 6]] = 2.4 * (torch.rand(B, 1, 4, generator=generator, dtype=torch.float64) - 0.5)
    amplitude = 0.3 * torch.rand(B, 1, 7, generator=generator, dtype=torch.float64)
    q = robot.clamp(start + amplitude * torch.sin(2 * math.pi * s))
    position, quaternion = robot.forward_kinematics(q)
    return position, quaternion, q


def smooth_joint_paths(robot: Any, posture: Any, B: int, T: int, generator: torch.Generator) -> torch.Tensor:
    """`(B, T, J)` joint paths ``q(s) = q_a + a sin(2 pi s)`` around ``posture (J,)``: ``q_a`` within
    +-0.3 rad of it, amplitudes up to 0.3 rad, clamped to the joint limits."""
    J = robot.n_joints
    s = torch.linspace(0, 1, T, dtype=torch.float64).unsqueeze(-1)
    start = torch.as_tensor(posture, dtype=torch.float64) + 0.6 * (torch.rand(B, 1, J, generator=generator, dtype=torch.float64) - 0.5)
    amplitude = 0.3 * torch.rand(B, 1, J, generator=generator, dtype=torch.float64)
    return robot.clamp(start + amplitude * torch.sin(2 * math.pi * s))


def _interleaved_s(functions: list[Any], repeats: int) -> tuple[list[list[float]], list[Any]]:
    """Wall times `(F, repeats)` of ``functions`` run in turn, ``repeats`` rounds after one untimed
    warm-up round, and each function's last result: every round sees the same load on a shared
    machine, so ratios within a round compare like with like."""
    for function in functions:
        function()  # warm-up: chain construction, allocator
    durations: list[list[float]] = [[] for _ in functions]
    results: list[Any] = [None] * len(functions)
    for _ in range(repeats):
        for i, function in enumerate(functions):
            start = time.perf_counter()
            results[i] = function()
            durations[i].append(time.perf_counter() - start)
    return durations, results


def bench_arm(robot: Any, position: torch.Tensor, quaternion: torch.Tensor, q_source: torch.Tensor, repeats: int, **ik_options: Any) -> dict[str, Any]:
    """Time one trajectory, the `(B, T)` batch and the loop over `B` for ``robot``, in turn in each
    round (:func:`_interleaved_s`); see :func:`run_ik_benchmark`."""
    B, T = position.shape[:2]
    (single, batched, looped), (_, batch_result, loop_results) = _interleaved_s([
        lambda: robot.inverse_kinematics(position[0], quaternion[0], **ik_options),
        lambda: robot.inverse_kinematics(position, quaternion, **ik_options),
        lambda: [robot.inverse_kinematics(position[b], quaternion[b], **ik_options) for b in range(B)],
    ], repeats)
    q_loop = torch.stack([r.q for r in loop_results])
    return {
        "n_joints": robot.n_joints,
        "single_trajectory_median_s": statistics.median(single),
        "batched_median_s": statistics.median(batched),
        "looped_median_s": statistics.median(looped),
        "speedup": statistics.median(loop / batch for loop, batch in zip(looped, batched)),
        "poses_per_second_batched": B * T / statistics.median(batched),
        "max_joint_difference_rad": float((batch_result.q - q_loop).abs().max()),
        "max_position_error_m": float(batch_result.position_error.max()),
        "max_orientation_error_rad": float(batch_result.orientation_error.max()),
        "reachable_fraction": float(batch_result.reachable.to(torch.float64).mean()),
        "max_joint_step_rad": float(batch_result.max_joint_step.max()),
        "source_max_joint_step_rad": float((q_source[:, 1:] - q_source[:, :-1]).abs().max()) if T > 1 else 0.0,
    }


def _adam_urdf(adam_urdf: str | os.PathLike | None) -> Path | None:
    """The ADAM model: the argument, else ``$TORCHPWLFD_ADAM_URDF``; None where neither is given
    (the model cannot ship with the package)."""
    from torchpwlfd.benchmarks.recordings import adam_urdf as find

    return find(adam_urdf)


def run_ik_benchmark(
    B: int = 32,
    T: int = 200,
    repeats: int = 3,
    seed: int = 0,
    presets: tuple[str, ...] = ("iiwa", "panda", "adam"),
    adam_urdf: str | os.PathLike | None = None,
    **ik_options: Any,
) -> dict[str, Any]:
    """Time IK for each preset: one `T`-pose trajectory, batched `B x T` vs. a loop over `B`.

    Args:
        B: number of trajectories.
        T: poses per trajectory.
        repeats: timed rounds (after one untimed warm-up round); each round runs the single
            trajectory, the batch and the loop in turn; medians are reported.
        seed: seed of the trajectories.
        presets: any of ``"iiwa"``, ``"panda"``, ``"adam"`` (ADAM's right arm).
        adam_urdf: the ADAM model (see :func:`_adam_urdf`); ADAM is skipped, with the reason in
            the result, where it cannot be found.
        **ik_options: passed to :meth:`~torchpwlfd.robots.Arm.inverse_kinematics`.

    Returns:
        A JSON-serialisable dict: ``B``, ``T``, ``repeats``, ``torch_threads`` and per preset a
        dict with ``n_joints``, ``single_trajectory_median_s`` (one `T`-pose trajectory),
        ``batched_median_s``, ``looped_median_s`` (wall seconds for all `B x T` poses),
        ``speedup`` (the median over rounds of looped / batched in the same round),
        ``poses_per_second_batched``,
        ``max_joint_difference_rad`` (batched vs looped), ``max_position_error_m``,
        ``max_orientation_error_rad``, ``reachable_fraction``, ``max_joint_step_rad`` (largest
        change of a joint between neighbouring poses, batched) and ``source_max_joint_step_rad``
        (the same for the joint paths the poses came from); or ``{"skipped": reason}``.

    Raises:
        ValueError: non-positive ``B``, ``T`` or ``repeats``, an unknown preset.
    """
    from torchpwlfd.robots import IIWA, adam, panda

    if B < 1 or T < 1 or repeats < 1:
        raise ValueError(f"B, T and repeats must be >= 1, got {B}, {T}, {repeats}")
    unknown = [name for name in presets if name not in ("iiwa", "panda", "adam")]
    if unknown:
        raise ValueError(f"presets must be among 'iiwa', 'panda', 'adam', got {unknown}")
    result: dict[str, Any] = {"B": B, "T": T, "repeats": repeats, "torch_threads": torch.get_num_threads()}
    for name in presets:
        generator = torch.Generator().manual_seed(seed)
        if name == "iiwa":
            robot = IIWA()
            position, quaternion, q_source = smooth_pose_trajectories(robot, B, T, generator)
        else:
            if name == "adam":
                path = _adam_urdf(adam_urdf)
                if path is None:
                    result[name] = {"skipped": f"no ADAM model: pass adam_urdf or set ${ADAM_URDF_ENV}"}
                    continue
                robot = adam("right", path)
            else:
                robot = panda()
            q_source = smooth_joint_paths(robot, BENCH_POSTURES[name], B, T, generator)
            position, quaternion = robot.forward_kinematics(q_source)
        result[name] = bench_arm(robot, position, quaternion, q_source, repeats, **ik_options)
        logger.info("IK benchmark %s: %s", name, result[name])
    return result
