"""DSRL / UniSteer with the asynchronous learner (``AdaptConfig.learner = "async"``).

The same episodes, buffers, schedule and checkpoints as :class:`~unisteer.adapt.loop.Adaptation`
(the synchronous loop, the default; its episode loop is this one's, with the hooks overridden
below); what moves is *when* and *where* learning runs:

* the actor (this thread) acts with its own copy of the noise actor (:class:`ActingCopy`), paced
  at ``pace_hz`` real time (30 Hz: the robot's clock), and loads the latest published weights at
  each chunk boundary;
* after each chunk it *credits* the learner with that chunk's update steps
  (:func:`~unisteer.adapt.loop.chunk_update_steps`: ``utd_ratio`` SAC steps, the SFT steps), and
  the burst once after the warm-up; the learner thread (:class:`BackgroundLearner`) runs them while
  the robot moves, so the UTD is the synchronous loop's as long as the learner keeps up
  (``async/pending_steps`` says when it does not);
* a correction is executed at once; its inversion, its demo-journal row and its RL rows are a
  learner job, and it is acknowledged (``on_ack``) only after the journal append;
* at the end of each round the learner finishes its jobs and pauses: the round record, the
  evaluation and the checkpoint see one consistent learner; credits still queued are checkpointed.

``max_lag_chunks`` bounds how far the learner may fall behind (the actor waits at a chunk boundary
while more credits are queued); ``None`` never waits, as on a robot.
"""

from __future__ import annotations

import gc
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from unisteer.adapt.accounting import RoundStats
from unisteer.adapt.asynchronous import (
    ActingCopy,
    BackgroundLearner,
    LockedBuffer,
    WeightBoard,
    control_pacer,
    paced_chunk,
)
from unisteer.adapt.loop import Adaptation
from unisteer.constants import CONTROL_HZ


@dataclass
class AsyncOptions:
    """How the asynchronous learner runs (not part of the run's config: none changes what is
    learned from a given stream of data)."""

    pace_hz: float | None = CONTROL_HZ
    """Real-time pacing of the control steps (the robot's 30 Hz); ``None``: as fast as possible
    (a robot driver that paces itself, or tests)."""
    max_lag_chunks: int | None = None
    """The actor waits at a chunk boundary while more than this many chunks' updates are queued
    (0: every chunk's updates run before the next chunk, as in the synchronous loop); ``None``:
    never waits."""
    publish_every: int = 5
    """Update steps between weight publications (the learner also publishes when it goes idle)."""
    deadline_s: float = 600.0
    """How long the actor waits for the learner at a round end or a lag bound before it raises."""
    switch_interval_s: float | None = 0.0005
    """Python's thread switch interval for the run (``sys.setswitchinterval``; restored after):
    how long the control thread may wait for the interpreter lock while the learner holds it.
    Python's 5 ms default doubled UniSteer's p99 control period on the shared 2-core machine
    (docs/async.md); ``None`` leaves it as it is."""
    freeze_gc: bool = True
    """Move every object alive when the run starts out of the garbage collector's scans
    (``gc.collect(); gc.freeze()``; ``gc.unfreeze()`` after): the modules, torch and the built run
    are some 300 000 long-lived objects, and a full collection over them takes 159-184 ms on the
    2-core machine with the interpreter lock held (benchmarks/gc_freeze.py), in either thread a
    stall of the control thread. No measurable difference in the 50-second benchmark runs (the A/B
    in docs/results/async); it is for long runs. Objects made during the run are still collected."""

    def __post_init__(self) -> None:
        if self.pace_hz is not None and not self.pace_hz > 0:
            raise ValueError(f"pace_hz must be None or > 0, got {self.pace_hz}")
        if self.max_lag_chunks is not None and self.max_lag_chunks < 0:
            raise ValueError(f"max_lag_chunks must be None or >= 0, got {self.max_lag_chunks}")
        if self.publish_every < 1 or not self.deadline_s > 0:
            raise ValueError("publish_every must be >= 1 and deadline_s > 0")
        if self.switch_interval_s is not None and not self.switch_interval_s > 0:
            raise ValueError(f"switch_interval_s must be None or > 0, got {self.switch_interval_s}")


class AsyncAdaptation(Adaptation):
    """:class:`Adaptation` with a learner thread; ``options`` as :class:`AsyncOptions`, ``on_ack``
    is called (in the learner thread) with each correction's sequence number once it is journaled.
    Other arguments as :class:`~unisteer.adapt.run.RunBase`."""

    def __init__(self, *args: Any, options: AsyncOptions | None = None,
                 on_ack: Callable[[int], None] | None = None, **kwargs: Any) -> None:
        self.options = options or AsyncOptions()
        self.on_ack = on_ack
        super().__init__(*args, **kwargs)

    # ------------------------------------------------------------------ building
    def _build(self, *, resume: bool) -> None:
        super()._build(resume=resume)
        lock = threading.Lock()
        self.rl_buffer = LockedBuffer(self.rl_buffer, lock)
        self.intervention_buffer = LockedBuffer(self.intervention_buffer, lock)
        self.acting = ActingCopy(self.agent, seed=self.cfg.seed + 3)
        self.board = WeightBoard()
        self.learner = BackgroundLearner(
            {"rl": self._rl_step, "sft": self._sft_step}, self._publish,
            publish_every=self.options.publish_every, deadline_s=self.options.deadline_s,
        )
        self.pacer = control_pacer(self.options.pace_hz) if self.options.pace_hz is not None else None
        self.submitted = 0  # corrections handed to the learner (``acked``: journaled)
        self.rl_rows_submitted = self.chunks_credited = 0
        self._restored_pending: list[str] = []
        self._loads = self._round_period0 = 0
        self._staleness: list[int] = []

    def _extra_state(self) -> dict[str, Any]:
        return {**super()._extra_state(), "acting_generator": self.acting.generator.get_state(),
                "async_pending": self.learner.pending_steps()}

    def _load_extra_state(self, ck: dict[str, Any]) -> None:
        super()._load_extra_state(ck)
        self.acting.generator.set_state(ck["acting_generator"])
        self._restored_pending = list(ck["async_pending"])
        self.rl_rows_submitted = len(self.rl_buffer)

    # ------------------------------------------------------------------ the learner thread's side
    def _publish(self) -> None:
        self.board.publish({"encoder": self.agent.encoder, "actor": self.agent.actor},
                           num_updates=self.learner.steps_done)

    def _correction_job(self, chunk: np.ndarray, cond: torch.Tensor, row: dict[str, Any],
                        rs: RoundStats, stored: list[Any] | None) -> Callable[[], None]:
        """The learner's job for one correction: its noise, :meth:`_write_correction` (journaled,
        then acknowledged), and its stored row's noise for the episode's value fit."""
        def job() -> None:
            z_rl = self._write_correction(self._correction_noise(chunk, cond, rs, row["obs"]), chunk, row)
            if stored is not None:
                stored[1] = z_rl
        return job

    # ------------------------------------------------------------------ the actor's side
    def _update(self) -> None:
        self.learner.credit(self._chunk_steps)
        self.chunks_credited += 1

    def _burst(self, bar: tqdm) -> None:  # noqa: ARG002 -- the learner runs it in the background
        steps = self._burst_steps()
        if steps:
            self.learner.credit(steps)

    # The hooks of Adaptation's episode loop (it is this loop's too).
    def _begin_episode(self) -> None:
        if self.pacer is not None:
            self.pacer.restart()

    def _chunk_boundary(self) -> None:
        """Fail if the learner died, respect the lag bound, load new weights."""
        self.learner.check()
        if self.options.max_lag_chunks is not None:
            self.learner.wait_for_credits(self.options.max_lag_chunks)
        snap = self.board.latest()
        if snap is not None and self.acting.load(snap):
            self._loads += 1
        self._staleness.append(self.learner.steps_done - self.acting.num_updates)

    def _act(self, batch: dict[str, np.ndarray]) -> torch.Tensor:
        return self.acting.act(batch)

    def _execute(self, actions: np.ndarray, *, takeover: bool = False) -> Any:
        """Execute a chunk, each step at its tick of the pacer (if any)."""
        return paced_chunk(self.env, actions, self.pacer, takeover=takeover)

    def _prepare_correction(self, chunk: np.ndarray, cond: torch.Tensor, rs: RoundStats,
                            actor_obs: dict[str, np.ndarray]) -> None:
        """Nothing before the correction runs: :meth:`_correction_noise` is the learner's job."""

    def _store_correction(self, prepared: None, chunk: np.ndarray, cond: torch.Tensor,  # noqa: ARG002
                          row: dict[str, Any], rs: RoundStats, stored: list[list[Any]]) -> None:
        """Hand the correction to the learner (:meth:`_correction_job`); its stored row's noise is
        filled in by that job."""
        stored_row = None
        if self.cfg.supervision != "direct":
            stored_row = [row["obs"], None, row["reward"]]
            stored.append(stored_row)
            self.rl_rows_submitted += 1
        self.learner.submit(self._correction_job(chunk, cond, row, rs, stored_row))
        self.submitted += 1

    def _store_policy_chunk(self, row: dict[str, Any], z: torch.Tensor, stored: list[list[Any]]) -> None:
        super()._store_policy_chunk(row, z, stored)
        self.rl_rows_submitted += 1

    def _has_rl_rows(self) -> bool:
        return self.rl_rows_submitted > 0

    def _fit_value(self, stored: list[list[Any]], *, terminated: bool) -> None:
        """A learner job, after the jobs that fill in the stored rows' noise."""
        self.learner.submit(lambda: self._log_value_fit(stored, terminated=terminated))

    # ------------------------------------------------------------------ rounds and the run
    def _play_round(self, rs: RoundStats, bar: tqdm) -> None:
        self._loads, self._staleness = 0, []
        self._round_period0 = len(self.pacer.periods) if self.pacer is not None else 0
        self.learner.resume()
        try:
            super()._play_round(rs, bar)
        finally:
            self.learner.pause()  # jobs run (every correction journaled), current step done

    def _round_metrics(self) -> dict[str, float]:
        """Adds ``async/*``: the published version, the versions the actor loaded this round, the
        mean staleness of its weights (update steps behind the learner), update steps still queued,
        corrections journaled, and the step period's p50 / p99 / max (ms) when paced."""
        out = {**super()._round_metrics(),
               "async/weight_version": float(self.acting.version),
               "async/weight_loads": float(self._loads),
               "async/staleness_mean": float(np.mean(self._staleness)) if self._staleness else 0.0,
               "async/pending_steps": float(len(self.learner.pending_steps())),
               "async/update_steps": float(self.learner.steps_done),
               "async/acked_corrections": float(self.acked)}
        if self.pacer is not None:
            stats = self.pacer.stats(self._round_period0)
            out.update({f"async/step_period_{k}": v for k, v in stats.items() if k != "steps"})
        return out

    def run(self, *, max_rounds: int | None = None) -> dict[str, Any]:
        """As :meth:`RunBase.run`, with the learner thread running for its duration."""
        self._publish()  # version 0: the (restored) actor, before the thread starts
        self.acting.load(self.board.latest())
        if self._restored_pending:
            self.learner.credit(self._restored_pending)
            self._restored_pending = []
        self.learner.start()  # paused until the first round starts
        interval = sys.getswitchinterval()
        if self.options.switch_interval_s is not None:
            sys.setswitchinterval(self.options.switch_interval_s)
        if self.options.freeze_gc:
            gc.collect()
            gc.freeze()
        try:
            return super().run(max_rounds=max_rounds)
        finally:
            self.learner.stop()
            sys.setswitchinterval(interval)
            if self.options.freeze_gc:
                gc.unfreeze()
