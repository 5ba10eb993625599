"""Resuming from committed run directories: the experiment folder's .gitignore lets ``git add`` take
only the small files, and a fresh clone of them resumes without rerunning what is done."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest

from tests.experiments.conftest import TINY_ARGS, timeless
from unisteer.cli import main
from unisteer.experiments.runner import RUNNER_LOG

if shutil.which("git") is None:
    pytest.skip("git is not installed", allow_module_level=True)


def _git(cwd: Path, *args: str) -> str:
    cmd = ["git", "-c", "user.name=t", "-c", "user.email=t@example.com", *args]
    return subprocess.run(cmd, cwd=cwd, check=True, capture_output=True, text=True).stdout


def _report(results: Path) -> tuple[list[str], dict]:
    """tables.md and summary.json, without the command line they record (it names --resume) and
    Table 3's solver seconds per sample (measured anew by every report)."""
    tables = []
    for line in (results / "tables.md").read_text().splitlines():
        if line.startswith(("| fixed point |", "| Anderson (ours) |")):
            cells = line.split("|")
            line = "|".join(cells[:4] + cells[5:])  # the seconds column
        if not line.startswith("unisteer experiment paper "):
            tables.append(line)
    summary = json.loads((results / "summary.json").read_text())
    summary["table3"] = timeless(summary["table3"])
    return tables, {k: v for k, v in summary.items() if k != "command"}


def _records(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


@pytest.mark.slow
def test_fresh_clone_of_committed_runs_resumes_without_rerunning(tiny_experiment, tmp_path, monkeypatch):
    src = tmp_path / "origin"
    shutil.copytree(tiny_experiment / "exp", src / "exp")
    _git(src, "init", "-q")
    _git(src, "add", "exp")  # what a user does: the folder's .gitignore keeps the big files out
    _git(src, "commit", "-q", "-m", "runs")
    committed = set(_git(src, "ls-files").split())
    run_files = {Path(f).name for f in committed if f.startswith("exp/runs/")}
    assert run_files == {"config.json", "summary.json", "metrics.jsonl", "demo_buffer.journal"}
    assert {"exp/.gitignore", "exp/preset.json", f"exp/{RUNNER_LOG}", "exp/results/tables.md"} <= committed
    assert any(f.startswith("exp/reference/") for f in committed)
    assert (src / "exp/runs/pick_spoon/unisteer/seed0/checkpoint.pt").exists()  # there, not committed
    clone = tmp_path / "clone"
    _git(tmp_path, "clone", "-q", str(src), str(clone))
    assert not list(clone.rglob("checkpoint.pt"))
    (clone / "runs").symlink_to(tiny_experiment / "runs", target_is_directory=True)  # the cache

    # --resume: nothing reruns, and the report is identical (but for the command line).
    monkeypatch.chdir(clone)
    tables, summary = _report(clone / "exp/results")
    assert "unisteer" in summary and summary["runtime"]["failed"] == {}
    assert main([*TINY_ARGS, "--out", "exp", "--resume"]) == 0
    log = _records(clone / "exp" / RUNNER_LOG)
    assert len(log) == 2  # the two records of the original runs, none added
    assert _report(clone / "exp/results") == (tables, summary)

    # One run deleted entirely: only it reruns, and gives the same numbers.
    victim = clone / "exp/runs/pick_spoon/dsrl/seed0"
    summary_before = json.loads((victim / "summary.json").read_text())
    shutil.rmtree(victim)
    assert main([*TINY_ARGS, "--out", "exp", "--resume"]) == 0
    log = _records(clone / "exp" / RUNNER_LOG)
    assert len(log) == 3 and log[-1]["run_dir"] == "runs/pick_spoon/dsrl/seed0"
    assert log[-1]["status"] == "done" and log[-1]["resumed"] is False
    assert timeless(json.loads((victim / "summary.json").read_text())) == timeless(summary_before)
    again = _report(clone / "exp/results")[1]
    assert again.keys() == summary.keys()
    for k in summary:
        if k != "runtime":
            assert timeless(again[k]) == timeless(summary[k]), k
