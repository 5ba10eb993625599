"""The actor side of every method: one chunk step, one record.

Every adaptation method acts the same way at a decision boundary (paper, Algorithm 1, lines 4-9):
observe the state once (the base's ``cond`` and what the noise actor reads), choose a noise,
decode a proposal ``G(s, z)``, show it to the human (who may replace it with a correction),
execute the first ``execute_steps`` actions, observe the next state. :class:`ChunkStepper` does
exactly that for one environment and returns a :class:`ChunkRecord` holding everything a
transition needs; the methods differ only in where the noise comes from (the caller passes it,
:func:`chunk_noise` for the noise methods) and what they do with the record. The noise methods'
learner takes in the record's :class:`Transition` (``Adaptation._ingest_chunk``, the one ingest of
the synchronous loop, the learner thread and the Ray learner). The in-process loop
(:mod:`unisteer.adapt.loop`), its asynchronous variant, the Ray workers
(:mod:`unisteer.adapt.ray_workers`), DAgger and HG-DAgger all step through this class.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from unisteer.adapt.steered import SteeredPolicy

Execute = Callable[[np.ndarray, bool], Any]
"""``execute(actions: (n, 7), takeover) -> ChunkResult``: run the actions on the environment
(``takeover``: they are the human's)."""

Prepare = Callable[[np.ndarray, torch.Tensor, dict[str, np.ndarray]], Any]
"""``prepare(action_h: (H, 7), cond: (1, C), actor_obs) -> anything``: called with a correction
before it is executed (the synchronous loop inverts it there); its result is the record's
``prepared``."""


@dataclass
class ChunkRecord:
    """One executed chunk: everything its transition needs.

    ``episode``/``index``: the run's episode index and the chunk's index in it (0-based).
    ``actor_obs``/``next_actor_obs``: what the noise actor reads before and after the chunk
    (``{key: (...)}``, one observation). ``cond``: ``(1, C)``, the base's condition of the state
    before the chunk. ``z``: the noise the chunk was decoded from, ``actor_noise_shape`` (None when
    the caller chose none, or for a correction). ``action_h``: the human's chunk ``(H, 7)``,
    environment units (None: the policy's chunk was executed). ``executed``: the actions run,
    ``(steps, 7)``. ``reward``: the environment's reward summed over the steps. ``result``: the
    environment's :class:`~unisteer.envs.ChunkResult` (its ``obs`` is the next observation).
    """

    episode: int
    index: int
    actor_obs: dict[str, np.ndarray]
    next_actor_obs: dict[str, np.ndarray]
    cond: torch.Tensor
    z: torch.Tensor | None
    proposal: np.ndarray
    action_h: np.ndarray | None
    executed: np.ndarray
    new_intervention: bool
    result: Any
    prepared: Any = None

    @property
    def corrected(self) -> bool:
        """Whether the human's chunk was executed."""
        return self.action_h is not None

    @property
    def steps(self) -> int:
        return int(self.result.steps)

    @property
    def reward(self) -> float:
        return float(self.result.reward)

    @property
    def terminated(self) -> bool:
        return bool(self.result.terminated)

    @property
    def truncated(self) -> bool:
        return bool(self.result.truncated)

    @property
    def done(self) -> bool:
        return self.terminated or self.truncated

    @property
    def flags(self) -> dict[str, bool]:
        return {"terminated": self.terminated, "truncated": self.truncated}

    def transition(self, *, version: int = 0) -> Transition:
        """What the learner takes in of this chunk (``version``: of the actor weights it acted with)."""
        return Transition(
            episode=self.episode, index=self.index, actor_obs=self.actor_obs,
            next_actor_obs=self.next_actor_obs, reward=self.reward, terminated=self.terminated,
            truncated=self.truncated, steps=self.steps, z=self.z,
            action_h=self.action_h, cond=self.cond if self.corrected else None,
            new_intervention=self.new_intervention, prepared=self.prepared, version=version)


@dataclass(frozen=True)
class Transition:
    """One chunk as the noise methods' learner takes it in (:meth:`ChunkRecord.transition`; what a
    Ray worker sends): the record without the proposal, the executed actions and the environment's
    result. Fields as :class:`ChunkRecord`'s; ``reward`` is the environment's (the learner applies
    its reward convention); ``cond`` is kept for a correction only (its inversion needs it);
    ``version``: the actor weights' version it was acted with (Ray; 0 elsewhere)."""

    episode: int
    index: int
    actor_obs: dict[str, np.ndarray]
    next_actor_obs: dict[str, np.ndarray]
    reward: float
    terminated: bool
    truncated: bool
    steps: int
    z: torch.Tensor | None
    action_h: np.ndarray | None
    cond: torch.Tensor | None
    new_intervention: bool
    prepared: Any = None
    version: int = 0

    @property
    def corrected(self) -> bool:
        return self.action_h is not None

    @property
    def flags(self) -> dict[str, bool]:
        return {"terminated": self.terminated, "truncated": self.truncated}


def chunk_noise(steered: SteeredPolicy, actor_obs: dict[str, np.ndarray], *, warm: bool,
                generator: torch.Generator, act: Callable[[dict[str, np.ndarray]], torch.Tensor],
                ) -> torch.Tensor:
    """The noise methods' choice at a boundary, ``(1, *actor_noise_shape)``: the base policy's own
    ``N(0, I)`` (drawn from ``generator``, in the actor's parametrisation) while ``warm``, else
    ``act`` (the noise actor's sample) on a batch of the one ``actor_obs``."""
    if warm:
        return torch.randn((1, *steered.actor_noise_shape), generator=generator)
    return act({k: v[None] for k, v in actor_obs.items()})


class ChunkStepper:
    """Chunk steps of one environment's episodes (module docstring).

    Args:
        steered: the frozen base behind its steering (``observe``, ``decode``, ``execute_steps``);
            HG-DAgger passes its learner's snapshot.
        human: the simulated human or a person's takeover source (``begin_episode``,
            ``intervene``); None: nobody takes over.
        env: the environment (the human reads it; ``execute`` runs on it).
        execute: how a chunk is run (:data:`Execute`; default
            :func:`unisteer.envs.execute_chunk`, unpaced).
        observe: False skips the per-chunk ``steered.observe`` (a method whose human acts alone
            and that reads no condition: DAgger); ``cond`` and the observations are then None.
    """

    def __init__(self, steered: SteeredPolicy, human: Any, env: Any, execute: Execute | None = None,
                 *, observe: bool = True) -> None:
        self.steered = steered
        self.human = human
        self.env = env
        self.execute = execute or _execute_chunk(env)
        self.observe = observe
        self.obs: dict[str, np.ndarray] | None = None
        self.episode = -1
        self.pure = False
        self.index = 0
        self.human_chunks = 0
        self.policy_chunks = 0
        self._prev_human = False
        self.cond: torch.Tensor | None = None
        self.actor_obs: dict[str, np.ndarray] | None = None

    def begin(self, obs: dict[str, np.ndarray], *, episode: int, pure: bool) -> None:
        """Start episode ``episode`` at ``obs`` (the environment was just reset); ``pure``: the
        human drives the whole episode."""
        self.obs, self.episode, self.pure = obs, episode, pure
        if self.human:
            self.human.begin_episode(self.env, pure=pure)
        self.index = self.human_chunks = self.policy_chunks = 0
        self._prev_human = False
        if self.observe:
            self.cond, self.actor_obs = self.steered.observe(obs)

    def step(self, z: torch.Tensor | None, *, prepare: Prepare | None = None,
             execute_policy: Execute | None = None) -> ChunkRecord:
        """One chunk from noise ``z: (1, *actor_noise_shape)`` (None: no proposal, the human's
        chunk is asked for against a zero chunk, as DAgger's expert labels every state).
        ``execute_policy`` runs the policy's chunks instead of ``execute`` (HG-DAgger records only
        the human's)."""
        if self.obs is None:
            raise RuntimeError("ChunkStepper.step before begin()")
        h = self.steered.execute_steps
        if z is None:
            proposal = np.zeros(self.steered.noise_shape)
        else:
            proposal = self.steered.decode(z, self.cond if self.observe else self.steered.encode(self.obs))[0]
        decision = self.human.intervene(self.env, self.obs, proposal) if self.human else None
        corrected = decision is not None and decision.chunk is not None
        chunk = decision.chunk if corrected else proposal
        prepared = prepare(chunk, self.cond, self.actor_obs) if corrected and prepare is not None else None
        run = self.execute if corrected or execute_policy is None else execute_policy
        res = run(chunk[:h], corrected)
        next_cond, next_actor_obs = self.steered.observe(res.obs) if self.observe else (None, None)
        record = ChunkRecord(
            episode=self.episode, index=self.index, actor_obs=self.actor_obs, next_actor_obs=next_actor_obs,
            cond=self.cond, z=None if corrected or z is None else z[0], proposal=proposal,
            action_h=chunk if corrected else None, executed=np.asarray(chunk[: res.steps]),
            new_intervention=corrected and not self._prev_human, result=res, prepared=prepared)
        self.human_chunks += int(corrected)
        self.policy_chunks += int(not corrected)
        self._prev_human = corrected
        self.index += 1
        self.obs, self.cond, self.actor_obs = res.obs, next_cond, next_actor_obs
        return record

    def end_counts(self) -> dict[str, Any]:
        """The finished episode's ``human_chunks``, ``policy_chunks`` and ``pure``."""
        return {"human_chunks": self.human_chunks, "policy_chunks": self.policy_chunks, "pure": self.pure}


def _execute_chunk(env: Any) -> Execute:
    from unisteer.envs import execute_chunk

    return lambda actions, takeover: execute_chunk(env, actions)  # noqa: ARG005
