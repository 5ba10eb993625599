"""The runner's backends: Ray gives the local pool's records, failures and resume (with the
stand-in run of test_runner) and the pool's results (with real runs); partial runs without a
checkpoint restart cleanly. The Ray tests skip when Ray is not installed (``pip install -e '.[ray]'``)."""

from __future__ import annotations

import json
import os
import shutil
import sys
from pathlib import Path

import pytest

from tests.experiments import test_runner
from tests.experiments.conftest import TINY_ARGS, timeless
from tests.experiments.test_runner import fake_execute
from unisteer.cli import main
from unisteer.errors import UserError
from unisteer.experiments.backends import make_backend
from unisteer.experiments.runner import ERROR_FILE, RUNNER_LOG, execute_plan

pytestmark = pytest.mark.xdist_group("ray")  # one local Ray instance at a time (make test runs xdist)


@pytest.fixture(scope="module")
def local_ray():
    """A local Ray instance (2 CPUs, no dashboard) for the module; the test module's stand-in run
    is pickled by value, so Ray workers need not import the tests package."""
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False)
    for module in (test_runner, sys.modules[__name__]):
        ray.cloudpickle.register_pickle_by_value(module)
    yield ray
    for module in (test_runner, sys.modules[__name__]):
        ray.cloudpickle.unregister_pickle_by_value(module)
    ray.shutdown()


def crash_execute(config: dict, run_dir: str, runs_dir: str, resume: bool, progress: bool) -> float:
    """The stand-in run, but the worker process dies (no exception) for UniSteer seed 2."""
    if config["method"] == "unisteer" and config["seed"] == 2:
        os._exit(3)
    return fake_execute(config, run_dir, runs_dir, resume, progress)


def _records(out: Path) -> list[dict]:
    """runner.jsonl without its clock fields, in plan order."""
    recs = [timeless(json.loads(x)) for x in (out / RUNNER_LOG).read_text().splitlines()]
    return sorted(recs, key=lambda r: (r["run_dir"], r["resumed"]))


def test_ray_records_failures_and_resume_like_the_pool(local_ray, tmp_path, monkeypatch):
    monkeypatch.setattr("unisteer.experiments.runner.ensure_base_policies", lambda *a, **k: None)
    plan = test_runner._plan()
    outs = {"pool": tmp_path / "pool", "ray": tmp_path / "ray"}
    got = {}
    for name, out in outs.items():
        kw = {"jobs": 2} if name == "pool" else {"backend": "ray"}
        first = execute_plan(plan, out, progress=False, execute=test_runner.fake_execute, **kw)
        again = execute_plan(plan, out, resume=True, progress=False, execute=test_runner.fake_execute, **kw)
        got[name] = [
            sorted((o.run_dir.relative_to(out).as_posix(), o.status, o.error) for o in first),
            sorted((o.run_dir.relative_to(out).as_posix(), o.status, o.error) for o in again),
            _records(out),
            (out / "runs/pick_spoon/dsrl/seed1" / ERROR_FILE).read_text().strip().splitlines()[-1],
        ]
    assert got["ray"] == got["pool"]
    first, again, records, last_error_line = got["ray"]
    assert [s for _, s, _ in first].count("failed") == 1 and [s for _, s, _ in first].count("done") == 5
    assert ("runs/pick_spoon/dsrl/seed1", "failed", "RuntimeError: boom") in first
    # --resume skips the five finished runs and retries the failed one (which fails again)
    assert sorted(s for _, s, _ in again) == ["failed"] + ["skipped"] * 5
    assert len(records) == 7 and last_error_line == "RuntimeError: boom"
    assert [r["resumed"] for r in records if r["run_dir"] == "runs/pick_spoon/dsrl/seed1"] == [False, True]


def test_ray_records_a_dead_worker_as_a_failed_run(local_ray, tmp_path, monkeypatch):
    monkeypatch.setattr("unisteer.experiments.runner.ensure_base_policies", lambda *a, **k: None)
    out = tmp_path / "exp"
    outcomes = execute_plan(test_runner._plan(), out, progress=False, execute=crash_execute, backend="ray")
    status = {o.run_dir.relative_to(out).as_posix(): (o.status, o.error) for o in outcomes}
    assert [s for s, _ in status.values()].count("done") == 4
    crashed = status["runs/pick_spoon/unisteer/seed2"]
    assert crashed[0] == "failed" and "WorkerCrashedError" in crashed[1]  # not retried by Ray
    assert status["runs/pick_spoon/dsrl/seed1"] == ("failed", "RuntimeError: boom")
    assert (out / "runs/pick_spoon/unisteer/seed2" / ERROR_FILE).exists()


@pytest.mark.slow
def test_ray_backend_gives_the_pools_results(local_ray, request, monkeypatch):
    """The tiny plan's UniSteer run (the one with corrections) on Ray: the files the pool's run
    wrote, but for wall-clock fields (one run, to stay fast; the bookkeeping of a whole plan is the
    test above)."""
    tiny_experiment = request.getfixturevalue("tiny_experiment")  # after local_ray: not built without Ray
    monkeypatch.chdir(tiny_experiment)
    out, pool = tiny_experiment / "exp_ray", tiny_experiment / "exp"
    shutil.rmtree(out, ignore_errors=True)
    shutil.copytree(pool / "reference", out / "reference")  # the cached z = 0 evaluation (not a run)
    args = [*TINY_ARGS, "--out", "exp_ray", "--backend", "ray"]
    args[args.index("unisteer,dsrl")] = "unisteer"
    assert main(args) == 0
    rel = Path("runs/pick_spoon/unisteer/seed0")
    assert sorted(p.relative_to(out) for p in out.glob("runs/*/*/seed*")) == [rel]
    for name in ("summary.json", "config.json"):
        ours, theirs = (timeless(json.loads((d / rel / name).read_text())) for d in (out, pool))
        assert ours == theirs, name
    metrics = [[timeless(json.loads(x)) for x in (d / rel / "metrics.jsonl").read_text().splitlines()]
               for d in (out, pool)]  # fmt: skip
    assert metrics[0] == metrics[1] and len(metrics[0]) >= 3
    journals = [(d / rel / "demo_buffer.journal").read_bytes() for d in (out, pool)]
    assert (
        journals[0] == journals[1]
        and json.loads((out / rel / "summary.json").read_text())["correction_rows"] > 0
    )
    ours, theirs = (json.loads((d / "results/summary.json").read_text()) for d in (out, pool))
    assert ours["unisteer"] == theirs["unisteer"] and timeless(ours["table3"]) == timeless(theirs["table3"])
    assert "--backend ray" in ours["command"]


def test_ray_missing_is_a_one_line_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(UserError, match=r"pip install -e '\.\[ray\]'"):
        make_backend("ray")


def test_backend_names_and_address():
    assert make_backend("local").in_process and not make_backend("local", jobs=2).in_process
    with pytest.raises(UserError, match="unknown backend"):
        make_backend("dask")
    with pytest.raises(UserError, match="--backend ray"):
        make_backend("local", address="auto")


def test_partial_run_without_checkpoint_restarts_from_the_start(tmp_path, monkeypatch, capsys):
    """A run directory with metrics but no checkpoint.pt (a clone of a run committed before it
    finished) is set aside and run anew; one holding only a failure record is retried in place."""
    monkeypatch.setattr("unisteer.experiments.runner.ensure_base_policies", lambda *a, **k: None)
    plan = test_runner._plan()
    out = tmp_path / "exp"
    execute_plan(plan, out, progress=False, execute=test_runner.fake_execute)
    partial = out / "runs/pick_spoon/unisteer/seed0"
    (partial / "summary.json").unlink()
    (partial / "metrics.jsonl").write_text('{"kind": "eval"}\n')
    calls = []

    def counting(*args):
        calls.append((args[1], args[3], sorted(p.name for p in Path(args[1]).glob("*"))))
        return test_runner.fake_execute(*args)

    outcomes = execute_plan(plan, out, resume=True, progress=False, execute=counting)
    assert "restarting it from the start" in capsys.readouterr().err
    assert sorted(o.status for o in outcomes) == ["done", "failed"] + ["skipped"] * 4
    aside = out / "runs/pick_spoon/unisteer/seed0.partial-1"
    assert (aside / "metrics.jsonl").read_text() == '{"kind": "eval"}\n'
    # the partial run starts fresh (resume=False, empty directory); the failed one resumes in place
    assert (str(partial.absolute()), False, []) in calls
    assert (str((out / "runs/pick_spoon/dsrl/seed1").absolute()), True, [ERROR_FILE]) in calls
    assert (partial / "summary.json").exists() and not (partial / "metrics.jsonl").exists()
    # the experiment folder's .gitignore keeps the set-aside run out of `git add`
    assert "*.partial-*/" in (out / ".gitignore").read_text().splitlines()


def test_budget_scale_one_is_the_papers_budget():
    """The one cluster command of docs/experiments.md: ``--preset full --budget-scale 1``."""
    from unisteer.cli import build_parser
    from unisteer.experiments.commands import preset_from_args
    from unisteer.experiments.config import paper_env_steps

    parse = build_parser().parse_args
    preset = preset_from_args(parse(["experiment", "paper", "--preset", "full", "--budget-scale", "1"]))
    assert preset.budget_env_steps == {t: paper_env_steps(t) for t in preset.budget_env_steps}
    assert preset.budget_env_steps["pick_spoon"] == 81_000 and len(preset.budget_env_steps) == 4
    with pytest.raises(UserError, match="no budget scale"):
        preset_from_args(parse(["experiment", "paper", "--preset", "quick", "--budget-scale", "1"]))
    with pytest.raises(UserError, match="not both"):
        preset_from_args(
            parse(["experiment", "paper", "--preset", "full", "--budget-scale", "1", "--budget", "9"])
        )
