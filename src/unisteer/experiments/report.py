"""The results folder of a reproduction, rebuilt from the run directories alone.

Files (``results_dir``)::

    tables.md                  every table, the budget mapping and the targets, with the command
    table1.md ... table4.md    the same tables one per file
    diagnostics.md             learning diagnostics of the Table 1 runs (aggregate.learning_diagnostics)
    runs.md                    every finished Table 1 run on one line (per_run_rows)
    figure3a_composition.png   trajectory composition per round (UniSteer, DSRL, DAgger)
    figure3b_success.png       average success over env steps and over wall-clock time
    summary.json               {method: {task: {split: success}}} (plus the z = 0 reference
                               ``zero_noise``, see experiments.reference) + seeds, budget, human effort,
                               the other tables' numbers and the targets (see build_summary)
    figure3.json, table3_inversion.json   the plotted / tabulated numbers
    table3_inputs.json         the fingerprint of Table 3's inputs (a rebuild with the same
                               corrections reuses table3_inversion.json: :func:`table3_rows`)
    runs/<task>/<label>/seed<k>/{config,summary}.json, metrics.jsonl   raw copies of each run
    runner.jsonl               wall and CPU seconds of every executed run (copied from the experiment folder)
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

from unisteer.experiments import tables as tb
from unisteer.experiments.aggregate import (
    LEGACY_TRIALS,
    MODES,
    SPLITS,
    RunResult,
    Stat,
    average_overall,
    diagnostics_stats,
    eval_success,
    human_stats,
    load_run,
    pure_human_per_round,
    stat,
    success_stats,
    supervision_stats,
    training_time,
)
from unisteer.experiments.config import ExperimentPreset
from unisteer.experiments.inversion_table import (
    Corrections,
    collect_corrections,
    corrections_fingerprint,
    inversion_table,
)
from unisteer.experiments.plan import Cell, Plan
from unisteer.experiments.plots import (
    TIME_TO_80_READINGS,
    effort_per_round,
    plot_composition,
    plot_success_curves,
)
from unisteer.experiments.reference import zero_noise_reference
from unisteer.experiments.runner import RUNNER_LOG, portable

ZERO = "zero_noise"
"""Table 1's learning-free reference column: the base policy decoded from z = 0."""

DIAGNOSTICS = 5
"""Key of the diagnostics section among the numbered tables (written after Table 4)."""
RUNS = 6
"""Key of the run-by-run section (runs.md), written after the diagnostics."""
LAST_K = 3
"""runs.md: the evaluations averaged beside the final one (a supplement; the tables use the final)."""

RAW_FILES = ("config.json", "summary.json", "metrics.jsonl")


def _finished(cell: Cell, out: Path) -> list[RunResult]:
    return [r for r in (load_run(s.run_dir(out)) for s in cell.runs) if r is not None]


def _success_block(
    per_task: dict[str, list[RunResult]], *, which: str = "final", mode: str | None = None
) -> dict[str, Any]:
    block: dict[str, Any] = {t: success_stats(runs, which=which, mode=mode) for t, runs in per_task.items()}
    block["average"] = {"overall": average_overall(per_task, which=which, mode=mode)}
    return block


def _reference_stat(ref: dict[str, Any], split: str) -> Stat:
    """A cached z = 0 reference figure (one deterministic evaluation) with its trial counts
    (written by experiments.reference; older caches: the 20-trial protocol's)."""
    frac = ref.get(split)
    if frac is None:
        return Stat(None, None, 0)
    counts = (ref.get("counts") or {}).get(split) or (
        round(frac * LEGACY_TRIALS[split]),
        LEGACY_TRIALS[split],
    )
    return Stat(float(frac), None, 1, int(counts[0]), int(counts[1]))


def distinct_initial(runs: list[RunResult]) -> list[RunResult]:
    """One run per distinct first evaluation: every run of a task evaluates the same frozen base
    policy on the same trials with the same noise seed, so identical first records are one
    evaluation, not independent trials (pooling them would shrink the interval falsely)."""
    seen: dict[str, RunResult] = {}
    for r in runs:
        key = json.dumps({k: v for k, v in r.initial.items() if k.startswith("eval/")}, sort_keys=True)
        seen.setdefault(key, r)
    return list(seen.values())


def headline_of(runs: dict[str, dict[str, list[RunResult]]]) -> str:
    """The headline mode the runs' final evaluations report: one of MODES, ``legacy`` (old runs:
    one evaluation per method, base and DAgger sampled, DSRL / UniSteer the actor mean) or
    ``mixed`` (runs that disagree)."""
    found = {r.headline for per_task in runs.values() for rs in per_task.values() for r in rs}
    return found.pop() if len(found) == 1 else ("mixed" if found else "mode")


def table1_data(plan: Plan, out: Path) -> dict[str, Any]:
    """Aggregated Table 1: ``success[method|"initial"][task|"average"][split] -> Stat``, training
    time, pure-human trajectories per round, and the runs per method and task (for Figure 3)."""
    cells = plan.cells_of(1)
    tasks = list(dict.fromkeys(c.task for c in cells))
    methods = list(dict.fromkeys(c.row for c in cells))
    runs = {m: {t: [] for t in tasks} for m in methods}
    for c in cells:
        runs[c.row][c.task] = _finished(c, out)
    success = {m: _success_block(runs[m]) for m in methods}
    # The initial policy: every run's first evaluation (the same frozen policy and noise seed).
    # Identical first records are one evaluation repeated (fixed trials, seeds and noise), counted once.
    initial_runs = {t: distinct_initial([r for m in methods for r in runs[m][t]]) for t in tasks}
    success["initial"] = _success_block(initial_runs, which="initial")
    modes = {
        mode: {
            "initial": _success_block(initial_runs, which="initial", mode=mode),
            **{m: _success_block(runs[m], mode=mode) for m in methods},
        }
        for mode in MODES
    }
    refs = zero_noise_reference(plan, out)
    if refs:
        success[ZERO] = {t: {k: _reference_stat(refs[t], k) for k in SPLITS} for t in tasks if t in refs}
        mean = stat([refs[t]["overall"] for t in tasks if t in refs]).mean
        k, n = (
            sum(success[ZERO][t]["overall"].successes for t in tasks if t in refs),
            sum(success[ZERO][t]["overall"].trials for t in tasks if t in refs),
        )
        success[ZERO]["average"] = {"overall": Stat(mean, None, 1, k, n)}  # no seeds to spread over
    budget = {b["task"]: b for b in plan.preset.budget_table()}
    return {
        "tasks": tasks,
        "methods": methods,
        "success": success,
        "time": {m: {t: training_time(runs[m][t]) for t in tasks} for m in methods},
        "pure_human_per_round": {
            m: pure_human_per_round([r for t in tasks for r in runs[m][t]]) for m in methods
        },
        "budget": budget,
        "runs": runs,
        "modes": modes,
        "human": {m: {t: human_stats(runs[m][t]) for t in tasks} for m in methods},
        "headline": headline_of(runs),
    }


def ablation_success(plan: Plan, out: Path, table: int) -> dict[str, Any]:
    cells = plan.cells_of(table)
    tasks = list(dict.fromkeys(c.task for c in cells))
    rows = list(dict.fromkeys(c.row for c in cells))
    per = {r: {t: [] for t in tasks} for r in rows}
    for c in cells:
        per[c.row][c.task] = _finished(c, out)
    return {"tasks": tasks, "success": {r: _success_block(per[r]) for r in rows}, "runs": per}


def table2_data(plan: Plan, out: Path) -> dict[str, dict[str, dict[str, Stat]]]:
    data: dict[str, dict[str, dict[str, Stat]]] = {}
    for c in plan.cells_of(2):
        data.setdefault(c.task, {})[c.row] = supervision_stats(_finished(c, out))
    return data


def _check(name: str, description: str, value: float | None, threshold: str,
           ok: Callable[[float], bool]) -> dict[str, Any]:
    """One target: ``met`` is ``ok(value)``, or None when the value is missing."""
    return {"name": name, "description": description, "value": value, "threshold": threshold,
            "met": None if value is None else bool(ok(value))}


def check_targets(t1: dict[str, Any], preset: ExperimentPreset) -> dict[str, Any]:
    """The issue's headline targets, computed from Table 1's numbers (``met`` is None when the
    runs needed are missing)."""
    tg = preset.targets
    s = t1["success"]

    def avg(method: str) -> float | None:
        return s[method]["average"]["overall"].mean if method in s else None

    def php(method: str) -> float | None:
        return t1["pure_human_per_round"][method].mean if method in t1["pure_human_per_round"] else None

    def ood_mean(method: str) -> float | None:
        if method not in s:
            return None
        vals = [s[method][t]["ood"].mean for t in t1["tasks"] if s[method][t]["ood"].n > 0]
        return sum(vals) / len(vals) if vals and None not in vals else None

    def diff(a: float | None, b: float | None) -> float | None:
        return None if a is None or b is None else a - b

    def human_steps(method: str) -> float | None:
        """Human control steps per run, mean over the tasks (None if a task lacks it)."""
        per_task = t1.get("human", {}).get(method)
        if not per_task:
            return None
        vals = [per_task[t]["human_steps"].mean for t in t1["tasks"] if t in per_task]
        return sum(vals) / len(vals) if vals and None not in vals else None

    def ratio(a: float | None, b: float | None) -> float | None:
        return None if a is None or not b else a / b

    lo, hi = tg.initial_range
    u_php, d_php = php("unisteer"), php("dagger")
    checks = [
        _check("initial_in_range", f"initial policy average Overall in [{lo:.2f}, {hi:.2f}]", avg("initial"),
               f"[{lo:.2f}, {hi:.2f}]", lambda v: lo <= v <= hi),
        _check("unisteer_overall", "UniSteer average Overall success", avg("unisteer"),
               f">= {tg.unisteer_overall:.2f}", lambda v: v >= tg.unisteer_overall),
        *(_check(f"unisteer_minus_{base}", f"UniSteer minus {tb.METHOD_NAMES[base]} (average Overall)",
                 diff(avg("unisteer"), avg(base)), f">= {tg.margin_over_baselines:.2f}",
                 lambda v: v >= tg.margin_over_baselines) for base in ("dsrl", "dagger", "hg_dagger")),
        _check("pure_human_per_round", "UniSteer pure-human trajectories per round"
               + ("" if d_php is None else f" (DAgger: {d_php:.2f})"), u_php,
               f"<= {tg.pure_human_per_round:g}", lambda v: v <= tg.pure_human_per_round),
        _check("unisteer_minus_zero_noise", "UniSteer minus the learning-free base policy at z = 0 "
               "(average Overall)", diff(avg("unisteer"), avg(ZERO)), f">= {tg.zero_noise_margin:.2f}",
               lambda v: v >= tg.zero_noise_margin),
        _check("unisteer_ood", "UniSteer mean OOD over the position-based tasks", ood_mean("unisteer"),
               f">= {tg.unisteer_ood:.2f}", lambda v: v >= tg.unisteer_ood),
        _check("ood_above_dsrl", "UniSteer minus DSRL, mean OOD over the position-based tasks",
               diff(ood_mean("unisteer"), ood_mean("dsrl")), f">= {tg.ood_margin:.2f}",
               lambda v: v >= tg.ood_margin),
        _check("human_steps_vs_dagger", "UniSteer's human control steps per run over DAgger's (mean "
               "over the tasks)", ratio(human_steps("unisteer"), human_steps("dagger")), "< 1",
               lambda v: v < 1),
    ]
    met = [c["met"] for c in checks]
    return {"checks": checks, "all_met": None if None in met else all(met)}


def _stat_tree(x: Any) -> Any:
    if isinstance(x, Stat):
        return x.to_dict()
    if isinstance(x, dict):
        return {k: _stat_tree(v) for k, v in x.items()}
    return x


def build_summary(t1: dict[str, Any], preset: ExperimentPreset, extra: dict[str, Any]) -> dict[str, Any]:
    """``{method: {task: {split: success_fraction}}}`` (task ``average`` = mean of task Overall,
    fold_towel's ID / OOD null), listed in ``methods``; ``spread`` holds the std over seeds in the
    same shape; plus seeds, budget, pure-human trajectories per round, targets and ``extra``."""
    keys = ["initial", *([ZERO] if ZERO in t1["success"] else []), *t1["methods"]]
    out: dict[str, Any] = {"methods": keys}
    spread: dict[str, Any] = {}
    for m in keys:
        out[m] = {t: {k: v.mean for k, v in splits.items()} for t, splits in t1["success"][m].items()}
        spread[m] = {t: {k: v.std for k, v in splits.items()} for t, splits in t1["success"][m].items()}
    out["spread"] = spread
    out["headline"] = t1["headline"]
    out["intervals"] = {
        m: {
            t: {k: v.interval and list(v.interval) for k, v in splits.items()}
            for t, splits in t1["success"][m].items()
        }
        for m in keys
    }
    out["modes"] = {
        mode: {
            c: {t: {k: v.mean for k, v in splits.items()} for t, splits in block.items()}
            for c, block in t1["modes"][mode].items()
        }
        for mode in MODES
    }
    out["human_effort"] = {
        m: {t: {k: v.mean for k, v in hs.items()} for t, hs in per_task.items()}
        for m, per_task in t1["human"].items()
    }
    out["seeds"] = list(preset.seeds)
    out["seeds_finished"] = {m: {t: len(t1["runs"][m][t]) for t in t1["tasks"]} for m in t1["methods"]}
    out["budget"] = {"env_steps": dict(preset.budget_env_steps), "per_task": preset.budget_table()}
    out["pure_human_per_round"] = {m: v.mean for m, v in t1["pure_human_per_round"].items()}
    out["targets"] = check_targets(t1, preset)
    out.update(extra)
    return out


def _copy_raw(plan: Plan, out: Path, results: Path) -> None:
    for spec in plan.runs:
        src = spec.run_dir(out)
        if not (src / "summary.json").exists():
            continue
        dst = results / "runs" / spec.task / spec.label / f"seed{spec.seed}"
        dst.mkdir(parents=True, exist_ok=True)
        for name in RAW_FILES:
            shutil.copy2(src / name, dst / name)
    if (out / RUNNER_LOG).exists():  # a results page names no path of the machine that made it
        recs = runner_records(out)
        lines = [json.dumps({**r, "error": portable(r.get("error"))}) for r in recs]
        (results / RUNNER_LOG).write_text("".join(line + "\n" for line in lines))


def runner_records(out: Path) -> list[dict[str, Any]]:
    """The records of ``out``'s ``runner.jsonl`` (one per executed run attempt), [] without one."""
    path = out / RUNNER_LOG
    return [json.loads(x) for x in path.read_text().splitlines() if x.strip()] if path.exists() else []


def runtime(out: Path) -> dict[str, Any]:
    """Wall seconds of the executed runs (``runner.jsonl``; resumed pieces add up), their CPU
    seconds where recorded (``cpu_seconds_total`` over the ``cpu_records`` that have them: records
    written before the runner measured CPU time have none) and the runs whose latest attempt failed
    and that have not finished since (``failed: {run_dir: error}``)."""
    recs = runner_records(out)
    latest = {r["run_dir"]: r for r in recs}
    failed = {
        d: r.get("error")
        for d, r in latest.items()
        if r.get("status") == "failed" and not (out / d / "summary.json").exists()
    }
    return {
        "runs_executed": len(recs),
        "wall_seconds_total": sum(r["wall_seconds"] for r in recs),
        "cpu_seconds_total": sum(r["cpu_seconds"] for r in recs if r.get("cpu_seconds") is not None),
        "cpu_records": sum(r.get("cpu_seconds") is not None for r in recs),
        "failed": failed,
    }


def run_seconds(out: Path) -> dict[str, dict[str, float | None]]:
    """``{"wall": s, "cpu": s}`` per run directory (relative to ``out``, as ``runner.jsonl`` names
    it), each summed over its executions (a resumed run's pieces add up; a failed attempt counts
    too); ``cpu`` is None when any execution has no CPU time on record."""
    walls: dict[str, float] = {}
    cpus: dict[str, float | None] = {}
    for r in runner_records(out):
        d, cpu = r["run_dir"], r.get("cpu_seconds")
        walls[d] = walls.get(d, 0.0) + float(r["wall_seconds"])
        before = cpus.get(d, 0.0)
        cpus[d] = None if cpu is None or before is None else before + float(cpu)
    return {d: {"wall": walls[d], "cpu": cpus[d]} for d in walls}


def per_run_rows(t1: dict[str, Any], out: Path) -> list[dict[str, Any]]:
    """One dict per finished Table 1 run, seed-major, then the plan's task and method order:
    ``seed, task, method, mode, sample, ood`` (final fractions; ``ood`` None for a task without
    that split), ``mode_last`` (the mean Overall in ``mode`` of its last :data:`LAST_K`
    evaluations after the base policy's: how much the final snapshot is the run's level),
    ``human_steps`` (sum of the rounds' ``human/steps``), ``wall_seconds`` and ``cpu_seconds``
    (:func:`run_seconds`; None where not on record)."""
    seconds = run_seconds(out)
    rows = []
    for t in t1["tasks"]:
        for m in t1["methods"]:
            for r in t1["runs"][m][t]:
                rel = r.run_dir.relative_to(out).as_posix() if r.run_dir.is_relative_to(out) else None
                last = [eval_success(e, "overall", mode="mode", method=r.method)
                        for e in r.evals[1:][-LAST_K:]]
                rows.append({
                    "seed": r.seed, "task": t, "method": m,
                    "mode": r.success("overall", mode="mode"), "sample": r.success("overall", mode="sample"),
                    "mode_last": None if not last or None in last else sum(last) / len(last),
                    "ood": r.success("ood", mode="mode"),
                    "human_steps": int(sum(x.get("human/steps", 0) for x in r.rounds)),
                    "wall_seconds": seconds[rel]["wall"] if rel in seconds else None,
                    "cpu_seconds": seconds[rel]["cpu"] if rel in seconds else None,
                })
    return sorted(rows, key=lambda x: x["seed"])  # stable: the plan's order within a seed


def base_fingerprints(t1: dict[str, Any]) -> dict[str, dict[str, list[str]]]:
    """``{task: {fingerprint: ["method/seedN", ...]}}``: which frozen base every finished Table 1
    run ran on (``policy_sha256_before``, :func:`unisteer.adapt.checkpoint.policy_fingerprint`). A fair
    comparison has one fingerprint per task."""
    out: dict[str, dict[str, list[str]]] = {}
    for t in t1["tasks"]:
        for m in t1["methods"]:
            for r in t1["runs"][m][t]:
                fp = str(r.summary.get("policy_sha256_before"))
                out.setdefault(t, {}).setdefault(fp, []).append(f"{m}/seed{r.seed}")
    return out


def _base_lines(bases: dict[str, dict[str, list[str]]]) -> list[str]:
    lines = ["## Base policies (sha256 of the frozen base's state dict, per run)", "",
             "| task | fingerprint | runs |", "|---|---|---|"]
    for task, fps in bases.items():
        for fp, runs in fps.items():
            lines.append(f"| {task} | `{fp[:16]}…` | {len(runs)}: {', '.join(runs)} |")
    if any(len(fps) > 1 for fps in bases.values()):
        lines += ["", "**More than one base on a task**: those runs are not comparable across bases."]
    return lines + [""]


def _report_table1(t1: dict[str, Any], n: int, results: Path, files: dict[int, str],
                   extra: dict[str, Any], out: Path) -> None:
    """Table 1, Figure 3 (composition, success curves, the human's effort) and the diagnostics."""
    files[1] = tb.table1(t1, n)
    fig_a = plot_composition(
        {m: [r for runs in t1["runs"][m].values() for r in runs] for m in t1["methods"]},
        results / "figure3a_composition.png",
    )
    fig_b = plot_success_curves(t1["runs"], results / "figure3b_success.png")
    files[1] += "\n\n" + tb.time_to_80_table(fig_b)
    for key in TIME_TO_80_READINGS:
        extra[key] = {m: {x: fig_b[x][m][key] for x in fig_b if m in fig_b[x]} for m in t1["methods"]}
    human = {m: effort_per_round([r for rs in t1["runs"][m].values() for r in rs]) for m in t1["methods"]}
    (results / "figure3.json").write_text(json.dumps({"composition": fig_a, "success": fig_b,
                                                      "human_per_round": human}))
    diag = {t: {m: diagnostics_stats(t1["runs"][m][t]) for m in t1["methods"]} for t in t1["tasks"]}
    files[DIAGNOSTICS] = tb.diagnostics_table(diag, n)
    extra["diagnostics"] = _stat_tree(diag)
    files[RUNS] = tb.per_run_table(per_run_rows(t1, out), LAST_K)


TABLE3_ROWS, TABLE3_INPUTS = "table3_inversion.json", "table3_inputs.json"


def table3_rows(sets: list[Corrections], preset: ExperimentPreset, results: Path) -> list[dict[str, Any]]:
    """Table 3's rows for the corrections ``sets``: those of ``results`` when its
    ``table3_inputs.json`` holds the same :func:`corrections_fingerprint` (rebuilding a report
    does not invert the same corrections again; the timings are then that earlier build's), else
    computed now and written with their fingerprint. A cache that does not parse is recomputed."""
    key = corrections_fingerprint(sets, preset.table3)
    rows_path, key_path = results / TABLE3_ROWS, results / TABLE3_INPUTS
    if rows_path.exists() and key_path.exists():
        try:
            cached = json.loads(key_path.read_text()).get("fingerprint")
            rows = json.loads(rows_path.read_text())
        except (ValueError, AttributeError):  # a damaged cache
            cached, rows = None, None  # computed again below
        if cached == key and isinstance(rows, list):
            return rows
    rows = inversion_table(sets, preset.table3)
    rows_path.write_text(json.dumps(rows, indent=2))
    key_path.write_text(json.dumps({"fingerprint": key}) + "\n")
    return rows


def _report_tables_2_to_4(plan: Plan, out: Path, t1: dict[str, Any] | None, results: Path,
                          files: dict[int, str], extra: dict[str, Any]) -> None:
    """Tables 2 (supervision), 3 (inversion of the Table 1 UniSteer runs' corrections), 4 (schedules)."""
    preset, n = plan.preset, len(plan.preset.seeds)
    if 2 in preset.tables:
        t2 = table2_data(plan, out)
        files[2] = tb.table2(t2, n)
        extra["table2"] = _stat_tree(t2)
    if 3 in preset.tables and t1 is not None and "unisteer" in t1["runs"]:
        dirs = [r.run_dir for runs in t1["runs"]["unisteer"].values() for r in runs]
        rows = table3_rows(collect_corrections(dirs), preset, results)
        files[3] = tb.table3(rows)
        extra["table3"] = rows
    if 4 in preset.tables:
        t4 = ablation_success(plan, out, 4)
        files[4] = tb.table4(t4, n)
        extra["table4"] = _stat_tree(t4["success"])


def _table_titles(headline: str) -> dict[int, str]:
    return {
        1: f"Table 1: success after adaptation (%, mean ± std over seeds; (+d) vs the initial policy; "
        f"[95% Wilson interval of the trials pooled over seeds]; headline mode: `{headline}`)",
        2: "Table 2: action-to-noise supervision strategies (UniSteer)",
        3: "Table 3: inversion of all collected corrections (normalised action units)",
        4: "Table 4: training schedules (UniSteer, success %)",
        DIAGNOSTICS: "Learning diagnostics of the Table 1 runs (not in the paper; see docs/experiments.md)",
        RUNS: "Table 1 run by run",
    }


def _write_table_files(files: dict[int, str], titles: dict[int, str], results: Path) -> list[str]:
    """One Markdown file per table; returns their sections for ``tables.md`` (Figure 3 after Table 1)."""
    sections: list[str] = []
    for i, body in sorted(files.items()):
        name = {DIAGNOSTICS: "diagnostics.md", RUNS: "runs.md"}.get(i, f"table{i}.md")
        (results / name).write_text(f"## {titles[i]}\n\n{body}\n")
        sections += [f"## {titles[i]}", "", body, ""]
        if i == 1:
            sections += ["![Figure 3a](figure3a_composition.png)", "",
                         "![Figure 3b](figure3b_success.png)", ""]
    return sections


def _runtime_lines(rt: dict[str, Any]) -> list[str]:
    lines = []
    if rt["failed"]:
        lines += ["## Failed runs (not in the tables above; retried by `--resume`)", ""]
        lines += [f"- `{d}`: {err}" for d, err in sorted(rt["failed"].items())] + [""]
    total = rt["wall_seconds_total"] / 60
    line = f"Runs executed: {rt['runs_executed']}, total run wall time {total:.1f} min"
    if rt["cpu_records"]:
        line += (f"; CPU time {rt['cpu_seconds_total'] / 60:.1f} min over the {rt['cpu_records']} "
                 "executions that recorded it")
    return lines + [line + ".", ""]


def build_report(plan: Plan, out: Path, results: Path, *, command: str = "") -> dict[str, Any]:
    """Write the results folder (module docstring) for the runs under ``out``; returns summary.json."""
    out, results = Path(out), Path(results)
    results.mkdir(parents=True, exist_ok=True)
    preset = plan.preset
    sections = [f"# Paper reproduction: preset `{preset.name}`", ""]
    if command:
        sections += ["Command:", "", "```", command, "```", ""]
    sections += ["## Interaction budget (the same for every method)", "",
                 tb.budget_table(preset.budget_table()), ""]
    extra: dict[str, Any] = {"preset": preset.name, "command": command, "runtime": runtime(out)}
    files: dict[int, str] = {}
    t1 = table1_data(plan, out) if (1 in preset.tables or 3 in preset.tables) else None
    if 1 in preset.tables and t1 is not None:
        _report_table1(t1, len(preset.seeds), results, files, extra, out)
        extra["base_fingerprints"] = base_fingerprints(t1)
        sections += _base_lines(extra["base_fingerprints"])
    _report_tables_2_to_4(plan, out, t1, results, files, extra)
    headline = t1["headline"] if t1 is not None else "mode"
    sections += _write_table_files(files, _table_titles(headline), results)
    summary = extra
    if t1 is not None:
        summary = build_summary(t1, preset, extra)
        sections += ["## Targets (computed from the runs above)", "",
                     tb.targets_table(summary["targets"]), ""]
    sections += _runtime_lines(extra["runtime"])
    (results / "tables.md").write_text("\n".join(sections))
    (results / "summary.json").write_text(json.dumps(summary, indent=2))
    _copy_raw(plan, out, results)
    return summary
