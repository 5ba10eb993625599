"""``quick``: every table and figure end to end, reduced so the whole reproduction finishes in
under 30 minutes on 2 cores (measured: 11 min on the shared 2 cores; docs/experiments.md).

Reduced how: two tasks (pick_spoon and insert_square, the tasks of Tables 2 and 4), 600 env steps
per task (20 s of robot time; 0.7 % of the paper's 45 min, 0.6 % of its 60 min), rounds of 4
episodes, a 2-episode warm-up and an evaluation every 2 rounds (the 20-trial protocol is most of a
short run's time). All methods share these settings. Its numbers prove the pipeline, not the
paper's claims.
"""

from __future__ import annotations

from typing import Any

from unisteer.experiments.config import ExperimentPreset, PresetRecipe

RECIPE = PresetRecipe(
    name="quick",
    tasks=("pick_spoon", "insert_square"),
    methods=("unisteer", "dsrl", "dagger"),
    episodes_per_round=4,
    warmup_episodes=2,
    eval_every_rounds=2,
    table3_max_samples=400,
    expected_minutes=11.0,
)
"""How ``quick`` differs from ``full`` (the rest is :meth:`PresetRecipe.build`'s)."""


def make(*, budget: int = 600, **params: Any) -> ExperimentPreset:
    """The quick preset; ``budget`` is env steps per task (the same for every task and method).
    ``params``: ``seeds``, ``tasks``, ``methods``, ``episodes_per_round``, ``tables``, ``common``
    (:meth:`PresetRecipe.build`; defaults from :data:`RECIPE`)."""
    return RECIPE.build(lambda tasks: dict.fromkeys(tasks, int(budget)), **params)
