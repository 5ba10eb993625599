"""Executing a plan: sequential in-process by default, a process pool (``jobs > 1``) or Ray
(``backend="ray"``), all through :mod:`unisteer.experiments.backends`.

Each run writes its own directory (see :mod:`unisteer.experiments.plan`). A run whose
``summary.json`` exists is finished and skipped when resuming (also when the directory holds only
the committed files, no checkpoint); a run directory without it was interrupted and continues from
its checkpoint (``make_run(..., resume=True)``), or, without ``checkpoint.pt`` (a clone of a run
committed unfinished), is moved to ``<name>.partial-<i>`` and run from the start. The experiment
folder gets a ``.gitignore`` (:data:`GITIGNORE`) so that ``git add`` takes only the small files.
Every executed run appends one line to ``out/runner.jsonl``: ``{"run_dir", "task", "label",
"seed", "wall_seconds", "cpu_seconds", "resumed", "finished_at", "status", "error"}`` (wall and
CPU seconds of this execution, not counting earlier pieces; the CPU seconds leave out any time the
worker was stopped or waited for a core, so they are the figure to add up on a shared machine).
A run that raises is recorded as failed (traceback in ``runner_error.txt``) and the others go on;
the command then exits non-zero.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from tqdm.auto import tqdm

from unisteer.adapt.config import AdaptConfig
from unisteer.experiments.backends import Backend, JobResult, make_backend
from unisteer.experiments.plan import Plan, RunSpec

RUNNER_LOG = "runner.jsonl"
ERROR_FILE = "runner_error.txt"
CHECKPOINT = "checkpoint.pt"
GITIGNORE = """\
# Written by `unisteer experiment paper`: `git add <this folder>` takes only the small files a
# finished run needs to count as finished in a fresh clone (config, summary, metrics, resume and
# outcome records, the corrections Table 3 inverts, the preset, references, results). Checkpoints
# (with their replay buffers), set-aside files and set-aside partial runs stay out.
*
!*/
!.gitignore
!*.json
!*.jsonl
!*.md
!*.png
!demo_buffer.journal
!runner_error.txt
*.partial-*/
"""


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


def write_gitignore(out: Path) -> None:
    """Write ``out/.gitignore`` (:data:`GITIGNORE`) unless the folder has one already."""
    path = Path(out) / ".gitignore"
    if not path.exists():
        path.write_text(GITIGNORE)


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


def portable(text: str | None) -> str | None:
    """``text`` with the working directory's absolute path (and a trailing ``/``) taken out, so an
    error message in the committed ``runner.jsonl`` names paths relative to where the command ran,
    not the machine's."""
    if text is None:
        return None
    cwd = str(Path.cwd().resolve())
    return text.replace(cwd + "/", "").replace(cwd, ".")


def _log(out: Path, spec: RunSpec, run_dir: Path, result: JobResult, resumed: bool) -> None:
    rec = {
        "status": "failed" if result.error else "done",
        "run_dir": str(run_dir.relative_to(out)),
        "task": spec.task,
        "label": spec.label,
        "seed": spec.seed,
        "wall_seconds": result.seconds,
        "cpu_seconds": result.cpu_seconds,
        "resumed": resumed,
        "finished_at": time.strftime("%Y-%m-%dT%H:%M:%S"),
        "error": portable(result.error),
    }
    with (out / RUNNER_LOG).open("a", encoding="utf-8") as f:
        f.write(json.dumps(rec) + "\n")


def ensure_base_policies(plan: Plan, runs_dir: Path, *, progress: bool) -> None:
    """Pretrain (or find cached) every base policy the plan needs, and record its demonstrations
    (DAgger and HG-DAgger read them even when the policy is cached), before any worker starts, so
    parallel runs never race to build the same one."""
    from unisteer.adapt.pretrain import ensure_demos, pretrain

    specs = {r.config.pretrain_spec() for r in plan.runs}
    for spec in sorted(specs, key=lambda s: s.name):
        pretrain(spec, runs_dir=runs_dir, progress=progress)
        ensure_demos(spec, runs_dir, progress=progress)


Todo = list[tuple[RunSpec, Path, bool]]
"""Runs to execute: ``(spec, run_dir, resumed)``."""


def _outcome(out: Path, spec: RunSpec, run_dir: Path, resumed: bool, result: JobResult) -> RunOutcome:
    """Log one executed run (its traceback in ``ERROR_FILE`` if it failed) and return its outcome."""
    if result.error is not None:
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / ERROR_FILE).write_text(result.traceback or result.error)
        print(f"run {spec.task}/{spec.label}/seed{spec.seed} FAILED: {result.error}", file=sys.stderr)
    else:
        (run_dir / ERROR_FILE).unlink(missing_ok=True)
    _log(out, spec, run_dir, result, resumed)
    return RunOutcome(run_dir, "failed" if result.error else "done", result.seconds, result.error)


def _set_aside_partial(run_dir: Path) -> Path | None:
    """Move a run directory that holds a partial run but no ``checkpoint.pt`` (a clone of committed
    run directories has no checkpoints) to ``<name>.partial-<i>`` beside it, so the run restarts
    from the start in an empty directory; returns where it went (``None``: nothing to set aside,
    the directory is empty or holds only a failure record)."""
    if (run_dir / CHECKPOINT).exists() or not any(p.name != ERROR_FILE for p in run_dir.iterdir()):
        return None
    i = 1
    while (aside := run_dir.with_name(f"{run_dir.name}.partial-{i}")).exists():
        i += 1
    run_dir.rename(aside)
    return aside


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
            continue
        if exists and (aside := _set_aside_partial(run_dir)) is not None:
            print(
                f"{run_dir.relative_to(out)}: a partial run without {CHECKPOINT} (as in a clone of "
                f"committed runs); moved to {aside.name}, restarting it from the start",
                file=sys.stderr,
            )
            exists = False
        todo.append((spec, run_dir, exists))
    return skipped, todo


def execute_plan(
    plan: Plan,
    out: Path,
    *,
    runs_dir: Path = Path("runs"),
    resume: bool = False,
    jobs: int = 1,
    progress: bool = True,
    execute: Callable[..., float] = _execute,
    backend: str | Backend = "local",
    ray_address: str | None = None,
) -> list[RunOutcome]:
    """Run every run of ``plan`` under ``out`` (see the module docstring).

    Args:
        resume: skip finished runs and continue interrupted ones; without it an existing run
            directory is an error (nothing is overwritten).
        jobs: worker processes of the ``local`` backend (1 = in-process, the run's own progress bar
            shown).
        execute: the function that performs one run (tests substitute a counting wrapper).
        backend: ``"local"``, ``"ray"`` (see :mod:`unisteer.experiments.backends`) or a backend
            object; every backend gives the same outcomes and records.
        ray_address: the Ray cluster to join (``backend="ray"``; ``None`` starts a local instance).

    Raises:
        FileExistsError: a run directory exists and ``resume`` is False.
        UserError: an unknown backend, or ``ray`` without Ray installed.
    """
    out = Path(out)
    if isinstance(backend, str):
        backend = make_backend(backend, jobs=jobs, address=ray_address)
    out.mkdir(parents=True, exist_ok=True)
    (out / "preset.json").write_text(plan.preset.to_json())
    write_gitignore(out)
    outcomes, todo = _split(plan, out, resume=resume)
    if not todo:
        return outcomes
    ensure_base_policies(plan, runs_dir, progress=progress)
    bar = tqdm(total=len(plan.runs), initial=len(outcomes), desc="experiment runs", unit="run",
               disable=not progress)
    # Absolute paths: a Ray worker may start in another directory, on another node.
    runs_abs, in_process = str(Path(runs_dir).absolute()), backend.in_process
    jobs_list = [
        ((spec, run_dir, resumed),
         (spec.config.to_dict(), str(run_dir.absolute()), runs_abs, resumed, progress and in_process))
        for spec, run_dir, resumed in todo
    ]
    try:
        for (spec, run_dir, resumed), result in backend.run(execute, jobs_list):
            outcomes.append(_outcome(out, spec, run_dir, resumed, result))
            bar.set_postfix_str(f"{spec.task}/{spec.label}/seed{spec.seed}")
            bar.update(1)
    finally:
        bar.close()
    return outcomes
