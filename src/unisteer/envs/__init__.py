"""MuJoCo benchmark tasks for unisteer: the paper's four manipulation tasks in simulation.

Public API (documented in docs/envs.md)::

    from unisteer.envs import TASKS, make, execute_chunk
    env = make("pick_spoon", obs_mode="state", shift=True, image_size=84, seed=0)
    obs, info = env.reset(seed=0, options={"placement": env.eval_placements()[0][1]})
    result = execute_chunk(env, actions)          # actions: (n, 7)
    from unisteer.envs.experts import make_expert
    from unisteer.envs.demos import load_episodes, chunk_dataset

Rendering uses ``MUJOCO_GL=egl`` unless the variable is already set.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from unisteer.envs.base import ACTION_DIM, PROPRIO_DIM, GripperTaskEnv, TaskConfig  # noqa: E402
from unisteer.envs.chunking import ChunkResult, execute_chunk  # noqa: E402
from unisteer.envs.layouts import (  # noqa: E402
    ID,
    OOD,
    TRIAL_BLOCK,
    EvalProtocol,
    Placement,
    Region,
    Trial,
    check_trials,
    jitter_placement,
)
from unisteer.envs.registry import GYM_IDS, TASKS, make, register_gymnasium, task_class  # noqa: E402
from unisteer.envs.shift import ShiftSpec  # noqa: E402

register_gymnasium()

__all__ = [
    "ACTION_DIM",
    "GYM_IDS",
    "ID",
    "OOD",
    "PROPRIO_DIM",
    "TASKS",
    "TRIAL_BLOCK",
    "ChunkResult",
    "EvalProtocol",
    "GripperTaskEnv",
    "Placement",
    "Region",
    "ShiftSpec",
    "TaskConfig",
    "Trial",
    "check_trials",
    "execute_chunk",
    "jitter_placement",
    "make",
    "register_gymnasium",
    "task_class",
]
