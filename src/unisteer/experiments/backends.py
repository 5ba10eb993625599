"""Where a plan's runs execute: this process, a local process pool, or a Ray cluster.

A backend is given the function that performs one run and a list of jobs ``(key, args)``; it calls
``execute(*args)`` for each job through :func:`run_one` (in whatever process or node it schedules it)
and yields ``(key, JobResult)`` as jobs complete, in completion order. A run that raises becomes a
``JobResult`` with its error and traceback text, built where the run raised, so every backend hands
the runner the same records; the runner (:mod:`unisteer.experiments.runner`) does all the
bookkeeping (skipping, ``runner.jsonl``, ``runner_error.txt``) and chooses a backend by name
(:func:`make_backend`).

Ray is an optional extra (``pip install -e '.[ray]'``), imported only inside :class:`RayBackend`.
"""

from __future__ import annotations

import os
import threading
import time
import traceback
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from multiprocessing import get_context
from typing import Any, Protocol

from unisteer.errors import UserError, one_line

BACKENDS = ("local", "ray")
"""Names for ``--backend``: ``local`` (in-process with ``--jobs 1``, else a process pool), ``ray``."""

Job = tuple[Any, tuple[Any, ...]]
"""``(key, args)``: ``key`` is the runner's own handle on the run, ``args`` go to ``execute``."""


@dataclass
class JobResult:
    """What one job returned: its wall seconds, or the error it raised."""

    seconds: float
    error: str | None = None
    """``"ExceptionType: message"`` when the run raised, else ``None``."""
    traceback: str | None = None
    """The formatted traceback (where the run raised) when it did."""
    cpu_seconds: float | None = None
    """CPU seconds of the process that ran the job, over the job (``time.process_time``: every
    thread, user and system; time the process spent stopped or waiting for a core does not
    count). ``None`` where it was not measured (a job lost with its worker)."""


def run_one(execute: Callable[..., float], args: tuple[Any, ...]) -> JobResult:
    """``execute(*args)`` (it returns the run's wall seconds), with the CPU seconds it took
    measured here; an ``Exception`` it raises is caught and returned as the result's error and
    traceback, so that it crosses process and node boundaries as text (the rest of the plan goes
    on)."""
    start, cpu = time.perf_counter(), time.process_time()
    try:
        seconds = float(execute(*args))
        return JobResult(seconds, cpu_seconds=time.process_time() - cpu)
    except Exception as exc:  # recorded by the runner, retried by the next --resume
        return JobResult(
            time.perf_counter() - start,
            f"{type(exc).__name__}: {exc}",
            "".join(traceback.format_exception(exc)),
            cpu_seconds=time.process_time() - cpu,
        )


class Backend(Protocol):
    """Executes jobs; see the module docstring."""

    in_process: bool
    """Whether jobs run in this process (the runner then lets each run show its own progress bar)."""

    def run(self, execute: Callable[..., float], jobs: list[Job]) -> Iterator[tuple[Any, JobResult]]:
        """Yield ``(key, result)`` for every job, as each completes."""
        ...


class InProcess:
    """One run after the other in this process."""

    in_process = True

    def run(self, execute: Callable[..., float], jobs: list[Job]) -> Iterator[tuple[Any, JobResult]]:
        for key, args in jobs:
            yield key, run_one(execute, args)


def exit_with_parent(parent: int, *, poll_s: float = 1.0) -> None:
    """Pool-worker initializer: a daemon thread ends this process (exit status 1) within
    ``poll_s`` seconds of its parent ``parent`` (a pid) going away, so a runner killed by a signal
    (SIGTERM, SIGKILL: nothing of it runs) leaves no worker writing its run directories."""

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(poll_s)
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


class LocalPool:
    """A pool of ``jobs`` spawned worker processes on this machine; the workers end with the
    runner (:func:`exit_with_parent`)."""

    in_process = False

    def __init__(self, jobs: int) -> None:
        if jobs < 1:
            raise ValueError(f"jobs must be >= 1, got {jobs}")
        self.jobs = jobs

    def run(self, execute: Callable[..., float], jobs: list[Job]) -> Iterator[tuple[Any, JobResult]]:
        with ProcessPoolExecutor(max_workers=self.jobs, mp_context=get_context("spawn"),
                                 initializer=exit_with_parent, initargs=(os.getpid(),)) as pool:
            futures = {pool.submit(run_one, execute, args): key for key, args in jobs}
            for fut in as_completed(futures):
                try:
                    result = fut.result()
                except Exception as exc:  # the worker itself died (run_one catches the run's errors)
                    result = JobResult(
                        0.0, f"{type(exc).__name__}: {exc}", "".join(traceback.format_exception(exc))
                    )
                yield futures[fut], result


def _import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise UserError(
            "--backend ray needs Ray: pip install -e '.[ray]' (or pip install 'ray>=2.9')"
        ) from None
    return ray


class RayBackend:
    """Each run is one Ray task (1 CPU, no automatic retry) on the cluster at ``address``.

    If this process has not initialised Ray, ``ray.init(address)`` does: ``None`` joins the cluster
    at ``RAY_ADDRESS`` or the latest one started on this machine, else starts a local instance
    (``num_cpus``: its CPUs, default all); ``"auto"`` or ``"ray://host:10001"`` joins a running
    cluster; one that cannot be reached is a :class:`UserError`. As many runs execute at once as
    the cluster has CPUs. Every node must see the experiment folder and the ``--runs`` cache at the
    same absolute paths (a shared filesystem) and have this package installed. A task is never
    retried by Ray (``max_retries=0``): a run whose worker or node dies is recorded as failed and
    continued from its checkpoint by the next ``--resume``, like a run that raised. A Ray instance
    this backend started is shut down when its jobs are done.
    """

    in_process = False

    def __init__(self, address: str | None = None, *, num_cpus: int | None = None) -> None:
        self.address = address
        self.num_cpus = num_cpus
        self.ray = _import_ray()

    def run(self, execute: Callable[..., float], jobs: list[Job]) -> Iterator[tuple[Any, JobResult]]:
        ray = self.ray
        started = False
        if not ray.is_initialized():
            local = self.address is None
            try:
                ray.init(
                    address=self.address,
                    num_cpus=self.num_cpus if local else None,
                    include_dashboard=False if local else None,
                )
            except (ConnectionError, ValueError) as err:
                msg = f"--backend ray: cannot join Ray at {self.address!r}: {one_line(err)}"
                raise UserError(msg) from None
            started = True
        try:
            task = ray.remote(num_cpus=1, max_retries=0)(run_one)
            pending = {task.remote(execute, args): key for key, args in jobs}
            while pending:
                done, _ = ray.wait(list(pending), num_returns=1)
                for ref in done:
                    key = pending.pop(ref)
                    try:
                        result = ray.get(ref)
                    except ray.exceptions.RayError as exc:  # worker or node lost (run_one catches the rest)
                        result = JobResult(0.0, f"{type(exc).__name__}: {exc}".splitlines()[0], str(exc))
                    yield key, result
        finally:
            if started:
                ray.shutdown()


def make_backend(name: str, *, jobs: int = 1, address: str | None = None) -> Backend:
    """The backend called ``name`` (see :data:`BACKENDS`): ``local`` runs in-process when
    ``jobs == 1``, else in a pool of ``jobs`` processes; ``ray`` uses :class:`RayBackend` at
    ``address`` (``jobs`` is unused: the cluster's CPUs set the concurrency).

    Raises:
        UserError: an unknown name, an address without ``ray``, or Ray not installed.
    """
    if name == "local":
        if address is not None:
            raise UserError("--ray-address needs --backend ray")
        return InProcess() if jobs <= 1 else LocalPool(jobs)
    if name == "ray":
        return RayBackend(address)
    raise UserError(f"unknown backend {name!r}; choose one of {', '.join(BACKENDS)}")
