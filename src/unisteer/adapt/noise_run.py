"""What a noise-space method's run holds, around its algorithm (:mod:`unisteer.adapt.loop`).

:class:`NoiseRun` is the state and plumbing that DSRL and UniSteer share and that Algorithm 1 does
not spell out: the noise actor and critic (:func:`~unisteer.adapt.learner.build_noise_agent`),
the buffers (RL, intervention, the journaled demo buffer, the warm-up demonstrations' targets),
what a checkpoint saves and restores, how the demo journal is rewound on resume, the round's
diagnostics (:mod:`unisteer.adapt.diagnostics`), and the acting hooks a scheduler overrides (the
learner thread's :class:`~unisteer.adapt.async_loop.AsyncAdaptation`: pacing, weight loads).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch

from unisteer.adapt.diagnostics import target_conflict, value_fit, value_gaps
from unisteer.adapt.learner import actor_obs_spec, build_noise_agent
from unisteer.adapt.run import RunBase
from unisteer.adapt.rundir import ReplayCheck
from unisteer.adapt.steered import SteeredAgent
from unisteer.envs import execute_chunk
from unisteer.rl import DemoBuffer, ReplayBuffer
from unisteer.rl.journal import JournalError, rewind_journal, scan_journal


class NoiseRun(RunBase):
    """The state of a DSRL or UniSteer run (module docstring); :class:`~unisteer.adapt.loop.Adaptation`
    adds the algorithm. See :class:`RunBase` for the arguments. The run directory also holds
    ``demo_buffer.journal``, the append-only demo buffer."""

    on_ack: Callable[[int], None] | None = None
    """Called with each correction's sequence number once it is journaled (the asynchronous and
    Ray loops take it as an argument)."""

    def _build(self, *, resume: bool) -> None:
        cfg = self.cfg
        sac = cfg.sac_config()
        shape = self.steered.actor_noise_shape
        self.agent = build_noise_agent(cfg, self.steered, sac=sac)
        spec = actor_obs_spec(self.steered)
        self.rl_buffer = ReplayBuffer(sac.replay_capacity, spec, shape, seed=cfg.seed)
        # The corrected transitions again (exact noise), for HIL-SERL-style mixed batches.
        self.intervention_buffer = ReplayBuffer(sac.replay_capacity, spec, shape, seed=cfg.seed + 2)
        journal = self.run_dir / "demo_buffer.journal"
        if resume and journal.exists():
            self.demo_buffer = DemoBuffer.from_journal(
                journal, sac.replay_capacity, seed=cfg.seed + 1, repair=True
            )
        else:
            self.demo_buffer = DemoBuffer(
                sac.replay_capacity, spec, shape, chunk_shape=self.steered.noise_shape, seed=cfg.seed + 1,
                journal=journal,
            )
        self.prior_buffer = self._warmup_targets(spec, shape) if cfg.sft_demo_fraction > 0 else None
        self.sft_optimizer = torch.optim.Adam(self.agent.actor.parameters(), lr=cfg.sft_lr)
        self.noise_gen = torch.Generator().manual_seed(cfg.seed)
        self.burst_done = False
        self.update_seconds = 0.0
        self.acked = 0  # corrections journaled (on_ack told)

    def _warmup_targets(self, spec: dict[str, Any], shape: tuple[int, int]) -> DemoBuffer:
        """The base's warm-up demonstrations as SFT rows (``sft_demo_fraction``): one row every
        ``execute_steps`` control steps of the demonstrations (a chunk-boundary state and the next
        ``H`` demonstrated actions), its target made exactly as a correction's
        (``target_handling``, from z = 0), not journaled: recomputed identically on resume."""
        from unisteer.adapt.pretrain import ensure_demos, training_pairs

        cfg, st = self.cfg, self.steered
        if cfg.obs_mode != "state" or cfg.supervision == "direct":
            raise ValueError("sft_demo_fraction needs obs_mode='state' and noise targets (not 'direct')")
        pspec = cfg.pretrain_spec()
        episodes = ensure_demos(pspec, self.runs_dir, progress=False)
        states, chunks, _ = training_pairs(pspec, episodes, st.horizon)
        states, chunks = states[:: st.execute_steps], chunks[:: st.execute_steps]
        buf = DemoBuffer(len(states), spec, shape, chunk_shape=st.noise_shape, seed=cfg.seed + 3)
        options = self._regularise_options(None, from_zero=True)
        project = cfg.project_steps if cfg.target_handling == "project" else 0
        for a in range(0, len(states), 64):
            obs = {"state": states[a: a + 64]}
            cond = st.encode(obs)
            out = st.bounded_target(chunks[a: a + 64], cond, cfg.noise_bound, method=cfg.supervision,
                                    iters=cfg.inversion_iters, clip=cfg.target_clip, project_steps=project,
                                    regularise=options)
            for i in range(len(obs["state"])):
                view = st.actor_obs({"state": obs["state"][i]}, cond=cond[i: i + 1])
                buf.add(view, out.handled[i].float(), 0.0, view, terminated=False, truncated=False,
                        action_h=chunks[a + i].astype(np.float32), inversion_error=float(out.handled_mse[i]))
        return buf

    def _regularise_options(self, actor_obs: dict[str, np.ndarray] | None, *,
                            from_zero: bool = False) -> dict[str, Any] | None:
        """:func:`~unisteer.flow.regularised_target`'s options under ``target_handling="regularised"``
        (None otherwise); ``target_ref="actor"`` reads the actor's current mean at ``actor_obs``
        unless ``from_zero`` (the warm-up demonstrations' targets, made before any learning)."""
        cfg = self.cfg
        if cfg.target_handling != "regularised":
            return None
        z_ref = None
        if cfg.target_ref == "actor" and not from_zero:
            if actor_obs is None:
                raise ValueError("target_ref='actor' needs the correction's actor observation")
            with torch.no_grad():
                z_ref = self.agent.act(self._actor_batch(actor_obs), deterministic=True)
            z_ref = self.steered.expand(z_ref).to(self.steered.policy.dtype)
        weights = None if cfg.target_weights is None else torch.tensor(cfg.target_weights)
        return {"lam": cfg.target_lambda, "z_ref": z_ref, "weights": weights, "steps": cfg.regularise_steps}

    def _persisted_rows(self) -> int:
        return self.demo_buffer.num_added

    def _set_aside(self, keep_rows: int, *, replay: bool = True) -> ReplayCheck:
        path = self.run_dir / "demo_buffer.journal"
        if not path.exists():
            return ReplayCheck([])
        if not replay:  # a person's corrections: keep every complete row
            rows = scan_journal(path).rows
            if rows < keep_rows:
                raise JournalError(f"{path} holds {rows} rows but the checkpoint counted {keep_rows}")
            rw = rewind_journal(path, rows)  # moves a torn tail aside only
            return ReplayCheck([], None, rw.torn.name if rw.torn else None, rw.torn_bytes,
                               kept=rows - keep_rows)
        rw = rewind_journal(path, keep_rows)
        return ReplayCheck(
            rw.records, rw.aside.name if rw.aside else None, rw.torn.name if rw.torn else None, rw.torn_bytes
        )

    def _watch_replay(self, check: ReplayCheck) -> None:
        self.demo_buffer.journal.on_append = check.check

    def _extra_state(self) -> dict[str, Any]:
        return {
            "agent": self.agent.state_dict(),
            "rl_buffer": self.rl_buffer.state_dict(),
            "intervention_buffer": self.intervention_buffer.state_dict(),
            "demo_rng": self.demo_buffer.rng.bit_generator.state,
            "sft_optimizer": self.sft_optimizer.state_dict(),
            "noise_gen": self.noise_gen.get_state(),
            "burst_done": self.burst_done,
            **({"prior_rng": self.prior_buffer.rng.bit_generator.state} if self.prior_buffer else {}),
        }

    def _load_extra_state(self, ck: dict[str, Any]) -> None:
        self.agent.load_state_dict(ck["agent"])
        self.rl_buffer.load_state_dict(ck["rl_buffer"])
        self.intervention_buffer.load_state_dict(ck["intervention_buffer"])
        self.demo_buffer.rng.bit_generator.state = ck["demo_rng"]  # its rows come from the journal
        self.sft_optimizer.load_state_dict(ck["sft_optimizer"])
        self.noise_gen.set_state(ck["noise_gen"])
        self.burst_done = bool(ck["burst_done"])
        if self.prior_buffer is not None:
            self.prior_buffer.rng.bit_generator.state = ck["prior_rng"]

    def _round_metrics(self) -> dict[str, float]:
        """``train/num_updates`` (SAC updates so far), ``train/update_seconds`` (their wall time
        in this process; a resumed run counts from the resume) and :meth:`_value_diagnostics`."""
        return {
            "train/num_updates": float(self.agent.num_updates),
            "train/update_seconds": self.update_seconds,
            **self._value_diagnostics(),
            **self._target_diagnostics(),
        }

    def _target_diagnostics(self) -> dict[str, float]:
        """:func:`~unisteer.adapt.diagnostics.target_conflict` over every correction so far (none
        under ``direct``: no noise target)."""
        if self.cfg.supervision == "direct":
            return {}
        return target_conflict(self.demo_buffer, self.steered.normalize_chunk)

    def _value_diagnostics(self) -> dict[str, float]:
        """:func:`~unisteer.adapt.diagnostics.value_gaps` on the RL buffer and the demo buffer's
        targets (none under ``direct``)."""
        buffers = {"stored": self.rl_buffer}
        if self.cfg.supervision != "direct":
            buffers["target"] = self.demo_buffer
        return value_gaps(self.agent, buffers)

    def _log_value_fit(self, rows: Sequence[Sequence[Any]], *, terminated: bool) -> None:
        """:func:`~unisteer.adapt.diagnostics.value_fit` over one episode's ``(actor_obs, z,
        reward)`` rows, into the round's means."""
        self.accumulate(value_fit(self.agent, rows, terminated=terminated))

    def _fit_value(self, stored: list[list[Any]], *, terminated: bool) -> None:
        """After a post-warm-up episode: :meth:`_log_value_fit` over its stored rows."""
        self._log_value_fit(stored, terminated=terminated)

    def _begin_episode(self) -> None:
        """Hook: an episode begins (the asynchronous loop restarts its pacer)."""

    def _chunk_boundary(self) -> None:
        """Hook: before each chunk's noise is chosen (the asynchronous loop loads new weights)."""

    def _act(self, batch: dict[str, np.ndarray]) -> torch.Tensor:
        """The noise actor's sample ``(1, *actor_noise_shape)`` for a batch of one observation."""
        return self.agent.act(batch)

    def _actor_batch(self, actor_obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {k: v[None] for k, v in actor_obs.items()}

    def _execute(self, actions: np.ndarray, *, takeover: bool = False) -> Any:  # noqa: ARG002
        """Execute ``actions: (n, 7)`` (``takeover``: the human's chunk) and return its result."""
        return execute_chunk(self.env, actions)

    def _execute_step(self, actions: np.ndarray, takeover: bool) -> Any:
        return self._execute(actions, takeover=takeover)

    def _chunk_reward(self, reward: float, terminated: bool) -> float:
        """The learner's reward for one executed chunk (``reward`` convention of the config)."""
        if self.cfg.reward == "minus_one":
            return 0.0 if terminated else -1.0
        return float(reward)

    def _has_rl_rows(self) -> bool:
        """Whether the RL buffer has (or will have, asynchronously) a row to update on."""
        return len(self.rl_buffer) > 0

    def eval_agent(self, mode: str) -> SteeredAgent:
        """The current noise actor steering the frozen policy: its mean ``b * tanh(mu(s))``
        (``mode``) or a seeded sample ``z ~ psi(.|s)`` (``sample``); see
        :mod:`unisteer.adapt.evaluation`."""
        from unisteer.adapt.evaluation import actor_agent

        return actor_agent(self.steered, self.agent, mode, self._actor_batch)
