"""Inverse-kinematics benchmark: batched over `B` trajectories vs. a Python loop over them.

:func:`run_ik_benchmark` times :meth:`torchpwlfd.robots.IIWA.inverse_kinematics` on `B` smooth
pose trajectories of `T` poses each (forward kinematics of smooth in-limit joint paths, so every
pose is reachable), once as one `(B, T)` batch and once trajectory by trajectory, and checks that
both give the same joint targets (each trajectory's answer does not depend on its batch).
"""

from __future__ import annotations

import logging
import math
import statistics
import time
from typing import Any

import torch

__all__ = ["run_ik_benchmark", "smooth_pose_trajectories"]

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


def run_ik_benchmark(B: int = 32, T: int = 200, repeats: int = 3, seed: int = 0, **ik_options: Any) -> dict[str, Any]:
    """Time batched vs. looped IK on `B` trajectories x `T` poses.

    Args:
        B: number of trajectories.
        T: poses per trajectory.
        repeats: timed runs of each variant (after one untimed warm-up run); medians are reported.
        seed: seed of the trajectories.
        **ik_options: passed to :meth:`~torchpwlfd.robots.IIWA.inverse_kinematics`.

    Returns:
        A JSON-serialisable dict: ``B``, ``T``, ``repeats``, ``torch_threads``,
        ``batched_median_s``, ``looped_median_s`` (wall seconds for all `B x T` poses),
        ``speedup`` (looped / batched), ``poses_per_second_batched``,
        ``max_joint_difference_rad`` (batched vs looped), ``max_position_error_m``,
        ``max_orientation_error_rad``, ``reachable_fraction``, ``max_joint_step_rad`` (largest
        change of a joint between neighbouring poses, batched) and ``source_max_joint_step_rad``
        (the same for the joint paths the poses came from).

    Raises:
        ValueError: non-positive ``B``, ``T`` or ``repeats``.
    """
    from torchpwlfd.robots import IIWA

    if B < 1 or T < 1 or repeats < 1:
        raise ValueError(f"B, T and repeats must be >= 1, got {B}, {T}, {repeats}")
    robot = IIWA()
    position, quaternion, q_source = smooth_pose_trajectories(robot, B, T, torch.Generator().manual_seed(seed))

    def batched():
        return robot.inverse_kinematics(position, quaternion, **ik_options)

    def looped():
        return [robot.inverse_kinematics(position[b], quaternion[b], **ik_options) for b in range(B)]

    def timed(function):
        function()  # warm-up: chain construction, allocator
        durations = []
        for _ in range(repeats):
            start = time.perf_counter()
            result = function()
            durations.append(time.perf_counter() - start)
        return statistics.median(durations), result

    batched_s, batch_result = timed(batched)
    looped_s, loop_results = timed(looped)
    q_loop = torch.stack([r.q for r in loop_results])
    result = {
        "B": B,
        "T": T,
        "repeats": repeats,
        "torch_threads": torch.get_num_threads(),
        "batched_median_s": batched_s,
        "looped_median_s": looped_s,
        "speedup": looped_s / batched_s,
        "poses_per_second_batched": B * T / batched_s,
        "max_joint_difference_rad": float((batch_result.q - q_loop).abs().max()),
        "max_position_error_m": float(batch_result.position_error.max()),
        "max_orientation_error_rad": float(batch_result.orientation_error.max()),
        "reachable_fraction": float(batch_result.reachable.to(torch.float64).mean()),
        "max_joint_step_rad": float(batch_result.max_joint_step.max()),
        "source_max_joint_step_rad": float((q_source[:, 1:] - q_source[:, :-1]).abs().max()) if T > 1 else 0.0,
    }
    logger.info("IK benchmark: %s", result)
    return result
