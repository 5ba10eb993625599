"""The paper's Algorithm 1, top to bottom: UniSteer (and DSRL, the same loop without a human).

One RL step is one chunk. At each chunk boundary the loop encodes the state once, samples
``z ~ psi(.|s)`` (``N(0, I)`` during warm-up), decodes the chunk ``a = G(s, z)`` once and shows it to
the human (UniSteer only), who may take over with a correction ``a_h``:

* autonomous chunk: execute ``a``; store ``(s, z, r, s')`` in the RL buffer;
* corrected chunk: invert ``a_h -> hat z_h`` with the decoder of the same state, execute ``a_h``,
  store ``(s, hat z_h, r, s')`` in the RL buffer and, with ``a_h`` and the inversion error, in the
  demo buffer (journaled to disk as it grows, so a killed run loses no completed correction).

After every chunk (past warm-up) come the update steps of the configured schedule
(:data:`SCHEDULE_ORDER`, :func:`chunk_update_steps`: SFT on a demo batch, SAC on an RL batch).
Episodes are grouped in rounds;
each round ends with accounting, an optional evaluation with the 20-trial protocol, and a
checkpoint from which ``resume`` continues.

Read :class:`Adaptation` from the top: a round, an episode, a chunk's ingest, a correction's noise,
the update steps. What the run holds around it (the agent, the buffers, checkpoints, diagnostics,
the acting hooks) is :class:`~unisteer.adapt.noise_run.NoiseRun`; rounds, evaluations and the run
directory are :class:`~unisteer.adapt.run.RunBase`'s.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from unisteer.adapt.accounting import RoundStats
from unisteer.adapt.diagnostics import target_at_clip
from unisteer.adapt.noise_run import NoiseRun
from unisteer.adapt.stepper import ChunkStepper, Transition, chunk_noise
from unisteer.adapt.supervision import direct_update, sft_update
from unisteer.rl import sample_mixed

NO_INVERSION = -1.0
"""``inversion_error`` of a demo row under direct action supervision (no noise target exists)."""

SCHEDULE_ORDER: dict[str, tuple[str, ...]] = {
    "sft_then_rl": ("sft", "rl"),  # each pair: an SFT step, then a SAC step (the paper's order)
    "rl_then_sft": ("rl", "sft"),
    "sft_only": ("sft",),
    "rl_only": ("rl",),
}
"""The update steps of one pair, in order, per ``AdaptConfig.schedule``."""


def chunk_update_steps(schedule: str, *, rl_updates: int, sft_updates: int) -> list[str]:
    """The update steps after one chunk, in order (``"sft"``: one SFT step on a demo batch,
    ``"rl"``: one SAC update on an RL batch): ``max(rl_updates, sft_updates)`` pairs in the order
    of :data:`SCHEDULE_ORDER`, the step of a kind left out once its count is used up.

    >>> chunk_update_steps("sft_then_rl", rl_updates=3, sft_updates=1)
    ['sft', 'rl', 'rl', 'rl']
    """
    order = SCHEDULE_ORDER[schedule]
    counts = {"rl": rl_updates if "rl" in order else 0, "sft": sft_updates if "sft" in order else 0}
    return [step for i in range(max(counts.values(), default=0)) for step in order if i < counts[step]]


class Adaptation(NoiseRun):
    """DSRL (``method="dsrl"``) or UniSteer (``method="unisteer"``): Algorithm 1 on the state of
    :class:`~unisteer.adapt.noise_run.NoiseRun`; see :class:`~unisteer.adapt.run.RunBase` for the
    arguments."""

    def _play_round(self, rs: RoundStats, bar: tqdm) -> None:
        """One round's rollouts (Algorithm 1, line 2), the first ``pure_human_per_round`` of them
        the human's alone."""
        for e in range(self.cfg.episodes_per_round):
            if self.state.env_steps >= self.cfg.total_env_steps:
                break
            self._episode(rs, pure=self.human is not None and e < self.cfg.pure_human_per_round, bar=bar)

    def _episode(self, rs: RoundStats, *, pure: bool, bar: tqdm) -> None:
        """One rollout (Algorithm 1, lines 3-13): per chunk, the noise (:func:`chunk_noise`:
        ``N(0, I)`` during the warm-up, then the actor's sample), one
        :class:`~unisteer.adapt.stepper.ChunkStepper` step (decode, the human, execute; a
        correction's noise prepared before it runs) and its :meth:`_ingest_chunk`; after the episode
        the value fit and :meth:`_episode_over`. Unlike the paper's listing, whose updates follow the
        rollout (lines 14-16), the update steps come after each chunk, as in DSRL (``utd_ratio``)."""
        obs = self.start_episode(pure=pure)
        stepper = ChunkStepper(self.steered, self.human, self.env, self._execute_step)
        stepper.begin(obs, episode=self.state.episodes, pure=pure)
        self._begin_episode()
        warm = self.state.episodes < self.cfg.warmup_episodes
        stored: list[list[Any]] = []  # [actor_obs, noise, reward] per chunk with a noise

        def prepare(chunk: np.ndarray, cond: torch.Tensor, actor_obs: dict[str, np.ndarray]) -> Any:
            return self._prepare_correction(chunk, cond, rs, actor_obs)

        while True:
            self._chunk_boundary()
            z = chunk_noise(self.steered, stepper.actor_obs, warm=warm, generator=self.noise_gen,
                            act=self._act)
            rec = stepper.step(z, prepare=prepare)
            self._ingest_chunk(rec.transition(), rs, bar, stored)
            if rec.done:
                break
        if not warm:
            self._fit_value(stored, terminated=rec.terminated)
        self._episode_over(rs, bar, success=rec.terminated, **stepper.end_counts())

    def _ingest_chunk(self, t: Transition, rs: RoundStats, bar: tqdm, stored: list[list[Any]]) -> None:
        """The learner's side of one chunk, for every scheduler (this loop, the learner thread's,
        the Ray learner's): the transition into the buffers (:meth:`_store_correction` or
        :meth:`_store_policy_chunk`, ``stored`` as there), the counters, and, once the warm-up
        episodes are in, the chunk's update steps (:meth:`_update`: run now, credited to the
        learner thread, or queued)."""
        cfg, st = self.cfg, self.state
        row = {"obs": t.actor_obs, "reward": self._chunk_reward(t.reward, t.terminated),
               "next_obs": t.next_actor_obs, "flags": t.flags}
        if t.corrected:
            self._store_correction(t.prepared, np.array(t.action_h), t.cond, row, rs, stored)
            rs.interventions += int(t.new_intervention)
            rs.human_steps += t.steps
        else:
            self._store_policy_chunk(row, t.z, stored)
        st.env_steps += t.steps
        st.chunks += 1
        rs.env_steps += t.steps
        bar.update(t.steps)
        if st.episodes >= cfg.warmup_episodes and self._has_rl_rows():
            self._update()

    def _store_correction(self, prepared: Any, chunk: np.ndarray, cond: torch.Tensor,
                          row: dict[str, Any], rs: RoundStats, stored: list[list[Any]]) -> None:
        """Store an executed correction ``chunk: (H, 7)`` (Algorithm 1, line 8): ``row`` holds
        ``obs``, ``reward``, ``next_obs`` (actor observations) and ``flags`` (terminated /
        truncated); its noise is ``prepared`` (:meth:`_correction_noise` before it ran) or made now
        (the Ray learner's corrections arrive after they ran); ``stored`` gets ``[obs, noise,
        reward]`` for the episode's value fit."""
        noise = prepared if prepared is not None else self._correction_noise(chunk, cond, rs, row["obs"])
        z_rl = self._write_correction(noise, chunk, row)
        if z_rl is not None:
            stored.append([row["obs"], z_rl, row["reward"]])

    def _write_correction(self, noise: tuple[torch.Tensor | None, torch.Tensor, float], chunk: np.ndarray,
                          row: dict[str, Any]) -> torch.Tensor | None:
        """The one place a correction enters the buffers (every scheduler's, the learner thread's
        included): the demo buffer's row (the journal append, flushed; then ``on_ack(seq)``),
        then, unless ``direct`` (``noise[0]`` None), the RL and intervention rows. ``noise``:
        :meth:`_correction_noise`'s ``(RL noise, SFT target, error)``. Returns the RL noise."""
        z_rl, target, err = noise
        obs, reward, next_obs, flags = row["obs"], row["reward"], row["next_obs"], row["flags"]
        self.demo_buffer.add(obs, target, reward, next_obs, **flags, action_h=chunk.astype(np.float32),
                             inversion_error=err)
        self.acked += 1
        if self.on_ack is not None:
            self.on_ack(self.acked - 1)
        if z_rl is not None:
            self.rl_buffer.add(obs, z_rl, reward, next_obs, **flags)
            self.intervention_buffer.add(obs, z_rl, reward, next_obs, **flags)
        return z_rl

    def _store_policy_chunk(self, row: dict[str, Any], z: torch.Tensor, stored: list[list[Any]]) -> None:
        """Store a chunk the policy chose with noise ``z: actor_noise_shape`` (Algorithm 1, line 11;
        ``row`` as in :meth:`_store_correction`)."""
        self.rl_buffer.add(row["obs"], z, row["reward"], row["next_obs"], **row["flags"])
        stored.append([row["obs"], z, row["reward"]])

    def _episode_over(self, rs: RoundStats, bar: tqdm, *, success: bool, human_chunks: int,
                      policy_chunks: int, pure: bool) -> None:
        """Count a finished episode (every scheduler); the burst once the warm-up episodes are in."""
        self.state.episodes += 1
        if self.state.episodes >= self.cfg.warmup_episodes and not self.burst_done:
            self._burst(bar)
        rs.end_episode(success=success, human_chunks=human_chunks, policy_chunks=policy_chunks, pure=pure)

    def _prepare_correction(self, chunk: np.ndarray, cond: torch.Tensor, rs: RoundStats,
                            actor_obs: dict[str, np.ndarray]) -> Any:
        """Before a correction is executed: what :meth:`_store_correction` gets as ``prepared``;
        here :meth:`_correction_noise`, now (the asynchronous loop leaves it to its learner)."""
        return self._correction_noise(chunk, cond, rs, actor_obs)

    def _correction_noise(self, chunk: np.ndarray, cond: torch.Tensor, rs: RoundStats,
                          actor_obs: dict[str, np.ndarray] | None = None,
                          ) -> tuple[torch.Tensor | None, torch.Tensor, float]:
        """A correction ``chunk: (H, 7)``'s ``(RL noise or None, SFT target, error)``:
        :meth:`_invert`, or nothing to invert under ``direct`` supervision (Table 2's third row)."""
        if self.cfg.supervision == "direct":
            return None, torch.zeros(self.steered.actor_noise_shape), NO_INVERSION
        return self._invert(chunk, cond, rs, actor_obs)

    def _invert(
        self, chunk: np.ndarray, cond: torch.Tensor, rs: RoundStats,
        actor_obs: dict[str, np.ndarray] | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, float]:
        """Noise for a correction ``chunk: (H, 7)`` (Algorithm 1, line 6): ``(RL noise, SFT target,
        its action MSE)``.

        Full parametrisation: the RL noise is the SFT target (``rl_correction_noise=in_bound``) or
        the exact inverse (``exact``: it decodes to the executed action); the SFT target is the
        least-change in-bound noise (``target_handling=regularised``) or the exact inverse brought
        inside the actor's bound (``project``, ``clamp``). Tied: both are the best in-bound row
        ``(1, A)``. Diagnostics are recorded in ``rs``; ``actor_obs`` (the correction's actor view)
        is read by ``target_ref="actor"`` only.
        """
        cfg = self.cfg
        b = cfg.noise_bound
        out = self.steered.bounded_target(
            chunk[None],
            cond,
            b,
            method=cfg.supervision,
            iters=cfg.inversion_iters,
            clip=cfg.target_clip,
            project_steps=cfg.project_steps if cfg.target_handling == "project" else 0,
            regularise=self._regularise_options(actor_obs),
        )
        res, handled, handled_mse = out.inversion, out.handled, out.handled_mse
        # The RL noise: the exact inverse, which decodes to the executed action, or the in-bound
        # target (rl_correction_noise); a tied row cannot be exact, so the tied parametrisation
        # stores its best in-bound row (handled) either way.
        exact = self.steered.noise_param == "full" and cfg.rl_correction_noise == "exact"
        z_rl = res.noise if exact else handled
        rs.project_seconds.append(out.project_seconds)
        rs.inversion_seconds.append(res.seconds)
        rs.inversion_mse.append(float(res.recon_mse[0]))
        rs.handled_mse.append(float(handled_mse[0]))
        rs.beyond_bound.append(float(res.fraction_beyond(b)[0]))
        rs.noise_rms.append(float(res.noise_rms[0]))
        rs.target_at_clip.append(float(target_at_clip(handled, b * cfg.target_clip)[0]))
        return z_rl[0].float(), handled[0].float(), float(handled_mse[0])

    def _chunk_steps(self) -> list[str]:
        """The update steps after one chunk (:func:`chunk_update_steps`); without a human (DSRL)
        SAC only, and no SFT step before the demo buffer has a row. The asynchronous loop credits
        this bound method, so it is resolved in the learner thread when the learner reaches it."""
        cfg = self.cfg
        schedule = cfg.schedule if cfg.uses_human else "rl_only"
        has_rows = len(self.demo_buffer) > 0 or self.prior_buffer is not None
        sft = cfg.sft_updates_per_chunk if has_rows else 0
        return chunk_update_steps(schedule, rl_updates=self.agent.cfg.utd_ratio, sft_updates=sft)

    def _update(self) -> None:
        """Run :meth:`_chunk_steps` now."""
        steps = {"rl": self._rl_step, "sft": self._sft_step}
        for step in self._chunk_steps():
            steps[step]()

    def _sft_step(self) -> None:
        """One SFT step on a demo batch (Algorithm 1, line 15; ``sft_demo_fraction`` of it from the
        warm-up demonstrations' targets, all of it while no correction is in)."""
        n = self.cfg.sft_batch_size
        if self.prior_buffer is None:
            batch = self.demo_buffer.sample(n)
        elif len(self.demo_buffer) == 0:
            batch = self.prior_buffer.sample(n)
        else:
            batch = sample_mixed(self.demo_buffer, self.prior_buffer, n, self.cfg.sft_demo_fraction)
        if self.cfg.supervision == "direct":
            self.accumulate(direct_update(self.agent, self.sft_optimizer, batch, steered=self.steered))
        else:
            self.accumulate(
                sft_update(
                    self.agent,
                    self.sft_optimizer,
                    batch,
                    clip=self.cfg.target_clip,
                    max_error=self.cfg.sft_max_error,
                    output=self.cfg.sft_output,
                )
            )

    def _rl_step(self) -> None:
        """One SAC update on a batch of the RL buffer (Algorithm 1, line 16),
        ``intervention_batch_fraction`` of it from the corrected transitions (UniSteer; DSRL has
        none)."""
        start = time.perf_counter()
        frac = self.cfg.intervention_batch_fraction if self.cfg.uses_human else 0.0
        batch = sample_mixed(self.rl_buffer, self.intervention_buffer, self.agent.cfg.batch_size, frac)
        self.accumulate(self.agent.update(batch))
        self.update_seconds += time.perf_counter() - start

    def _burst_steps(self) -> list[str]:
        """The burst, once the warm-up episodes are in: ``burst_updates`` SAC updates (dsrl_pi0's
        5 000); none under ``sft_only`` or without an RL row. Marks it done."""
        self.burst_done = True
        if self.cfg.burst_updates == 0 or not self._has_rl_rows() or self.cfg.schedule == "sft_only":
            return []
        return ["rl"] * self.cfg.burst_updates

    def _burst(self, bar: tqdm) -> None:
        """Run :meth:`_burst_steps` now."""
        steps = self._burst_steps()
        if not steps:
            return
        bar.set_postfix_str(f"burst of {len(steps)} updates")
        for _ in steps:
            self._rl_step()
        bar.set_postfix_str("")
