"""``full``: the reproduction of Tables 1-4 and Figure 3 on all four tasks, 3 seeds.

Budget: the paper's robot minutes per task scaled by ``budget_scale``, default 0.1 (the least the
reproduction issue accepts: 45 min -> 8 100 steps = 4.5 robot minutes; 60 min -> 10 800 = 6.0;
100 min -> 18 000 = 10.0), the same for every method. Rounds of 8 episodes (the paper's: DAgger's
8 human trajectories per round), 1 pure-human trajectory per round for UniSteer, an evaluation
after every round. The earlier default, 1/27 of the paper's minutes with the learner and protocol
of that time, took 54 min with ``--jobs 2`` (docs/results/paper/RUN.md); at 0.1 with the current
defaults expect about 4 hours of wall time on 2 free cores for Table 1 (docs/experiments.md has
the measured figure); resumable in pieces with ``--resume``.
"""

from __future__ import annotations

from typing import Any

from unisteer.experiments.config import PAPER_MINUTES, ExperimentPreset, PresetRecipe

TASKS = ("pick_spoon", "stack_blocks", "insert_square", "fold_towel")

RECIPE = PresetRecipe(
    name="full",
    tasks=TASKS,
    methods=("unisteer", "dsrl", "dagger", "hg_dagger"),
    episodes_per_round=8,
    warmup_episodes=4,
    eval_every_rounds=1,
    table3_max_samples=2000,
    expected_minutes=240.0,
)
"""How ``full`` differs from ``quick`` (the rest is :meth:`PresetRecipe.build`'s)."""


def make(*, budget_scale: float = 0.1, budget: int | None = None, **params: Any) -> ExperimentPreset:
    """The full preset. Budget per task: ``budget`` env steps if given, else the paper's
    ``minutes * 60 * 30 * budget_scale`` rounded to 100 steps. ``params``: ``seeds``, ``tasks``,
    ``methods``, ``episodes_per_round``, ``tables``, ``common`` (:meth:`PresetRecipe.build`;
    defaults from :data:`RECIPE`)."""

    def budgets(tasks: tuple[str, ...]) -> dict[str, int]:
        if budget is not None:
            return dict.fromkeys(tasks, int(budget))
        return {t: int(round(PAPER_MINUTES[t] * 60 * 30 * budget_scale, -2)) for t in tasks}

    return RECIPE.build(budgets, **params)
