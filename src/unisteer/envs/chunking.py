"""Open-loop execution of an action chunk (a policy observes once per chunk)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium
import numpy as np

from unisteer.envs.base import ACTION_DIM, GripperTaskEnv


@dataclass
class ChunkResult:
    """Outcome of :func:`execute_chunk`.

    Attributes:
        obs: observation after the last executed step (images rendered once, here).
        reward: reward summed over the executed steps.
        terminated: the task succeeded during the chunk.
        truncated: the time limit was reached during the chunk.
        steps: number of actions actually executed (< len(actions) if the episode ended early).
        info: the ``info`` dict of the last executed step.
    """

    obs: dict[str, np.ndarray]
    reward: float
    terminated: bool
    truncated: bool
    steps: int
    info: dict[str, Any] = field(default_factory=dict)


def execute_chunk(
    env: gymnasium.Env,
    actions: np.ndarray,
    *,
    on_step: Callable[[GripperTaskEnv], None] | None = None,
) -> ChunkResult:
    """Step ``actions`` open loop, stopping early at termination or truncation.

    Args:
        env: a unisteer environment (wrappers are looked through with ``env.unwrapped``).
        actions: ``(n, 7)`` absolute targets (see ``GripperTaskEnv``); the whole chunk is checked
            for shape and NaN/inf (``ValueError``) before anything is executed.
        on_step: optional callback after every executed step (e.g. to record video frames).

    Returns:
        A :class:`ChunkResult`; the observation is built (and images rendered) once, at the end.
    """
    u: GripperTaskEnv = env.unwrapped  # type: ignore[assignment]
    chunk = np.asarray(actions, dtype=np.float64)
    if chunk.ndim != 2 or chunk.shape[1] != ACTION_DIM or chunk.shape[0] == 0:
        raise ValueError(f"actions must have shape (n >= 1, {ACTION_DIM}), got {chunk.shape}")
    if not np.all(np.isfinite(chunk)):
        raise ValueError("action chunk contains NaN or inf")
    total, terminated, truncated, steps, info = 0.0, False, False, 0, {}
    for action in chunk:
        reward, terminated, truncated, info = u.step_physics(action)
        total += reward
        steps += 1
        if on_step is not None:
            on_step(u)
        if terminated or truncated:
            break
    return ChunkResult(u.get_obs(), total, terminated, truncated, steps, info)
