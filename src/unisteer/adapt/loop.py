"""The online adaptation loop: DSRL and UniSteer (the paper's Algorithm 1) on one task.

One RL step is one chunk. At each chunk boundary the loop encodes the state once, samples
``z ~ psi(.|s)`` (``N(0, I)`` during warm-up), decodes the chunk ``a = G(s, z)`` once and shows it to
the human (UniSteer only), who may take over with a correction ``a_h``:

* autonomous chunk: execute ``a``; store ``(s, z, r, s')`` in the RL buffer;
* corrected chunk: invert ``a_h -> hat z_h`` with the decoder of the same state, execute ``a_h``,
  store ``(s, hat z_h, r, s')`` in the RL buffer and, with ``a_h`` and the inversion error, in the
  demo buffer (journaled to disk as it grows, so a killed run loses no completed correction).

After every chunk (past warm-up) come ``max(utd_ratio, sft_updates_per_chunk)`` update steps in the
configured schedule order (SFT on a demo batch, SAC on an RL batch). Episodes are grouped in rounds;
each round ends with accounting, an optional evaluation with the 20-trial protocol, and a
checkpoint from which ``resume`` continues.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from unisteer.adapt.run import RoundStats, RunBase
from unisteer.adapt.steered import SteeredAgent
from unisteer.adapt.supervision import direct_update, sft_update
from unisteer.envs import execute_chunk
from unisteer.rl import DemoBuffer, ReplayBuffer, SACAgent, StateEncoder, get_preset

NO_INVERSION = -1.0
"""``inversion_error`` of a demo row under direct action supervision (no noise target exists)."""


class Adaptation(RunBase):
    """DSRL (``method="dsrl"``) or UniSteer (``method="unisteer"``); see :class:`RunBase` for the
    arguments. The run directory also holds ``demo_buffer.journal``, the append-only demo buffer."""

    def _build(self, *, resume: bool) -> None:
        cfg = self.cfg
        state_dim = int(self.env.unwrapped.state_dim)
        sac = get_preset(cfg.sac_preset, **cfg.sac_overrides())
        shape = self.steered.noise_shape
        self.agent = SACAgent(sac, StateEncoder({"state": state_dim}), shape, seed=cfg.seed)
        spec = {"state": ((state_dim,), np.float32)}
        self.rl_buffer = ReplayBuffer(sac.replay_capacity, spec, shape, seed=cfg.seed)
        journal = self.run_dir / "demo_buffer.journal"
        if resume and journal.exists():
            self.demo_buffer = DemoBuffer.from_journal(
                journal, sac.replay_capacity, seed=cfg.seed + 1, repair=True
            )
        else:
            self.demo_buffer = DemoBuffer(
                sac.replay_capacity, spec, shape, seed=cfg.seed + 1, journal=journal
            )
        self.sft_optimizer = torch.optim.Adam(self.agent.actor.parameters(), lr=cfg.sft_lr)
        self.noise_gen = torch.Generator().manual_seed(cfg.seed)

    def _persisted_rows(self) -> int:
        return len(self.demo_buffer)

    def _extra_state(self) -> dict[str, Any]:
        return {
            "agent": self.agent.state_dict(),
            "rl_buffer": self.rl_buffer.state_dict(),
            "demo_rng": self.demo_buffer.rng.bit_generator.state,
            "sft_optimizer": self.sft_optimizer.state_dict(),
            "noise_gen": self.noise_gen.get_state(),
        }

    def _load_extra_state(self, ck: dict[str, Any]) -> None:
        self.agent.load_state_dict(ck["agent"])
        self.rl_buffer.load_state_dict(ck["rl_buffer"])
        self.demo_buffer.rng.bit_generator.state = ck["demo_rng"]  # its rows come from the journal
        self.sft_optimizer.load_state_dict(ck["sft_optimizer"])
        self.noise_gen.set_state(ck["noise_gen"])
        # Corrections completed after the checkpoint are in the journal: keep them, and give them
        # to the RL buffer too, with their exact noise recomputed from the stored action a_h.
        lo, hi = self.state.demo_rows, len(self.demo_buffer)
        if hi > lo and self.cfg.supervision != "direct":
            rows = {k: self.demo_buffer.data[k][lo:hi].copy() for k in self.rl_buffer.spec}
            state = self.steered.policy.state_normalizer.unnormalize(torch.as_tensor(rows["obs/state"]))
            cond = self.steered.decoder.encode({"state": state})
            res = self.steered.invert(
                self.demo_buffer.data["action_h"][lo:hi],
                cond,
                method=self.cfg.supervision,
                iters=self.cfg.inversion_iters,
            )
            rows["z"] = res.noise.float().numpy()
            self.rl_buffer.add_rows(rows)

    # ------------------------------------------------------------------ learning
    def _sft_step(self) -> None:
        batch = self.demo_buffer.sample(self.cfg.sft_batch_size)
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

    def _update(self) -> None:
        cfg = self.cfg
        do_sft = cfg.uses_human and cfg.schedule != "rl_only" and len(self.demo_buffer) > 0
        do_rl = not (cfg.uses_human and cfg.schedule == "sft_only")
        for i in range(max(cfg.utd_ratio, cfg.sft_updates_per_chunk)):
            sft_now = do_sft and i < cfg.sft_updates_per_chunk
            if sft_now and cfg.schedule != "rl_then_sft":
                self._sft_step()
            if do_rl and i < cfg.utd_ratio:
                self.accumulate(self.agent.update(self.rl_buffer.sample(self.agent.cfg.batch_size)))
            if sft_now and cfg.schedule == "rl_then_sft":
                self._sft_step()

    # ------------------------------------------------------------------ acting
    def _actor_batch(self, actor_obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {k: v[None] for k, v in actor_obs.items()}

    def _invert(
        self, chunk: np.ndarray, cond: torch.Tensor, rs: RoundStats
    ) -> tuple[torch.Tensor, torch.Tensor, float]:
        """Noise for a correction ``chunk: (H, 7)``: ``(exact hat z_h, SFT target, its action MSE)``.

        The exact inverse goes to the RL buffer (it is the noise that decodes to the executed
        action); the SFT target is the exact inverse brought inside the actor's bound
        (``target_handling``). Diagnostics of both are recorded in ``rs``.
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
        )
        res, handled, handled_mse = out.inversion, out.handled, out.handled_mse
        rs.project_seconds.append(out.project_seconds)
        rs.inversion_seconds.append(res.seconds)
        rs.inversion_mse.append(float(res.recon_mse[0]))
        rs.handled_mse.append(float(handled_mse[0]))
        rs.beyond_bound.append(float(res.fraction_beyond(b)[0]))
        rs.noise_rms.append(float(res.noise_rms[0]))
        return res.noise[0].float(), handled[0].float(), float(handled_mse[0])

    def _episode(self, rs: RoundStats, *, pure: bool, bar: tqdm) -> None:
        cfg, st = self.cfg, self.state
        obs = self.start_episode()
        if self.human:
            self.human.begin_episode(self.env, pure=pure)
        warm = st.episodes < cfg.warmup_episodes
        human_chunks = policy_chunks = 0
        prev_human = False
        while True:
            actor_obs = self.steered.actor_obs(obs)
            cond = self.steered.encode(obs)
            if warm:
                z = torch.randn((1, *self.steered.noise_shape), generator=self.noise_gen)
            else:
                z = self.agent.act(self._actor_batch(actor_obs))
            proposed = self.steered.decode(z, cond)[0]
            decision = self.human.intervene(self.env, obs, proposed) if self.human else None
            corrected = decision is not None and decision.chunk is not None
            if corrected:
                chunk = decision.chunk
                if cfg.supervision == "direct":  # no noise target at all (Table 2's third row)
                    z_store, sft_target, err = None, torch.zeros(self.steered.noise_shape), NO_INVERSION
                else:
                    z_store, sft_target, err = self._invert(chunk, cond, rs)
                rs.interventions += int(not prev_human)
            else:
                chunk, z_store = proposed, z[0]
            res = execute_chunk(self.env, chunk[: self.steered.execute_steps])
            next_actor_obs = self.steered.actor_obs(res.obs)
            transition = dict(terminated=res.terminated, truncated=res.truncated)
            if z_store is not None:
                self.rl_buffer.add(actor_obs, z_store, res.reward, next_actor_obs, **transition)
            if corrected:
                self.demo_buffer.add(
                    actor_obs,
                    sft_target,
                    res.reward,
                    next_actor_obs,
                    **transition,
                    action_h=chunk.astype(np.float32),
                    inversion_error=err,
                )
                human_chunks += 1
                rs.human_steps += res.steps
            else:
                policy_chunks += 1
            prev_human = corrected
            st.env_steps += res.steps
            st.chunks += 1
            rs.env_steps += res.steps
            bar.update(res.steps)
            if not warm and len(self.rl_buffer) > 0:
                self._update()
            obs = res.obs
            if res.terminated or res.truncated:
                break
        st.episodes += 1
        rs.end_episode(success=res.terminated, human_chunks=human_chunks, policy_chunks=policy_chunks)

    # ------------------------------------------------------------------ rounds
    def _play_round(self, rs: RoundStats, bar: tqdm) -> None:
        for e in range(self.cfg.episodes_per_round):
            if self.state.env_steps >= self.cfg.total_env_steps:
                break
            self._episode(rs, pure=self.human is not None and e < self.cfg.pure_human_per_round, bar=bar)

    def eval_agent(self) -> SteeredAgent:
        """The current adapted policy as an evaluation agent (deterministic actor output)."""
        agent = self.agent

        def noise_fn(actor_obs: dict[str, np.ndarray]) -> torch.Tensor:
            return agent.act(self._actor_batch(actor_obs), deterministic=True)

        return SteeredAgent(self.steered, noise_fn)
