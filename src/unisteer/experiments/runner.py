"""Executing a plan: sequential in-process by default, or a process pool (``jobs > 1``).

Each run writes its own directory (see :mod:`unisteer.experiments.plan`). A run whose
``summary.json`` exists is finished and skipped when resuming; a run directory without it was
interrupted and continues from its checkpoint (``make_run(..., resume=True)``). Every executed run
appends one line to ``out/runner.jsonl``: ``{"run_dir", "task", "label", "seed", "wall_seconds",
"resumed", "finished_at", "status", "error"}`` (seconds of this process's work on it, not counting
earlier pieces). A run that raises is recorded as failed (traceback in ``runner_error.txt``) and the
others go on; the command then exits non-zero.
"""

from __future__ import annotations

import json
import sys
import time
import traceback
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import torch
from tqdm.auto import tqdm

from unisteer.adapt.config import AdaptConfig
from unisteer.experiments.plan import Plan, RunSpec

RUNNER_LOG = "runner.jsonl"
ERROR_FILE = "runner_error.txt"


@dataclass
class RunOutcome:
    """What the runner did with one run."""

    run_dir: Path
    status: str
    """``"done"`` (executed now), ``"skipped"`` (summary.json existed) or ``"failed"`` (raised; the
    traceback is in ``run_dir/runner_error.txt`` and the run is retried by the next ``--resume``)."""
    wall_seconds: float = 0.0
    error: str | None = None


def is_finished(run_dir: Path) -> bool:
    """A run is finished when its ``summary.json`` exists."""
    return (Path(run_dir) / "summary.json").exists()


def _execute(config: dict[str, Any], run_dir: str, runs_dir: str, resume: bool, progress: bool) -> float:
    """Run one adaptation to the end in this process; returns its wall seconds."""
    from unisteer.adapt import make_run

    torch.set_num_threads(1)
    start = time.perf_counter()
    run = make_run(
        AdaptConfig.from_dict(config),
        Path(run_dir),
        runs_dir=Path(runs_dir),
        resume=resume,
        progress=progress,
    )
    try:
        run.run()
    finally:
        run.close()
    return time.perf_counter() - start


def _log(out: Path, spec: RunSpec, run_dir: Path, seconds: float, resumed: bool, error: str | None) -> None:
    rec = {
        "status": "failed" if error else "done",
        "run_dir": str(run_dir.relative_to(out)),
        "task": spec.task,
        "label": spec.label,
        "seed": spec.seed,
        "wall_seconds": seconds,
        "resumed": resumed,
        "finished_at": time.strftime("%Y-%m-%dT%H:%M:%S"),
        "error": error,
    }
    with (out / RUNNER_LOG).open("a", encoding="utf-8") as f:
        f.write(json.dumps(rec) + "\n")


def ensure_base_policies(plan: Plan, runs_dir: Path, *, progress: bool) -> None:
    """Pretrain (or find cached) every base policy the plan needs, before any worker starts, so
    parallel runs never race to build the same one."""
    from unisteer.adapt.pretrain import pretrain

    specs = {r.config.pretrain_spec() for r in plan.runs}
    for spec in sorted(specs, key=lambda s: s.name):
        pretrain(spec, runs_dir=runs_dir, progress=progress)


Todo = list[tuple[RunSpec, Path, bool]]
"""Runs to execute: ``(spec, run_dir, resumed)``."""


def _outcome(out: Path, spec: RunSpec, run_dir: Path, resumed: bool, seconds: float,
             exc: BaseException | None) -> RunOutcome:
    """Log one executed run (its traceback in ``ERROR_FILE`` if it failed) and return its outcome."""
    error = None
    if exc is not None:
        error = f"{type(exc).__name__}: {exc}"
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / ERROR_FILE).write_text("".join(traceback.format_exception(exc)))
        print(f"run {spec.task}/{spec.label}/seed{spec.seed} FAILED: {error}", file=sys.stderr)
    else:
        (run_dir / ERROR_FILE).unlink(missing_ok=True)
    _log(out, spec, run_dir, seconds, resumed, error)
    return RunOutcome(run_dir, "failed" if error else "done", seconds, error)


def _split(plan: Plan, out: Path, *, resume: bool) -> tuple[list[RunOutcome], Todo]:
    """The finished runs (skipped) and the runs still to execute. ``FileExistsError`` for an
    existing run directory without ``resume``."""
    skipped: list[RunOutcome] = []
    todo: Todo = []
    for spec in plan.runs:
        run_dir = spec.run_dir(out)
        exists = run_dir.exists() and any(run_dir.iterdir())
        if exists and not resume:
            raise FileExistsError(
                f"{run_dir} exists; pass --resume to skip finished runs and continue the rest"
            )
        if is_finished(run_dir):
            skipped.append(RunOutcome(run_dir, "skipped"))
        else:
            todo.append((spec, run_dir, exists))
    return skipped, todo


def _run_in_process(todo: Todo, out: Path, runs_dir: Path, execute: Callable[..., float], bar: tqdm,
                    progress: bool) -> list[RunOutcome]:
    outcomes = []
    for spec, run_dir, resumed in todo:
        bar.set_postfix_str(f"{spec.task}/{spec.label}/seed{spec.seed}")
        start = time.perf_counter()
        try:
            seconds = execute(spec.config.to_dict(), str(run_dir), str(runs_dir), resumed, progress)
        except Exception as exc:  # recorded, reported and retried on --resume; the rest go on
            outcomes.append(_outcome(out, spec, run_dir, resumed, time.perf_counter() - start, exc))
        else:
            outcomes.append(_outcome(out, spec, run_dir, resumed, seconds, None))
        bar.update(1)
    return outcomes


def _run_in_pool(todo: Todo, out: Path, runs_dir: Path, execute: Callable[..., float], bar: tqdm,
                 jobs: int) -> list[RunOutcome]:
    outcomes = []
    with ProcessPoolExecutor(max_workers=jobs, mp_context=get_context("spawn")) as pool:
        futures = {
            pool.submit(execute, spec.config.to_dict(), str(run_dir), str(runs_dir), resumed, False):
                (spec, run_dir, resumed)
            for spec, run_dir, resumed in todo
        }
        for fut in as_completed(futures):
            spec, run_dir, resumed = futures[fut]
            try:
                outcomes.append(_outcome(out, spec, run_dir, resumed, fut.result(), None))
            except Exception as exc:  # as in the sequential case
                outcomes.append(_outcome(out, spec, run_dir, resumed, 0.0, exc))
            bar.set_postfix_str(f"{spec.task}/{spec.label}/seed{spec.seed}")
            bar.update(1)
    return outcomes


def execute_plan(
    plan: Plan,
    out: Path,
    *,
    runs_dir: Path = Path("runs"),
    resume: bool = False,
    jobs: int = 1,
    progress: bool = True,
    execute: Callable[..., float] = _execute,
) -> list[RunOutcome]:
    """Run every run of ``plan`` under ``out`` (see the module docstring).

    Args:
        resume: skip finished runs and continue interrupted ones; without it an existing run
            directory is an error (nothing is overwritten).
        jobs: worker processes (1 = in-process, the run's own progress bar shown).
        execute: the function that performs one run (tests substitute a counting wrapper).

    Raises:
        FileExistsError: a run directory exists and ``resume`` is False.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "preset.json").write_text(plan.preset.to_json())
    outcomes, todo = _split(plan, out, resume=resume)
    if not todo:
        return outcomes
    ensure_base_policies(plan, runs_dir, progress=progress)
    bar = tqdm(total=len(plan.runs), initial=len(outcomes), desc="experiment runs", unit="run",
               disable=not progress)
    try:
        if jobs <= 1:
            outcomes += _run_in_process(todo, out, runs_dir, execute, bar, progress)
        else:
            outcomes += _run_in_pool(todo, out, runs_dir, execute, bar, jobs)
    finally:
        bar.close()
    return outcomes
