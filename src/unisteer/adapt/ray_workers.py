"""DSRL / UniSteer with several simulation (or robot) workers feeding one learner, on Ray.

When a lab outgrows one robot, the actor/learner split of :mod:`unisteer.adapt.async_loop` runs on
Ray (``pip install -e '.[ray]'``; imported lazily, ``import unisteer.adapt`` never imports it):

* each worker is a Ray actor (:class:`SimWorker`, its own process): the task's simulator (or a
  robot behind the same protocol), the frozen decoder, the run's human (``AdaptConfig.make_human``:
  the simulated one, or a person on a takeover device at that robot) and its own copy of the
  noise actor (:class:`~unisteer.adapt.asynchronous.ActingCopy`). One call,
  ``collect(n_chunks, weights, ...)``, acts ``n_chunks`` chunks (episodes carry over from call to
  call) and returns their transitions, the corrections among them raw (the human's chunk, the
  state's cond): the worker never inverts, its control loop only acts;
* the learner (this process, :class:`RayAdaptation`) owns the buffers, the demo journal and the
  agent. On a batch's arrival it inverts and journals its corrections (flushed) *before* it
  acknowledges them (``on_ack``) and hands the worker its next call; then it runs the batch's
  update steps (the synchronous loop's UTD per chunk, the burst after the warm-up), looking for
  other workers' batches between two update steps;
* weights are broadcast with versions: every ``publish_every`` update steps the learner puts one
  :class:`~unisteer.adapt.asynchronous.Snapshot` (version, checksum) in Ray's object store, and each
  call carries the reference to the latest; a worker loads it at its next chunk boundary if it is
  newer, checking the checksum;
* a worker whose call has not returned within ``deadline_s`` (hung, or its machine gone) or whose
  process died is killed and replaced by a fresh worker (a new incarnation, a fresh episode); the
  batch it was acting on is lost, none of it was acknowledged, and every correction of every batch
  that arrived is in the journal. The deadlines are read on the learner's
  ``deadline_clock`` (``time.monotonic``; a test passes its own, so that no deadline depends on the
  machine's speed).

Rounds, evaluations, checkpoints and the summary are :class:`~unisteer.adapt.run.RunBase`'s: a
round ends when ``episodes_per_round`` episodes have finished across the workers (episodes still
running carry over to the next round). Each round grants ``pure_human_per_round`` pure human
trajectories, as the synchronous loop's rounds start with: the learner hands one grant with each
call until the round's are given, and the worker makes the next episode it starts a pure one. A
worker that is replaced owes its grants that did not end in a finished pure episode (held, or its
pure episode cut off with it): they go back to the round's (``rollout/pure_human`` counts what
finished).
Resuming restarts the workers on fresh episodes.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from unisteer.adapt.accounting import RoundStats
from unisteer.adapt.asynchronous import ActingCopy, LearnerError, WeightBoard, control_pacer, paced_chunk
from unisteer.adapt.config import AdaptConfig
from unisteer.adapt.episodes import reset_training_episode
from unisteer.adapt.loop import Adaptation
from unisteer.adapt.stepper import ChunkStepper, chunk_noise
from unisteer.constants import CONTROL_HZ


@dataclass
class RayOptions:
    """How the Ray actor/learner runs (none changes what is learned from a stream of data)."""

    num_workers: int = 2
    """Simulation workers (Ray actors, one CPU each)."""
    chunks_per_call: int = 4
    """Chunks a worker acts per call before it hands its transitions to the learner."""
    calls_in_flight: int = 2
    """Calls queued per worker: with 2 the worker starts its next call the moment one returns,
    without waiting for the learner to take the batch in (its corrections are journaled, and
    acknowledged, when the learner does)."""
    pace_hz: float | None = CONTROL_HZ
    """Real-time pacing of each worker's control steps (a robot's 30 Hz); ``None``: as fast as the
    simulator goes. Each batch carries its control periods."""
    publish_every: int = 5
    """Update steps between weight broadcasts (the learner also broadcasts when it goes idle)."""
    deadline_s: float = 60.0
    """A call that has not returned within this many seconds marks its worker lost."""
    startup_s: float = 300.0
    """How long a new worker may take to start (the process starts, imports torch and the
    simulator, loads the policy) before it is replaced; its calls' deadlines start after it."""
    max_replacements: int = 10
    """``LearnerError`` once more workers than this had to be replaced (a systematic failure)."""
    fault: dict[str, Any] | None = None
    """Tests only: ``{"slot": i, "call": k, "kind": "hang" | "exit"}`` makes the first incarnation
    of worker ``i`` hang (blocked for good on an event nothing sets) or die (``os._exit``) in its
    ``k``-th call."""

    def __post_init__(self) -> None:
        if min(self.num_workers, self.chunks_per_call, self.publish_every, self.calls_in_flight) < 1:
            raise ValueError("num_workers, chunks_per_call, calls_in_flight and publish_every must be >= 1")
        if self.pace_hz is not None and not self.pace_hz > 0:
            raise ValueError(f"pace_hz must be None or > 0, got {self.pace_hz}")
        if not self.deadline_s > 0 or self.startup_s < 0:
            raise ValueError(f"deadline_s must be > 0 and startup_s >= 0, got {self.deadline_s}, "
                             f"{self.startup_s}")


class SimWorker:
    """One simulation worker (wrapped as a Ray actor by :func:`_actor_class`).

    Args:
        cfg: the run's config as a dict; policy_dir: the frozen base policy's directory;
        slot: the worker's index; incarnation: how many workers held this slot before (seeds the
        episodes and the sampling, so a replacement does not replay its predecessor's episodes);
        fault: as :attr:`RayOptions.fault` (applied by the first incarnation only).
    """

    def __init__(self, cfg: dict[str, Any], policy_dir: str, slot: int, incarnation: int = 0,
                 fault: dict[str, Any] | None = None, pace_hz: float | None = None) -> None:
        from unisteer.adapt.learner import build_noise_agent, steered_policy
        from unisteer.envs import make, task_class
        from unisteer.policies import FlowMatchingPolicy

        torch.set_num_threads(1)
        self.cfg = AdaptConfig.from_dict(cfg)
        self.slot, self.incarnation = slot, incarnation
        self.fault = fault if incarnation == 0 else None
        self.steered = steered_policy(self.cfg, FlowMatchingPolicy.load(policy_dir))
        self.env = make(self.cfg.task, obs_mode=self.cfg.obs_mode, shift=self.cfg.shift,
                        image_size=int(self.steered.policy.config.image_size))
        self.task_cls = task_class(self.cfg.task)
        self.human = self.cfg.make_human(self.steered.horizon)
        seed = [self.cfg.seed, 1000 + slot, incarnation]
        self.acting = ActingCopy(build_noise_agent(self.cfg, self.steered, sac=self.cfg.sac_config()),
                                 seed=int(np.random.default_rng(seed).integers(2**31 - 1)))
        gen_seed = int(np.random.default_rng([*seed, 1]).integers(2**31 - 1))
        self.noise_gen = torch.Generator().manual_seed(gen_seed)
        self.seed, self.episodes, self.calls, self.round = seed, 0, 0, -1
        self.pure_grants = 0  # pure episodes granted, not started yet
        self.pacer = control_pacer(pace_hz) if pace_hz is not None else None
        self.stepper = ChunkStepper(self.steered, self.human, self.env, self._execute)
        self.in_episode = False
        self._weights_ref: Any = None

    def ping(self) -> tuple[int, int]:
        return self.slot, self.incarnation

    def _start_episode(self) -> None:
        rng = np.random.default_rng([*self.seed, self.episodes])
        obs = reset_training_episode(self.env, self.task_cls, rng, self.cfg.ood_fraction)
        pure = self.human is not None and self.pure_grants > 0
        self.pure_grants -= int(pure)
        self.stepper.begin(obs, episode=self.episodes, pure=pure)
        self.in_episode = True

    def collect(self, n_chunks: int, weights: list[Any] | None, *, warm: bool,
                round_index: int, pure_grants: int = 0) -> dict[str, Any]:
        """Act ``n_chunks`` chunks with the latest weights (``[ObjectRef of a Snapshot]``, loaded at
        the call's first chunk boundary if newer; ``z ~ N(0, I)`` while ``warm``). Returns ``{"slot",
        "incarnation", "version" (loaded), "chunks": [...], "episodes": [...]}``: per chunk its
        :class:`~unisteer.adapt.stepper.Transition` (a correction's ``action_h: (H, 7)`` and
        ``cond`` for the learner's inversion); per finished episode its success and chunk counts;
        ``periods`` / ``boundary`` / ``takeover``: the control periods (s) of this call's steps when
        paced (as :func:`control_pacer`).
        ``pure_grants``: pure human episodes granted with this call (the next ones it starts)."""
        import ray

        self.calls += 1
        if self.fault and self.fault["slot"] == self.slot and self.fault["call"] == self.calls:
            if self.fault["kind"] == "exit":
                import os

                os._exit(3)
            threading.Event().wait()  # hung: nothing sets it; the learner's ray.kill ends the process
        if self.human and round_index != self.round:
            self.human.begin_round(round_index)
            self.round = round_index
        self.pure_grants += int(pure_grants)
        if weights is not None and weights[0] != self._weights_ref:  # at this chunk boundary
            self.acting.load(ray.get(weights[0]))  # a no-op unless newer; checksum checked
            self._weights_ref = weights[0]
        chunks, episodes = [], []
        for _ in range(n_chunks):
            if not self.in_episode:
                self._start_episode()
            z = chunk_noise(self.steered, self.stepper.actor_obs, warm=warm, generator=self.noise_gen,
                            act=self.acting.act)
            rec = self.stepper.step(z)
            chunks.append(rec.transition(version=self.acting.version))
            if rec.done:
                episodes.append({"success": rec.terminated, **self.stepper.end_counts()})
                self.episodes += 1
                self.in_episode = False
                if self.pacer:
                    self.pacer.restart()
        out = {"slot": self.slot, "incarnation": self.incarnation, "version": self.acting.version,
               "chunks": chunks, "episodes": episodes, "periods": [], "boundary": [], "takeover": []}
        if self.pacer:
            out.update(periods=list(self.pacer.periods), boundary=list(self.pacer.boundary),
                       takeover=list(self.pacer.takeover))
            del self.pacer.periods[:], self.pacer.boundary[:], self.pacer.takeover[:]
        return out

    def _execute(self, actions: np.ndarray, takeover: bool = False) -> Any:
        """Execute a chunk, each step at its tick of the pacer (if any)."""
        return paced_chunk(self.env, actions, self.pacer, takeover=takeover)


def _actor_class() -> Any:
    """:class:`SimWorker` as a Ray actor class (one CPU, no restarts: the learner replaces it)."""
    import ray

    return ray.remote(num_cpus=1, max_restarts=0)(SimWorker)


class RayAdaptation(Adaptation):
    """:class:`Adaptation` whose episodes are acted by :class:`SimWorker` Ray actors; ``options``
    as :class:`RayOptions`; ``on_ack(seq)`` is called with each correction's sequence number once
    it is journaled. Needs ``ray.init`` first (a local instance or a cluster) and a base policy on
    disk that every worker can read (``policy_dir``; default: the run's pretrained one).
    ``deadline_clock`` (seconds, default ``time.monotonic``) is what the workers' start and call
    deadlines are read on."""

    def __init__(self, *args: Any, options: RayOptions | None = None, policy_dir: str | None = None,
                 on_ack: Callable[[int], None] | None = None,
                 deadline_clock: Callable[[], float] = time.monotonic,
                 **kwargs: Any) -> None:
        self.options = options or RayOptions()
        self.on_ack = on_ack
        self.deadline_clock = deadline_clock
        super().__init__(*args, **kwargs)
        self.worker_policy_dir = policy_dir or self.policy_dir
        if self.worker_policy_dir is None:
            raise ValueError("RayAdaptation needs policy_dir when the policy is passed in memory")
        self.board = WeightBoard()
        self.replaced = self.batches = 0
        self.lost: list[dict[str, Any]] = []  # one record per replaced worker
        self.workers: dict[int, Any] = {}
        self.incarnations: dict[int, int] = {}
        self.inflight: dict[Any, int] = {}  # a collect call's ObjectRef -> its slot, oldest first
        self.starting: dict[Any, int] = {}  # a starting worker's ping -> its slot
        self.deadlines: dict[int, float] = {}  # slot -> when its oldest call (or start) is late
        self.periods: list[float] = []  # the workers' control periods (s), as they arrive
        self.boundary: list[bool] = []
        self.takeover: list[bool] = []
        self._weights_ref: list[Any] | None = None
        self._pending: deque[str] = deque()
        self._unpublished = 0
        self.steps_done, self.busy_seconds = 0, 0.0  # update steps run, their wall time (s)
        self.versions_seen: list[int] = []  # the weight version each received chunk was acted with
        self.pure_left = 0  # pure human episodes of this round not granted yet
        self.pure_owed: dict[int, int] = {}  # slot -> its grants not finished as pure episodes yet

    # ------------------------------------------------------------------ workers
    def _spawn(self, slot: int) -> None:
        """Start a worker in ``slot`` (a new incarnation); its calls go out once it answers."""
        inc = self.incarnations.get(slot, -1) + 1
        self.incarnations[slot] = inc
        self.workers[slot] = _actor_class().remote(self.cfg.to_dict(), str(self.worker_policy_dir), slot,
                                                   inc, self.options.fault, self.options.pace_hz)
        self.starting[self.workers[slot].ping.remote()] = slot
        self.deadlines[slot] = self.deadline_clock() + self.options.startup_s

    def _send(self, slot: int) -> None:
        warm = self.state.episodes < self.cfg.warmup_episodes
        grant = int(self.pure_left > 0)
        self.pure_left -= grant
        self.pure_owed[slot] = self.pure_owed.get(slot, 0) + grant
        ref = self.workers[slot].collect.remote(self.options.chunks_per_call, self._weights_ref, warm=warm,
                                                round_index=self.state.round, pure_grants=grant)
        self.inflight[ref] = slot

    def _replace(self, slot: int, why: str) -> None:
        """Kill the worker in ``slot`` (its queued calls are dropped: none of their corrections
        were acknowledged) and start a fresh one."""
        import ray

        self.replaced += 1
        self.pure_left += self.pure_owed.pop(slot, 0)  # its grants go back to the round's
        self.lost.append({"slot": slot, "incarnation": self.incarnations[slot], "why": why,
                          "env_steps": self.state.env_steps})
        for pending in (self.inflight, self.starting):
            for ref in [r for r, s in pending.items() if s == slot]:
                del pending[ref]
        ray.kill(self.workers[slot], no_restart=True)
        if self.replaced > self.options.max_replacements:
            raise LearnerError(f"{self.replaced} workers lost (last: slot {slot}, {why}); giving up")
        self._spawn(slot)

    def _publish(self) -> None:
        import ray

        snap = self.board.publish({"encoder": self.agent.encoder, "actor": self.agent.actor},
                                  num_updates=self.agent.num_updates)
        self._weights_ref = [ray.put(snap)]  # one copy in the object store, every worker reads it
        self._unpublished = 0

    # ------------------------------------------------------------------ the learner
    def _ingest(self, batch: dict[str, Any], rs: RoundStats, bar: tqdm) -> None:
        """The batch's chunks through the one ingest (:meth:`Adaptation._ingest_chunk`: each
        correction inverted and journaled, then acknowledged; the buffers; the update steps
        queued), then its finished episodes (:meth:`Adaptation._episode_over`)."""
        self.batches += 1
        self.periods.extend(batch["periods"])
        self.boundary.extend(batch["boundary"])
        self.takeover.extend(batch["takeover"])
        for t in batch["chunks"]:
            self.versions_seen.append(t.version)
            self._ingest_chunk(t, rs, bar, stored=[])  # no value fit: episodes arrive in pieces
        for ep in batch["episodes"]:
            self._episode_over(rs, bar, **ep)
            if ep["pure"]:
                self.pure_owed[batch["slot"]] -= 1

    def _update(self) -> None:
        """Queue a chunk's update steps (:meth:`_play_round` runs them between polls)."""
        self._pending.extend(self._chunk_steps())

    def _burst(self, bar: tqdm) -> None:  # noqa: ARG002
        self._pending.extend(self._burst_steps())

    def _poll(self, rs: RoundStats, bar: tqdm, timeout: float) -> None:
        """Take in every returned call (waiting up to ``timeout`` s for one); replace a worker whose
        process died, or whose oldest call (or start) is past its deadline."""
        import ray

        refs = [*self.starting, *self.inflight]
        ready, _ = ray.wait(refs, num_returns=len(refs), timeout=timeout) if refs else ([], [])
        for ref in ready:
            if ref in self.starting:
                slot = self.starting.pop(ref)
                try:
                    ray.get(ref)
                except (ray.exceptions.RayActorError, ray.exceptions.RayTaskError) as err:
                    self._replace(slot, f"failed to start ({type(err).__name__})")
                    continue
                for _ in range(self.options.calls_in_flight):
                    self._send(slot)
                self.deadlines[slot] = self.deadline_clock() + self.options.deadline_s
                continue
            if ref not in self.inflight:  # dropped with its replaced worker
                continue
            slot = self.inflight.pop(ref)
            try:
                batch = ray.get(ref)
            except (ray.exceptions.RayActorError, ray.exceptions.RayTaskError) as err:
                self._replace(slot, f"died ({type(err).__name__})")
                continue
            self._ingest(batch, rs, bar)  # journals its corrections: the acknowledgement
            self._send(slot)
            self.deadlines[slot] = self.deadline_clock() + self.options.deadline_s  # its next call began
        now = self.deadline_clock()
        busy = set(self.inflight.values()) | set(self.starting.values())
        for slot in sorted(busy):
            if now > self.deadlines[slot]:
                mine = [r for r, s in (*self.starting.items(), *self.inflight.items()) if s == slot]
                if ray.wait(mine[:1], timeout=0)[0]:  # it answered while the learner was busy
                    continue
                what = "start" if slot in self.starting.values() else "answer"
                limit = self.options.startup_s if what == "start" else self.options.deadline_s
                self._replace(slot, f"did not {what} within {limit:g} s")

    def _play_round(self, rs: RoundStats, bar: tqdm) -> None:
        steps = {"rl": self._rl_step, "sft": self._sft_step}
        self.pure_left = self.cfg.pure_human_per_round if self.human else 0  # this round's grants
        target = self.state.episodes + self.cfg.episodes_per_round
        while self.state.episodes < target and self.state.env_steps < self.cfg.total_env_steps:
            self._poll(rs, bar, 0.0 if self._pending else 0.05)
            if self._pending:
                start = time.perf_counter()
                steps[self._pending.popleft()]()
                self.busy_seconds += time.perf_counter() - start
                self.steps_done += 1
                self._unpublished += 1
                if self._unpublished >= self.options.publish_every:
                    self._publish()
            elif self._unpublished:
                self._publish()

    def _round_metrics(self) -> dict[str, float]:
        """Adds ``ray/*``: the broadcast version, workers replaced so far, update steps queued,
        corrections journaled, batches received."""
        latest = self.board.latest()
        return {**super()._round_metrics(),
                "ray/weight_version": float(latest.version if latest else -1),
                "ray/workers_replaced": float(self.replaced),
                "ray/pending_steps": float(len(self._pending)),
                "ray/acked_corrections": float(self.acked),
                "ray/batches": float(self.batches)}

    def _extra_state(self) -> dict[str, Any]:
        return {**super()._extra_state(), "ray_pending": list(self._pending)}

    def _load_extra_state(self, ck: dict[str, Any]) -> None:
        super()._load_extra_state(ck)
        self._pending = deque(ck["ray_pending"])

    def run(self, *, max_rounds: int | None = None) -> dict[str, Any]:
        """As :meth:`RunBase.run`, with the workers acting for its duration (killed at the end)."""
        import ray

        if not ray.is_initialized():
            raise LearnerError("RayAdaptation needs ray.init() (a local instance or a cluster) first")
        self._publish()  # version 0
        for slot in range(self.options.num_workers):
            self._spawn(slot)
        try:
            return super().run(max_rounds=max_rounds)
        finally:
            for w in self.workers.values():
                ray.kill(w, no_restart=True)
            self.workers, self.inflight, self.starting = {}, {}, {}
