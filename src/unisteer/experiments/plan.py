"""Expanding a preset into runs: one run directory per distinct AdaptConfig.

Layout (under the experiment folder ``out``)::

    out/runs/<task>/<label>/seed<k>/     config.json, metrics.jsonl, summary.json, checkpoint.pt, ...

``label`` is the method, followed by ``+key=value`` for every variant override that differs from
that method's configuration in Table 1 (``unisteer+supervision=optimize``,
``unisteer+schedule=rl_only``). A table row whose configuration equals another's (Table 2's
fixed-point row, Table 4's ``sft_then_rl`` row and Table 1's UniSteer row) therefore points at the
same directory and is run once.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from unisteer.adapt.config import AdaptConfig
from unisteer.experiments.config import ExperimentPreset


@dataclass(frozen=True)
class RunSpec:
    """One adaptation run of the reproduction."""

    task: str
    method: str
    seed: int
    label: str
    """Directory name of the configuration (see the module docstring)."""
    config: AdaptConfig = field(compare=False)

    def run_dir(self, out: Path) -> Path:
        return Path(out) / "runs" / self.task / self.label / f"seed{self.seed}"


@dataclass
class Cell:
    """One table row on one task: the runs (one per seed) it aggregates."""

    table: int
    task: str
    row: str
    runs: list[RunSpec]


@dataclass
class Plan:
    """The distinct runs of a preset (in execution order) and which table cells use them."""

    preset: ExperimentPreset
    runs: list[RunSpec]
    cells: list[Cell]

    def cells_of(self, table: int) -> list[Cell]:
        return [c for c in self.cells if c.table == table]


def _format(value: Any) -> str:
    return str(value).lower() if isinstance(value, bool) else str(value)


def _label(base: AdaptConfig, cfg: AdaptConfig) -> str:
    a, b = base.to_dict(), cfg.to_dict()
    diff = sorted(k for k in b if a[k] != b[k] and k not in ("seed",))
    return cfg.method + "".join(f"+{k}={_format(b[k])}" for k in diff)


def build_plan(preset: ExperimentPreset) -> Plan:
    """All runs of the selected tables; Table 3 and Figure 3 need Table 1's runs (UniSteer's at least).

    Raises:
        ValueError: if two different configurations would share a directory.
    """
    by_key: dict[tuple[str, str, int], RunSpec] = {}
    order: list[RunSpec] = []

    def spec(task: str, method: str, seed: int, overrides: dict[str, Any] | None = None) -> RunSpec:
        cfg = preset.adapt_config(task, method, seed, overrides)
        label = _label(preset.adapt_config(task, method, seed), cfg)
        key = (task, label, seed)
        if key in by_key:
            if by_key[key].config != cfg:
                raise ValueError(f"two configurations map to {task}/{label}/seed{seed}")
            return by_key[key]
        by_key[key] = RunSpec(task, method, seed, label, cfg)
        order.append(by_key[key])
        return by_key[key]

    # Seed-major order: an interrupted reproduction has every task and method at the first seeds.
    rows: list[tuple[int, str, str, str, dict[str, Any]]] = []  # (table, task, row, method, overrides)
    t1 = preset.table1
    if 1 in preset.tables or 3 in preset.tables:
        methods = t1.methods if 1 in preset.tables else ("unisteer",)
        rows += [(1, task, m, m, {}) for task in t1.tasks for m in methods]
    for table, ablation in ((2, preset.table2), (4, preset.table4)):
        if table in preset.tables:
            rows += [
                (table, task, r, "unisteer", ov)
                for task in ablation.tasks
                for r, ov in ablation.variants.items()
            ]
    per_cell: dict[int, list[RunSpec]] = {i: [] for i in range(len(rows))}
    for seed in preset.seeds:
        for i, (_, task, _, method, ov) in enumerate(rows):
            per_cell[i].append(spec(task, method, seed, ov))
    cells = [Cell(table, task, row, per_cell[i]) for i, (table, task, row, _, _) in enumerate(rows)]
    return Plan(preset, order, cells)
