"""Scripted privileged-state experts, one per task: ``make_expert(task, ...)``."""

from __future__ import annotations

from unisteer.envs.experts.base import ExpertConfig, Goal, PickPlaceExpert
from unisteer.envs.experts.fold_towel import FoldTowelExpert
from unisteer.envs.experts.insert_square import InsertSquareExpert
from unisteer.envs.experts.pick_spoon import PickSpoonExpert
from unisteer.envs.experts.stack_blocks import StackBlocksExpert

EXPERTS: dict[str, type[PickPlaceExpert]] = {
    cls.task: cls for cls in (PickSpoonExpert, StackBlocksExpert, InsertSquareExpert, FoldTowelExpert)
}


def make_expert(
    task: str,
    *,
    action_noise: float = 0.0,
    reaction_delay: int = 0,
    speed: float = 1.0,
    seed: int | None = None,
    **overrides: float,
) -> PickPlaceExpert:
    """Build the expert for ``task``.

    Args:
        task: a registered task name (see ``unisteer.envs.TASKS``).
        action_noise: std of position-target noise (m); yaw noise is 5x that (rad).
        reaction_delay: control steps of delay between seeing a state and acting on it.
        speed: multiplier on the expert's motion speeds.
        seed: noise seed.
        overrides: other :class:`ExpertConfig` fields.

    Returns:
        An expert with ``act(env) -> (7,)`` and ``plan_chunk(env, horizon=16) -> (horizon, 7)``.
    """
    if task not in EXPERTS:
        raise KeyError(f"no expert for task {task!r}; known: {sorted(EXPERTS)}")
    config = ExpertConfig(
        action_noise=action_noise, reaction_delay=reaction_delay, speed=speed, seed=seed, **overrides
    )
    return EXPERTS[task](config)


__all__ = ["EXPERTS", "ExpertConfig", "Goal", "PickPlaceExpert", "make_expert"]
