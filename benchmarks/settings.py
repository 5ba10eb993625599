"""Which learner settings make noise-space SAC learn: DSRL and UniSteer under families of settings.

    .venv/bin/python benchmarks/settings.py                                   # the committed run
    .venv/bin/python benchmarks/settings.py --families landed anchored --tasks pick_spoon --seeds 0

Every run is an ordinary ``unisteer adapt`` run (the experiment runner's process pool, resumable)
at the ``full`` experiment preset's budget for its task, on the same base policy, evaluation
protocol and evaluation modes for every family and method. A family is a set of AdaptConfig
overrides (:data:`FAMILIES`); each names the anchor it follows. Per run the benchmark keeps the
success curve (both evaluation modes), alpha, the actor's entropy against the uniform box's, the
critic's Q against the Monte-Carlo return of the same transitions, the human's share, wall time and
SAC updates per second. Finished runs' small records go to ``<results>/runs/`` as each finishes (so
an interrupted benchmark resumes from a fresh clone with the committed records), then the table
(``settings.md``), the JSON (``settings.json``) and the curves (``settings.png``) are written.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from machine import cpu_model
from unisteer.adapt.config import AdaptConfig
from unisteer.adapt.metrics import read_metrics
from unisteer.eval.intervals import wilson
from unisteer.experiments.config import PAPER_MINUTES, ExperimentPreset, Table1Config
from unisteer.experiments.plan import Plan, RunSpec
from unisteer.experiments.runner import execute_plan, is_finished

LANDED = {
    "backup_entropy": True,
    "utd_ratio": 2,
    "burst_updates": 0,
    "noise_param": "full",
    "reward": "success",
    "discount": "chunk",
    "num_critics": 2,
    "critic_reduction": "min",
    "init_temperature": 1.0,
    "actor_update_every": 1,
    "intervention_batch_fraction": 0.0,
}
"""The learner of the landed reproduction (docs/results/paper)."""

ANCHORED = {
    **LANDED,
    "backup_entropy": False,
    "utd_ratio": 20,
    "burst_updates": 1000,
    "reward": "minus_one",
    "discount": "step",
}
"""dsrl_pi0's sim recipe at 2-core sizes: hard backup, UTD 20, an update burst after the first
trajectories, -1 per chunk, gamma per control step; 2 critics with min (10 with mean run at a
quarter of the speed on 2 cores: docs/rl.md)."""

FAMILIES: dict[str, dict[str, Any]] = {
    "landed": LANDED,
    "anchored": ANCHORED,
    "anchored_tied": {**ANCHORED, "noise_param": "tied"},
    "anchored_alpha001": {**ANCHORED, "init_temperature": 0.01},
    "anchored_mix": {**ANCHORED, "intervention_batch_fraction": 0.5},
}
"""Family name -> AdaptConfig overrides. ``anchored_mix`` (HIL-SERL's 50/50 batches) only changes
UniSteer; it is skipped for DSRL."""

HUMAN_ONLY = {"anchored_mix"}
SCALE = 1 / 27
"""The ``full`` preset's budget: the paper's minutes per task x 1/27 (3 000-6 700 env steps)."""


def budget(task: str, scale: float) -> int:
    return int(round(PAPER_MINUTES[task] * 60 * 30 * scale, -2))


def build(families: list[str], methods: list[str], tasks: list[str], seeds: list[int], scale: float) -> Plan:
    runs: list[RunSpec] = []
    for family in families:
        for method in methods:
            if family in HUMAN_ONLY and method != "unisteer":
                continue
            for task in tasks:
                for seed in seeds:
                    cfg = AdaptConfig(
                        task=task,
                        method=method,
                        seed=seed,
                        total_env_steps=budget(task, scale),
                        episodes_per_round=8,
                        warmup_episodes=4,
                        eval_every_rounds=1,
                        pure_human_per_round=1,
                        **FAMILIES[family],
                    )
                    runs.append(RunSpec(task, method, seed, f"{family}/{method}", cfg))
    preset = ExperimentPreset(
        name="settings",
        seeds=tuple(seeds),
        budget_env_steps={t: budget(t, scale) for t in tasks},
        table1=Table1Config(tasks=tuple(tasks), methods=tuple(methods)),
        tables=(1,),
    )
    return Plan(preset, runs, [])


def box_entropy(cfg: AdaptConfig) -> float:
    """Entropy (nats) of the uniform distribution on the actor's box ``(-b, b)^D``."""
    dim = 7 * (1 if cfg.noise_param == "tied" else 16)
    return dim * math.log(2 * cfg.noise_bound)


def extract(cfg: AdaptConfig, family: str, run_dir: Path) -> dict[str, Any]:
    """The small record of one finished run (what the table and the curves need)."""
    evals, rounds = read_metrics(run_dir, "eval"), read_metrics(run_dir, "round")
    summary = json.loads((run_dir / "summary.json").read_text())

    def ev(r: dict[str, Any]) -> dict[str, Any]:
        keys = (
            "overall",
            "id",
            "ood",
            "mode/overall",
            "sample/overall",
            "mode/overall_successes",
            "mode/overall_trials",
            "sample/overall_successes",
            "sample/overall_trials",
        )
        return {
            "env_steps": r["env_steps"],
            "policy": r.get("eval/policy"),
            **{k: r.get(f"eval/{k}") for k in keys},
        }

    def rd(r: dict[str, Any]) -> dict[str, Any]:
        keys = (
            "train/alpha",
            "train/entropy",
            "train/q_mean",
            "train/target_q_mean",
            "train/mean_z_abs_mean",
            "diag/q_episode",
            "diag/mc_return",
            "human/chunk_fraction",
            "human/steps",
            "human/interventions",
            "rollout/pure_human",
            "rollout/mixed",
            "rollout/success_rate",
            "train/num_updates",
            "train/update_seconds",
        )
        return {
            "env_steps": r["env_steps"],
            "train_seconds": r.get("train_seconds"),
            **{k: r.get(k) for k in keys},
        }

    return {
        "task": cfg.task,
        "method": cfg.method,
        "seed": cfg.seed,
        "family": family,
        "overrides": FAMILIES[family],
        "budget": cfg.total_env_steps,
        "box_entropy": box_entropy(cfg),
        "evals": [ev(r) for r in evals],
        "rounds": [rd(r) for r in rounds],
        "wall_seconds": rounds[-1].get("wall_seconds") if rounds else None,
        "policy_frozen": summary["policy_frozen"],
    }


def record_path(results: Path, spec: RunSpec) -> Path:
    return results / "runs" / spec.task / spec.label / f"seed{spec.seed}.json"


def execute_and_record(
    config: dict[str, Any], run_dir: str, runs_dir: str, resume: bool, progress: bool, *, results: str
) -> float:
    """The runner's ``execute``, then the run's small record written at once (in the worker), so a
    killed benchmark keeps every finished run (run directories are
    ``work/runs/<task>/<family>/<method>/seed<k>``)."""
    from unisteer.experiments.runner import _execute

    seconds = _execute(config, run_dir, runs_dir, resume, progress)
    cfg = AdaptConfig.from_dict(config)
    family = Path(run_dir).parent.parent.name
    spec = RunSpec(cfg.task, cfg.method, cfg.seed, f"{family}/{cfg.method}", cfg)
    out = record_path(Path(results), spec)
    out.parent.mkdir(parents=True, exist_ok=True)
    record = extract(cfg, family, Path(run_dir))
    record["run_seconds"] = seconds
    out.write_text(json.dumps(record, indent=1))
    return seconds


# ----------------------------------------------------------------------------------------- report
def _first(rows: list[dict[str, Any]], key: str, after: float) -> float | None:
    for r in rows:
        if r["env_steps"] >= after and r.get(key) is not None:
            return r[key]
    return None


def _last(rows: list[dict[str, Any]], key: str) -> float | None:
    vals = [r[key] for r in rows if r.get(key) is not None]
    return vals[-1] if vals else None


def pooled(evals: list[dict[str, Any]], mode: str) -> tuple[int, int] | None:
    """``(successes, trials)`` of one evaluation mode pooled over seeds (None if not recorded)."""
    counts = [(e.get(f"{mode}/overall_successes"), e.get(f"{mode}/overall_trials")) for e in evals]
    if any(k is None or n is None for k, n in counts):
        return None
    return sum(k for k, _ in counts), sum(n for _, n in counts)


def _ci(count: tuple[int, int] | None) -> str:
    if count is None:
        return ""
    lo, hi = wilson(*count)
    return f" [{100 * lo:.0f}, {100 * hi:.0f}]"


def _ms(values: list[float | None], scale: float = 100.0, digits: int = 0) -> str:
    vals = [v for v in values if v is not None]
    if not vals:
        return "-"
    m = scale * float(np.mean(vals))
    if len(vals) == 1:
        return f"{m:.{digits}f}"
    return f"{m:.{digits}f} ± {scale * float(np.std(vals, ddof=1)):.{digits}f}"


def summarise(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (family, method, task): final success in both modes, the base references, and
    the learner diagnostics at the first quarter and at the end of the budget."""
    rows = []
    keys = sorted(
        {(r["family"], r["method"], r["task"]) for r in records},
        key=lambda k: (list(FAMILIES).index(k[0]), k[1], k[2]),
    )
    for family, method, task in keys:
        rs = [r for r in records if (r["family"], r["method"], r["task"]) == (family, method, task)]
        finals = [r["evals"][-1] for r in rs]
        bases = [r["evals"][0] for r in rs]
        quarter = [0.25 * r["budget"] for r in rs]

        def per(fn: Any, rs: list[dict[str, Any]] = rs, quarter: list[float] = quarter) -> list[Any]:
            return [fn(r, q) for r, q in zip(rs, quarter, strict=True)]

        q_end = per(lambda r, q: _last(r["rounds"], "diag/q_episode"))
        mc_end = per(lambda r, q: _last(r["rounds"], "diag/mc_return"))
        ratio = [
            None if (a is None or b is None or abs(b) < 1e-9) else a / b
            for a, b in zip(q_end, mc_end, strict=True)
        ]
        upd = per(lambda r, q: _last(r["rounds"], "train/num_updates"))
        train_s = per(lambda r, q: _last(r["rounds"], "train/update_seconds"))
        rows.append(
            {
                "family": family,
                "method": method,
                "task": task,
                "seeds": len(rs),
                "final_mode_pooled": pooled(finals, "mode"),
                "final_sample_pooled": pooled(finals, "sample"),
                # The base policy and its evaluation are the same for every seed: one run's 20 trials.
                "base_mode_pooled": pooled(bases[:1], "mode"),
                "base_sample_pooled": pooled(bases[:1], "sample"),
                "final_mode": [f.get("mode/overall", f.get("overall")) for f in finals],
                "final_sample": [f.get("sample/overall") for f in finals],
                "base_mode": [b.get("mode/overall") for b in bases],
                "base_sample": [b.get("sample/overall", b.get("overall")) for b in bases],
                "alpha_quarter": per(lambda r, q: _first(r["rounds"], "train/alpha", q)),
                "alpha_end": per(lambda r, q: _last(r["rounds"], "train/alpha")),
                "entropy_quarter": per(lambda r, q: _first(r["rounds"], "train/entropy", q)),
                "entropy_end": per(lambda r, q: _last(r["rounds"], "train/entropy")),
                "box_entropy": rs[0]["box_entropy"],
                "q_end": q_end,
                "mc_end": mc_end,
                "q_over_mc_end": ratio,
                "mean_z_end": per(lambda r, q: _last(r["rounds"], "train/mean_z_abs_mean")),
                "human_fraction": per(
                    lambda r, q: float(np.mean([x["human/chunk_fraction"] or 0.0 for x in r["rounds"]]))
                ),
                "updates_per_train_second": [
                    None if not (u and s) else u / s for u, s in zip(upd, train_s, strict=True)
                ],
                "wall_minutes": [r["run_seconds"] / 60 for r in rs],
            }
        )
    return rows


def to_markdown(rows: list[dict[str, Any]], meta: dict[str, Any]) -> str:
    lines = [
        "# Learner settings: does noise-space SAC learn?",
        "",
        "Commands (each ran the runs it lists; the report is rebuilt from every record under `runs/`):",
        "",
        *[f"- `{c['command']}`: {c['runs']} runs, {c['minutes']:.0f} min wall" for c in meta["invocations"]],
        "",
        f"Machine: {meta['machine']}; other jobs shared the cores during the runs, so the wall times "
        "(`min`) and update rates (`upd/s`) are upper and lower bounds of a free machine's.",
        "",
        "Each cell: mean ± sample std over the seeds, then the 95 % Wilson interval of the trials pooled "
        "over "
        "the seeds (3 seeds x 20 trials = 60; for the base, which every seed evaluates identically, its 20). "
        "Success in % (Overall, the evaluation protocol of "
        "docs/envs.md under the deployment shift) in both evaluation modes: `mode` (actor mean; the base "
        "policy at z = 0) and `sample` (actor sample; the base policy with z ~ N(0, I)); `base` is every "
        "run's evaluation before learning. alpha and entropy (nats, against the uniform box's) at the first "
        "round past a quarter of the budget and at the end; Q/MC: the critic's mean Q over the last "
        "round's stored transitions divided by their Monte-Carlo return.",
        "",
        "Families: "
        + "; ".join(
            f"`{k}` = {json.dumps(v, sort_keys=True)}"
            for k, v in FAMILIES.items()
            if k in {r["family"] for r in rows}
        ),
        "",
        "| family | method | task | final mode | final sample | base z=0 | base N(0,I) | alpha 1/4 -> end "
        "| entropy 1/4 -> end (box) | Q / MC end | human % | upd/s | min |",
        "|---|---|---|---:|---:|---:|---:|---|---|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['family']} | {r['method']} | {r['task']} "
            f"| {_ms(r['final_mode'])}{_ci(r['final_mode_pooled'])} "
            f"| {_ms(r['final_sample'])}{_ci(r['final_sample_pooled'])} "
            f"| {_ms(r['base_mode'])}{_ci(r['base_mode_pooled'])} "
            f"| {_ms(r['base_sample'])}{_ci(r['base_sample_pooled'])} "
            f"| {_ms(r['alpha_quarter'], 1, 3)} -> {_ms(r['alpha_end'], 1, 3)} "
            f"| {_ms(r['entropy_quarter'], 1, 0)} -> {_ms(r['entropy_end'], 1, 0)} ({r['box_entropy']:.0f}) "
            f"| {_ms(r['q_over_mc_end'], 1, 2)} | {_ms(r['human_fraction'])} "
            f"| {_ms(r['updates_per_train_second'], 1, 0)} | {_ms(r['wall_minutes'], 1, 1)} |"
        )
    return "\n".join(lines) + "\n"


def plot(records: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [
        ("success (mode)", "evals", "mode/overall"),
        ("alpha", "rounds", "train/alpha"),
        ("entropy / box", "rounds", "train/entropy"),
        ("Q - MC return", "rounds", None),
    ]
    groups = sorted({(r["family"], r["method"]) for r in records})
    tasks = sorted({r["task"] for r in records})
    fig, axes = plt.subplots(
        len(tasks), len(panels), figsize=(4 * len(panels), 3 * len(tasks)), squeeze=False
    )
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ti, task in enumerate(tasks):
        for pi, (title, kind, key) in enumerate(panels):
            ax = axes[ti][pi]
            for gi, (family, method) in enumerate(groups):
                for k, r in enumerate(
                    x for x in records if (x["family"], x["method"], x["task"]) == (family, method, task)
                ):
                    rows = r[kind]
                    xs = [row["env_steps"] for row in rows]
                    if key is None:
                        ys = [
                            None
                            if row.get("diag/q_episode") is None
                            else row["diag/q_episode"] - row["diag/mc_return"]
                            for row in rows
                        ]
                    elif key == "train/entropy":
                        ys = [None if row.get(key) is None else row[key] / r["box_entropy"] for row in rows]
                    else:
                        ys = [
                            row.get(key, row.get("overall")) if key == "mode/overall" else row.get(key)
                            for row in rows
                        ]
                    pts = [(x, y) for x, y in zip(xs, ys, strict=True) if y is not None]
                    if pts:
                        ax.plot(
                            *zip(*pts, strict=True),
                            color=colors[gi % len(colors)],
                            alpha=0.7,
                            label=f"{family}/{method}" if k == 0 else None,
                            marker="." if kind == "evals" else None,
                        )
            ax.set_title(f"{task}: {title}", fontsize=9)
            ax.set_xlabel("env steps", fontsize=8)
            if key == "train/alpha":
                ax.set_yscale("log")
    axes[0][0].legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--families", nargs="+", default=list(FAMILIES), choices=list(FAMILIES))
    p.add_argument("--methods", nargs="+", default=["dsrl", "unisteer"], choices=["dsrl", "unisteer"])
    p.add_argument("--tasks", nargs="+", default=["pick_spoon", "insert_square"], choices=list(PAPER_MINUTES))
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    p.add_argument("--budget-scale", type=float, default=SCALE, help="fraction of the paper's minutes")
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument(
        "--work", type=Path, default=Path("runs/bench/settings"), help="run directories (not committed)"
    )
    p.add_argument("--runs", type=Path, default=Path("runs"), help="cache of demos and base policies")
    p.add_argument("--results", type=Path, default=Path("docs/results/settings"))
    p.add_argument("--report-only", action="store_true", help="only rebuild the report from the records")
    args = p.parse_args(argv)
    if not args.budget_scale > 0:
        raise SystemExit("--budget-scale must be > 0")
    args.results.mkdir(parents=True, exist_ok=True)
    plan = build(args.families, args.methods, args.tasks, args.seeds, args.budget_scale)
    start = time.perf_counter()
    todo = [s for s in plan.runs if not record_path(args.results, s).exists()]
    if todo and not args.report_only:
        sub = Plan(plan.preset, todo, [])
        execute = functools.partial(execute_and_record, results=str(args.results))
        outcomes = execute_plan(
            sub, args.work, runs_dir=args.runs, resume=True, jobs=args.jobs, execute=execute
        )
        for o in outcomes:
            if o.status == "failed":
                print(f"FAILED {o.run_dir}: {o.error}", file=sys.stderr)
    for spec in plan.runs:  # refresh the records of run directories present here (cheap, idempotent)
        run_dir = spec.run_dir(args.work)
        if is_finished(run_dir) and record_path(args.results, spec).exists():
            old = json.loads(record_path(args.results, spec).read_text())
            new = extract(spec.config, spec.label.split("/")[0], run_dir)
            new["run_seconds"] = old.get("run_seconds")
            record_path(args.results, spec).write_text(json.dumps(new, indent=1))
    # The report covers every record under <results>/runs, this invocation's and earlier ones'.
    records = [json.loads(p.read_text()) for p in sorted((args.results / "runs").glob("*/*/*/seed*.json"))]
    records = [r for r in records if r["family"] in FAMILIES]
    if not records:
        raise SystemExit("no finished runs to report")
    argv_txt = " ".join(sys.argv[1:]) if argv is None else " ".join(argv)
    # The invocations that ran the recorded runs, oldest first (a --report-only rebuild adds none).
    out_json = args.results / "settings.json"
    invocations = json.loads(out_json.read_text()).get("invocations", []) if out_json.exists() else []
    if todo and not args.report_only:
        invocations.append({
            "command": f"OMP_NUM_THREADS=1 .venv/bin/python benchmarks/settings.py {argv_txt}".strip(),
            "runs": len(todo),
            "minutes": (time.perf_counter() - start) / 60,
        })
    meta = {
        "invocations": invocations,
        "machine": f"{cpu_model()}, {__import__('os').cpu_count()} cores, no GPU",
    }
    rows = summarise(records)
    (args.results / "settings.json").write_text(
        json.dumps({"invocations": invocations, "meta": meta, "families": FAMILIES, "rows": rows}, indent=1)
    )
    (args.results / "settings.md").write_text(to_markdown(rows, meta))
    plot(records, args.results / "settings.png")
    print(to_markdown(rows, meta))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
