"""The task registry, ``make`` and the gymnasium registration."""

from __future__ import annotations

import dataclasses
from typing import Any

import gymnasium

from unisteer.envs.base import GripperTaskEnv
from unisteer.envs.fold_towel import FoldTowel
from unisteer.envs.insert_square import InsertSquare
from unisteer.envs.pick_spoon import PickSpoon
from unisteer.envs.shift import ShiftSpec
from unisteer.envs.stack_blocks import StackBlocks

TASKS: dict[str, type[GripperTaskEnv]] = {
    cls.name: cls for cls in (PickSpoon, StackBlocks, InsertSquare, FoldTowel)
}

GYM_IDS: dict[str, str] = {
    name: "unisteer/" + "".join(part.capitalize() for part in name.split("_")) + "-v0" for name in TASKS
}


def task_class(task: str) -> type[GripperTaskEnv]:
    """The environment class of a registered task name (``KeyError`` listing the known ones)."""
    if task not in TASKS:
        raise KeyError(f"unknown task {task!r}; registered: {sorted(TASKS)}")
    return TASKS[task]


def make(
    task: str,
    *,
    obs_mode: str = "state",
    shift: bool = True,
    image_size: int = 84,
    seed: int | None = None,
    shift_spec: ShiftSpec | None = None,
    **overrides: Any,
) -> GripperTaskEnv:
    """Build a task environment.

    Args:
        task: registry name, e.g. ``"pick_spoon"`` (see ``TASKS``).
        obs_mode: ``"state"`` (proprio + object poses) or ``"image"`` (proprio + two RGB cameras).
        shift: apply the task's deployment shift (``False`` = demonstration conditions).
        image_size: camera resolution S (images are ``(S, S, 3)`` uint8).
        seed: if given, the environment is reset once with this seed.
        shift_spec: replaces the task's declared shift (at magnitude 1; ``shift_scale`` still
            applies), e.g. to try another perception bias.
        overrides: fields of the task's config dataclass, e.g. ``shift_scale=0.5``,
            ``episode_seconds=5``.

    Returns:
        The environment (a ``gymnasium.Env``; ``env.unwrapped is env``).
    """
    cls = task_class(task)
    unknown = set(overrides) - set(cls.config_fields())
    if unknown:
        raise TypeError(f"{task}: unknown config overrides {sorted(unknown)}; valid: {cls.config_fields()}")
    config = dataclasses.replace(cls.default_config(), **overrides)
    if shift_spec is not None:
        config = dataclasses.replace(config, shift=shift_spec)
    env = cls(config, obs_mode=obs_mode, shift=shift, image_size=image_size)
    if seed is not None:
        env.reset(seed=seed)
    return env


def register_gymnasium() -> None:
    """Register every task with gymnasium (``gymnasium.make("unisteer/PickSpoon-v0")``)."""
    for name, gym_id in GYM_IDS.items():
        if gym_id not in gymnasium.registry:
            gymnasium.register(
                id=gym_id,
                entry_point="unisteer.envs.registry:make",
                kwargs={"task": name},
                disable_env_checker=True,
                order_enforce=False,
            )
