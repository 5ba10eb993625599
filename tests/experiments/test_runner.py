"""The runner's bookkeeping with a stand-in for the adaptation run: process pool, failures, resume."""

from __future__ import annotations

import json
import time
from pathlib import Path

from unisteer.experiments.plan import build_plan
from unisteer.experiments.presets import get_preset
from unisteer.experiments.report import runtime
from unisteer.experiments.runner import ERROR_FILE, RUNNER_LOG, execute_plan


def _burn(cpu_seconds: float) -> None:
    """Busy-wait until this process has used ``cpu_seconds`` more CPU time."""
    end = time.process_time() + cpu_seconds
    while time.process_time() < end:
        pass


def fake_execute(config: dict, run_dir: str, runs_dir: str, resume: bool, progress: bool) -> float:
    """Writes a summary like a finished run after 0.05 CPU seconds of work; fails for DSRL seed 1
    (module level: picklable)."""
    _burn(0.05)
    if config["method"] == "dsrl" and config["seed"] == 1:
        raise RuntimeError("boom")
    Path(run_dir).mkdir(parents=True, exist_ok=True)
    (Path(run_dir) / "summary.json").write_text(json.dumps({"config": config}))
    return 0.25


def _plan():
    return build_plan(get_preset("quick", tasks=("pick_spoon",), methods=("unisteer", "dsrl"), tables=(1,)))


def _log(out: Path) -> list[dict]:
    return [json.loads(x) for x in (out / RUNNER_LOG).read_text().splitlines()]


def test_pool_runs_everything_records_failures_and_resume_retries_only_those(tmp_path, monkeypatch):
    monkeypatch.setattr("unisteer.experiments.runner.ensure_base_policies", lambda *a, **k: None)
    plan, out = _plan(), tmp_path / "exp"
    assert len(plan.runs) == 6
    outcomes = execute_plan(plan, out, jobs=2, progress=False, execute=fake_execute)
    status = {o.run_dir.relative_to(out).as_posix(): o.status for o in outcomes}
    assert sorted(status.values()) == ["done"] * 5 + ["failed"]
    failed = "runs/pick_spoon/dsrl/seed1"
    assert status[failed] == "failed"
    assert "RuntimeError: boom" in (out / failed / ERROR_FILE).read_text()
    assert len(_log(out)) == 6 and all(r["wall_seconds"] == 0.25 for r in _log(out) if r["status"] == "done")
    # the CPU time is measured in the pool's worker, around the run (also one that raised)
    assert all(0.05 <= r["cpu_seconds"] < 5 for r in _log(out))
    assert runtime(out)["cpu_records"] == 6 and runtime(out)["cpu_seconds_total"] >= 0.3
    assert runtime(out)["failed"] == {failed: "RuntimeError: boom"}
    # --resume: the five finished runs are skipped, the failed one is retried (and fails again).
    outcomes = execute_plan(plan, out, resume=True, jobs=1, progress=False, execute=fake_execute)
    assert sorted(o.status for o in outcomes) == ["failed"] + ["skipped"] * 5
    assert len(_log(out)) == 7 and _log(out)[-1]["resumed"] is True


def test_cpu_seconds_leave_out_time_the_run_did_not_compute():
    from unisteer.experiments.backends import run_one

    def sleepy() -> float:  # 0.4 s of wall time, 0.05 s of it computing
        start = time.perf_counter()
        time.sleep(0.35)
        _burn(0.05)
        return time.perf_counter() - start

    result = run_one(sleepy, ())
    assert result.error is None and result.seconds >= 0.4
    assert 0.05 <= result.cpu_seconds < 0.3


def test_runner_log_names_paths_relative_to_the_working_directory(tmp_path, monkeypatch):
    from unisteer.experiments.runner import portable

    monkeypatch.chdir(tmp_path)
    here = str(tmp_path.resolve())
    msg = f"DemoStoreError: {here}/runs/demos/x/episode_000000.parquet: corrupt; moved {here} aside"
    assert portable(msg) == "DemoStoreError: runs/demos/x/episode_000000.parquet: corrupt; moved . aside"
    assert portable("/elsewhere/file: bad") == "/elsewhere/file: bad"  # only this directory's prefix
    assert portable(None) is None


def test_the_results_page_log_names_no_path_of_the_machine(tmp_path, monkeypatch):
    from unisteer.experiments.report import _copy_raw

    monkeypatch.chdir(tmp_path)
    out, results = tmp_path / "exp", tmp_path / "results"
    out.mkdir()
    results.mkdir()
    error = f"X: {tmp_path.resolve()}/runs/demos/s: bad"
    rec = {"status": "failed", "run_dir": "runs/a/b/seed0", "error": error}
    (out / RUNNER_LOG).write_text(json.dumps(rec) + "\n")
    plan = build_plan(get_preset("quick", tasks=("pick_spoon",), methods=("dsrl",), seeds=(0,)))
    _copy_raw(plan, out, results)
    (copied,) = [json.loads(x) for x in (results / RUNNER_LOG).read_text().splitlines()]
    assert copied["error"] == "X: runs/demos/s: bad" and copied["run_dir"] == rec["run_dir"]
