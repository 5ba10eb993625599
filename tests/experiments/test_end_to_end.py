"""A reduced preset end to end through the CLI: runs, tables, PNGs, summary.json, --resume.

One seed (UniSteer and DSRL on pick_spoon): the aggregation over seeds is checked number by number
on fabricated runs in test_report.py; this test is about the pipeline."""

from __future__ import annotations

import json

import numpy as np
import pytest

from unisteer.adapt.metrics import read_metrics
from unisteer.cli import main
from unisteer.experiments.plan import build_plan
from unisteer.experiments.presets import get_preset
from unisteer.experiments.runner import RUNNER_LOG, _execute, execute_plan

ARGS = [
    "--tasks",
    "pick_spoon",
    "--methods",
    "unisteer,dsrl",
    "--seeds",
    "0",
    "--budget",
    "200",
    "--tables",
    "1,3",
    "--set",
    "base=task",
]


@pytest.mark.slow
def test_reduced_preset_end_to_end_and_resume(tmp_path, exp_runs_dir, capsys):
    out, results = tmp_path / "exp", tmp_path / "results"
    base = ["experiment", "paper", "--preset", "quick", "--out", str(out), "--results", str(results)]
    argv = [*base, *ARGS, "--runs", str(exp_runs_dir), "--no-progress"]
    assert main(argv) == 0
    plan = build_plan(
        get_preset(
            "quick",
            tasks=("pick_spoon",),
            methods=("unisteer", "dsrl"),
            seeds=(0,),
            budget=200,
            tables=(1, 3),
            common={"base": "task"},
        )
    )
    assert len(plan.runs) == 2
    for name in (
        "tables.md",
        "table1.md",
        "table3.md",
        "summary.json",
        "figure3a_composition.png",
        "figure3b_success.png",
        "table3_inversion.json",
    ):
        assert (results / name).stat().st_size > 0, name
    for png in ("figure3a_composition.png", "figure3b_success.png"):
        assert (results / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    # summary.json matches the run directories' own metrics.
    summary = json.loads((results / "summary.json").read_text())
    assert summary["methods"] == ["initial", "zero_noise", "unisteer", "dsrl"] and summary["seeds"] == [0]
    # The learning-free reference was evaluated once, on the same protocol.
    (ref_file,) = (out / "reference").glob("pick_spoon-*.json")
    ref = json.loads(ref_file.read_text())
    fractions = {k: ref[k] for k in ("id", "ood", "overall")}
    assert summary["zero_noise"]["pick_spoon"] == fractions and 0.0 <= ref["overall"] <= 1.0
    assert ref["counts"]["overall"] == [round(20 * ref["overall"]), 20]
    # the runs' own z = 0 evaluation of the base policy (mode "mode") is that same evaluation
    assert summary["modes"]["mode"]["initial"]["pick_spoon"] == pytest.approx(fractions)
    for method in ("unisteer", "dsrl"):
        for d in (r.run_dir(out) for r in plan.runs if r.method == method):
            first = read_metrics(d, "eval")[0]
            assert first["eval/policy"] == "base" and first["eval/headline"] == "mode"
            assert {f"eval/{m}/overall_trials" for m in ("mode", "sample")} <= set(first)
    for method in ("unisteer", "dsrl"):
        dirs = [r.run_dir(out) for r in plan.runs if r.method == method]
        finals = [read_metrics(d, "eval")[-1] for d in dirs]
        for split in ("id", "ood", "overall"):
            assert summary[method]["pick_spoon"][split] == pytest.approx(
                np.mean([f[f"eval/{split}"] for f in finals])
            )
        assert summary[method]["average"]["overall"] == pytest.approx(
            summary[method]["pick_spoon"]["overall"]
        )
        assert all(f["env_steps"] >= 200 for f in finals)
        rounds = [r for d in dirs for r in read_metrics(d, "round")]
        assert rounds, method
        per_run = [np.mean([r["rollout/pure_human"] for r in read_metrics(d, "round")]) for d in dirs]
        assert summary["pure_human_per_round"][method] == pytest.approx(np.mean(per_run))
    assert summary["pure_human_per_round"]["dsrl"] == 0.0
    assert {c["name"] for c in summary["targets"]["checks"]} >= {"unisteer_overall", "pure_human_per_round"}
    # Table 3: every correction the UniSteer runs collected, once per solver setting.
    corrections = sum(
        json.loads((r.run_dir(out) / "summary.json").read_text())["correction_rows"]
        for r in plan.runs
        if r.method == "unisteer"
    )
    rows = json.loads((results / "table3_inversion.json").read_text())
    assert corrections > 0 and [r["samples"] for r in rows] == [corrections] * 6
    assert [(r["solver"], r["M"]) for r in rows][:4] == [("fixed_point", m) for m in (4, 8, 16, 32)]
    assert rows[3]["loss_median"] <= rows[0]["loss_median"]  # more iterations, no worse
    # Raw JSONL copied beside the tables.
    assert len(list((results / "runs").rglob("metrics.jsonl"))) == 2

    # --resume re-executes nothing: no run called, summaries untouched, no new runner records.
    mtimes = {r: (r.run_dir(out) / "summary.json").stat().st_mtime_ns for r in plan.runs}
    calls = []
    outcomes = execute_plan(
        plan,
        out,
        runs_dir=exp_runs_dir,
        resume=True,
        progress=False,
        execute=lambda *a: calls.append(a) or 0.0,
    )
    assert calls == [] and {o.status for o in outcomes} == {"skipped"}
    log_lines = (out / RUNNER_LOG).read_text().count("\n")
    assert main([*argv, "--resume"]) == 0
    assert (out / RUNNER_LOG).read_text().count("\n") == log_lines
    assert {r: (r.run_dir(out) / "summary.json").stat().st_mtime_ns for r in plan.runs} == mtimes
    # Without --resume an existing experiment is never overwritten.
    with pytest.raises(FileExistsError, match="--resume"):
        execute_plan(plan, out, runs_dir=exp_runs_dir, progress=False)

    # An interrupted run (no summary.json) continues from its checkpoint and only it runs.
    victim = plan.runs[0].run_dir(out)
    metrics_before = (victim / "metrics.jsonl").read_text()
    (victim / "summary.json").unlink()
    calls = []

    def counting(*args):
        calls.append(args)
        return _execute(*args)

    execute_plan(plan, out, runs_dir=exp_runs_dir, resume=True, progress=False, execute=counting)
    assert len(calls) == 1 and calls[0][1] == str(victim) and calls[0][3] is True  # resume=True
    assert (victim / "summary.json").exists()
    assert (victim / "metrics.jsonl").read_text() == metrics_before  # finished at its checkpoint

    # --only-report rebuilds the same numbers from the run directories.
    assert main([*base, *ARGS, "--runs", str(exp_runs_dir), "--only-report"]) == 0
    again = json.loads((results / "summary.json").read_text())
    assert again["unisteer"] == summary["unisteer"] and again["dsrl"] == summary["dsrl"]
    capsys.readouterr()
