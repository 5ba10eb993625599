"""Configuration of a paper reproduction (``unisteer experiment paper``): one dataclass per table.

A preset fixes, for every run of every table, the :class:`~unisteer.adapt.AdaptConfig` fields
that make the comparison fair: the interaction budget per task (env steps at 30 Hz, whoever acts),
the seeds, the evaluation placements (the 20-trial protocol, fixed by the task), the noise bound
and the SAC settings. Those live in :attr:`ExperimentPreset.common` and apply to every method;
:attr:`ExperimentPreset.method_overrides` may only touch method-specific fields (e.g. DAgger's
fine-tuning steps), never a shared one (see :data:`SHARED_FIELDS`).

Budget mapping: the paper adapts 45 (pick_spoon), 60 (stack_blocks, insert_square) and 100
(fold_towel) minutes per task on a 30 Hz robot, i.e. 81 000 / 108 000 / 108 000 / 180 000 control
steps (:data:`PAPER_MINUTES`, :func:`paper_env_steps`). Our CPU budgets are far smaller;
:meth:`ExperimentPreset.budget_table` states the ratio for each task.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields
from typing import Any

from unisteer.adapt.config import METHODS, SCHEDULES, AdaptConfig, merge_nested
from unisteer.constants import CONTROL_HZ
from unisteer.rl.config import DEFAULT_NOISE_BOUND

STEPS_PER_ROBOT_MINUTE = 60 * CONTROL_HZ
"""Env steps in one robot minute (1 800 at 30 Hz)."""

PAPER_MINUTES: dict[str, float] = {
    "pick_spoon": 45,
    "stack_blocks": 60,
    "insert_square": 60,
    "fold_towel": 100,
}
"""The paper's Table 1 training time per task (minutes of robot interaction)."""

SHARED_FIELDS: frozenset[str] = frozenset(
    {
        "task",
        "method",
        "seed",
        "total_env_steps",
        "episodes_per_round",
        "warmup_episodes",
        "ood_fraction",
        "eval_every_rounds",
        "eval_trials",
        "base_eval",
        "eval_headline",
        "sac_preset",
        "noise_bound",
        "noise_param",
        "utd_ratio",
        "burst_updates",
        "actor_update_every",
        "temperature_lr",
        "init_temperature",
        "alpha_max",
        "backup_entropy",
        "target_entropy_per_dim",
        "num_critics",
        "critic_reduction",
        "reward",
        "discount",
        "policy_preset",
        "base",
        "n_demos",
        "policy_seed",
        "policy_steps",
        "demo_noise",
        "demo_speed_jitter",
        "execute_steps",
        "obs_mode",
        "shift",
        "human",
    }
)
"""AdaptConfig fields every method must share (set in ``common``, never per method or variant)."""

ALL_TABLES: tuple[int, ...] = (1, 2, 3, 4)


def paper_env_steps(task: str) -> int:
    """The paper's interaction budget for ``task`` in env steps (minutes * 60 s * 30 Hz)."""
    return int(PAPER_MINUTES[task] * 60 * CONTROL_HZ)


def _check_fields(where: str, overrides: dict[str, Any], *, allow_shared: bool) -> None:
    known = {f.name for f in fields(AdaptConfig)}
    unknown = set(overrides) - known
    if unknown:
        raise ValueError(f"{where}: unknown AdaptConfig fields {sorted(unknown)}")
    shared = set(overrides) & SHARED_FIELDS
    if shared and not allow_shared:
        raise ValueError(f"{where}: {sorted(shared)} must be the same for every method; set them in `common`")


@dataclass
class Table1Config:
    """Table 1 and Figure 3: every method on every task after adaptation."""

    tasks: tuple[str, ...] = ("pick_spoon", "stack_blocks", "insert_square", "fold_towel")
    """Tasks of the main comparison (the average row averages their Overall success)."""
    methods: tuple[str, ...] = ("unisteer", "dsrl", "dagger")
    """Methods compared; the initial policy is every run's first evaluation (policy ``base``)."""

    def __post_init__(self) -> None:
        self.tasks, self.methods = tuple(self.tasks), tuple(self.methods)
        bad = set(self.methods) - set(METHODS)
        if bad:
            raise ValueError(f"table1.methods: unknown methods {sorted(bad)}; known {METHODS}")


@dataclass
class AblationConfig:
    """Table 2 or Table 4: UniSteer variants (AdaptConfig overrides) on a few tasks.

    A variant equal to the UniSteer run of Table 1 (e.g. ``supervision=fixed_point``) reuses that
    run: identical configurations are run once.
    """

    tasks: tuple[str, ...] = ("pick_spoon", "insert_square")
    variants: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Row name -> UniSteer AdaptConfig overrides (non-shared fields only)."""

    def __post_init__(self) -> None:
        self.tasks = tuple(self.tasks)
        if not self.variants:
            raise ValueError("an ablation needs at least one variant")
        for name, ov in self.variants.items():
            _check_fields(f"variant {name!r}", ov, allow_shared=False)


def table2_default() -> AblationConfig:
    """Table 2: how corrections supervise the actor (paper: fixed point vs optimisation vs direct)."""
    return AblationConfig(
        variants={
            "fixed_point": {"supervision": "fixed_point"},
            "optimize": {"supervision": "optimize"},
            "direct": {"supervision": "direct"},
        }
    )


def table4_default() -> AblationConfig:
    """Table 4: the per-step order of SFT and RL updates."""
    return AblationConfig(variants={s: {"schedule": s} for s in SCHEDULES})


@dataclass
class Table3Config:
    """Table 3: offline inversion of every correction the Table 1 UniSteer runs collected."""

    fixed_point_iters: tuple[int, ...] = (4, 8, 16, 32)
    """M values of the paper's plain fixed-point solver."""
    anderson_iters: tuple[int, ...] = (4, 8)
    """M values of our accelerated (Anderson, memory 3) solver, shown beside it."""
    batch_size: int = 1
    """Corrections inverted per solver call; 1 is the online setting (one correction per chunk),
    so "time per sample" is what the adaptation loop pays."""
    max_samples: int | None = None
    """Cap on the corrections used (an evenly spaced subset, deterministic); None uses all."""

    def __post_init__(self) -> None:
        self.fixed_point_iters = tuple(int(m) for m in self.fixed_point_iters)
        self.anderson_iters = tuple(int(m) for m in self.anderson_iters)
        if any(m < 1 for m in (*self.fixed_point_iters, *self.anderson_iters)) or self.batch_size < 1:
            raise ValueError("table3: iteration counts and batch_size must be >= 1")
        if self.max_samples is not None and self.max_samples < 1:
            raise ValueError("table3.max_samples must be >= 1 or None")


@dataclass
class TargetsConfig:
    """The issue's headline targets (checked from the data by the report, never assumed)."""

    unisteer_overall: float = 0.90
    """UniSteer's average Overall success (fraction)."""
    initial_range: tuple[float, float] = (0.10, 0.35)
    """The range the initial policy's average Overall should start in (the paper: 10-35 %)."""
    margin_over_baselines: float = 0.25
    """UniSteer's lead over DSRL, DAgger and HG-DAgger in average Overall (fraction; paper
    +0.35/+0.30 over DSRL/DAgger)."""
    pure_human_per_round: float = 1.0
    """Most pure-human trajectories per round UniSteer may use on average (paper 0.98; DAgger 8)."""
    ood_margin: float = 0.25
    """"OOD well above DSRL's": UniSteer's mean OOD over the position-based tasks exceeds DSRL's by
    at least this (fraction)."""
    unisteer_ood: float = 0.70
    """UniSteer's mean OOD success over the position-based tasks (fraction)."""
    zero_noise_margin: float = 0.20
    """UniSteer's lead over the learning-free base policy decoded at z = 0 (average Overall)."""


@dataclass
class ExperimentPreset:
    """Everything a reproduction runs; see the module docstring for the fairness rules."""

    name: str
    seeds: tuple[int, ...] = (0, 1, 2)
    """Adaptation seeds (the base policy is the same for all: ``policy_seed`` in ``common``)."""
    budget_env_steps: dict[str, int] = field(default_factory=dict)
    """Interaction budget per task (env steps at 30 Hz, whoever acts), equal for every method."""
    common: dict[str, Any] = field(default_factory=dict)
    """AdaptConfig overrides applied to every run (shared settings: noise bound, SAC, rounds...)."""
    method_overrides: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Per-method AdaptConfig overrides (method-specific fields only)."""
    table1: Table1Config = field(default_factory=Table1Config)
    table2: AblationConfig = field(default_factory=table2_default)
    table3: Table3Config = field(default_factory=Table3Config)
    table4: AblationConfig = field(default_factory=table4_default)
    targets: TargetsConfig = field(default_factory=TargetsConfig)
    tables: tuple[int, ...] = ALL_TABLES
    """Which tables to run and report (Table 3 and Figure 3 use Table 1's runs)."""
    expected_minutes: float | None = None
    """Wall time on 2 cores, for the docs (measured: ``quick`` at ``--jobs 1``, ``full`` at ``--jobs 2``)."""

    def __post_init__(self) -> None:
        self.seeds = tuple(int(s) for s in self.seeds)
        self.tables = tuple(sorted(set(int(t) for t in self.tables)))
        if len(set(self.seeds)) != len(self.seeds) or not self.seeds:
            raise ValueError(f"seeds must be distinct and non-empty, got {self.seeds}")
        if set(self.tables) - set(ALL_TABLES):
            raise ValueError(f"tables must be a subset of {ALL_TABLES}, got {self.tables}")
        _check_fields("common", self.common, allow_shared=True)
        for reserved in ("task", "method", "seed", "total_env_steps"):
            if reserved in self.common:
                raise ValueError(f"common: {reserved!r} is set by the runner (budget_env_steps, seeds)")
        for method, ov in self.method_overrides.items():
            if method not in METHODS:
                raise ValueError(f"method_overrides: unknown method {method!r}")
            _check_fields(f"method_overrides[{method!r}]", ov, allow_shared=False)
        missing = set(self.all_tasks()) - set(self.budget_env_steps)
        if missing:
            raise ValueError(f"budget_env_steps has no budget for tasks {sorted(missing)}")
        for task, steps in self.budget_env_steps.items():
            if task not in PAPER_MINUTES:
                raise ValueError(f"budget_env_steps: unknown task {task!r}")
            if int(steps) < 1:
                raise ValueError(f"budget_env_steps[{task!r}] must be >= 1")

    def all_tasks(self) -> tuple[str, ...]:
        """Tasks used by the selected tables, in first-use order."""
        groups = {1: self.table1.tasks, 2: self.table2.tasks, 3: self.table1.tasks, 4: self.table4.tasks}
        tasks: list[str] = []
        for table in self.tables:
            tasks += [t for t in groups[table] if t not in tasks]
        return tuple(tasks)

    def adapt_config(
        self, task: str, method: str, seed: int, overrides: dict[str, Any] | None = None
    ) -> AdaptConfig:
        """The AdaptConfig of one run: defaults < common < method overrides < variant overrides."""
        data: dict[str, Any] = AdaptConfig().to_dict()
        for layer in (self.common, self.method_overrides.get(method, {}), overrides or {}):
            merge_nested(data, layer)
        data.update(
            task=task, method=method, seed=int(seed), total_env_steps=int(self.budget_env_steps[task])
        )
        return AdaptConfig.from_dict(data)

    def budget_table(self) -> list[dict[str, Any]]:
        """Per task: our budget (steps, robot minutes) against the paper's, and the ratio."""
        rows = []
        for task in self.all_tasks():
            steps = int(self.budget_env_steps[task])
            rows.append(
                {
                    "task": task,
                    "env_steps": steps,
                    "robot_minutes": steps / CONTROL_HZ / 60,
                    "paper_minutes": PAPER_MINUTES[task],
                    "paper_env_steps": paper_env_steps(task),
                    "fraction_of_paper": steps / paper_env_steps(task),
                }
            )
        return rows

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)


ALL_TABLES = (1, 2, 3, 4)
"""Every table of the reproduction (the default of a preset's ``tables``)."""


@dataclass(frozen=True)
class PresetRecipe:
    """What one experiment preset fixes that another does not; :meth:`build` adds what every
    preset shares. The presets (``experiments/presets/<name>.py``) are one recipe each plus a
    budget rule, so their differences are these fields and nothing else.

    Attributes:
        name: the preset's name.
        tasks: the default Table 1 tasks (Tables 2 and 4 keep their tasks that are among them).
        methods: the default Table 1 methods.
        episodes_per_round: the default ``AdaptConfig.episodes_per_round`` of every run.
        warmup_episodes: ``AdaptConfig.warmup_episodes`` of every run.
        eval_every_rounds: ``AdaptConfig.eval_every_rounds`` of every run.
        table3_max_samples: ``Table3Config.max_samples``.
        expected_minutes: the preset's wall time on 2 cores (docs/experiments.md), in minutes.
    """

    name: str
    tasks: tuple[str, ...]
    methods: tuple[str, ...]
    episodes_per_round: int
    warmup_episodes: int
    eval_every_rounds: int
    table3_max_samples: int
    expected_minutes: float

    def build(
        self,
        budgets: Callable[[tuple[str, ...]], dict[str, int]],
        *,
        seeds: tuple[int, ...] = (0, 1, 2),
        tasks: tuple[str, ...] | None = None,
        methods: tuple[str, ...] | None = None,
        episodes_per_round: int | None = None,
        tables: tuple[int, ...] = ALL_TABLES,
        common: dict[str, Any] | None = None,
    ) -> ExperimentPreset:
        """The preset for these parameters (None: the recipe's default); ``budgets(tasks)`` gives
        the env steps per task. What every preset shares: the settings common to all methods (the
        noise bound :data:`~unisteer.rl.config.DEFAULT_NOISE_BOUND`, the ``cpu`` SAC preset, one
        pure-human trajectory per round; the learner's settings are the SAC preset's and
        AdaptConfig's defaults, chosen by benchmarks/settings.py), Tables 2 and 4 restricted to the
        preset's tasks, and Table 3's solvers; ``common`` overrides the shared settings."""
        tasks = self.tasks if tasks is None else tasks
        rounds = self.episodes_per_round if episodes_per_round is None else episodes_per_round
        t2, t4 = table2_default(), table4_default()
        t2.tasks = t4.tasks = tuple(t for t in t2.tasks if t in tasks) or tuple(tasks[:1])
        return ExperimentPreset(
            name=self.name,
            seeds=seeds,
            budget_env_steps=budgets(tasks),
            common={
                "episodes_per_round": rounds,
                "warmup_episodes": self.warmup_episodes,
                "eval_every_rounds": self.eval_every_rounds,
                "noise_bound": DEFAULT_NOISE_BOUND,
                "sac_preset": "cpu",
                "pure_human_per_round": 1,
                **(common or {}),
            },
            table1=Table1Config(tasks=tasks, methods=self.methods if methods is None else methods),
            table2=t2,
            table3=Table3Config(
                fixed_point_iters=(4, 8, 16, 32), anderson_iters=(4, 8), max_samples=self.table3_max_samples
            ),
            table4=t4,
            tables=tables,
            expected_minutes=self.expected_minutes,
        )
