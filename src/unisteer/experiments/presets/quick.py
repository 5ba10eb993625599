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

from unisteer.experiments.config import (
    ExperimentPreset,
    Table1Config,
    Table3Config,
    table2_default,
    table4_default,
)


def make(
    *,
    seeds: tuple[int, ...] = (0, 1, 2),
    budget: int = 600,
    tasks: tuple[str, ...] = ("pick_spoon", "insert_square"),
    methods: tuple[str, ...] = ("unisteer", "dsrl", "dagger"),
    episodes_per_round: int = 4,
    tables: tuple[int, ...] = (1, 2, 3, 4),
    common: dict[str, Any] | None = None,
) -> ExperimentPreset:
    """The quick preset; ``budget`` is env steps per task (the same for every task and method)."""
    t2, t4 = table2_default(), table4_default()
    t2.tasks = t4.tasks = tuple(t for t in t2.tasks if t in tasks) or tuple(tasks[:1])
    return ExperimentPreset(
        name="quick",
        seeds=seeds,
        budget_env_steps=dict.fromkeys(tasks, int(budget)),
        common={
            "episodes_per_round": episodes_per_round,
            "warmup_episodes": 2,
            "eval_every_rounds": 2,
            "noise_bound": 2.0,
            "sac_preset": "cpu",
            "utd_ratio": 2,
            "pure_human_per_round": 1,
            **(common or {}),
        },
        table1=Table1Config(tasks=tasks, methods=methods),
        table2=t2,
        table3=Table3Config(fixed_point_iters=(4, 8, 16, 32), anderson_iters=(4, 8), max_samples=400),
        table4=t4,
        tables=tables,
        expected_minutes=11.0,
    )
