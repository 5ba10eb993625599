"""HG-DAgger (Kelly et al., 2019): human-gated DAgger, the action-space counterpart of UniSteer.

The learner — a fine-tuned copy of the flow policy, sampled with ``z ~ N(0, I)`` as DAgger's is —
acts in its own rollouts; the simulated human watches every chunk with the *same* takeover rule
and config as for UniSteer (``cfg.human``) and takes over when it sees a failure. Each round
starts with ``pure_human_per_round`` pure human trajectories, as UniSteer's does, so both methods
get the same human effort budget. Only human-executed steps are labelled: every takeover segment
(consecutive human chunks) is persisted when it ends, and after each round the learner is
fine-tuned in action space on all segments aggregated with the pretraining demonstrations
(:class:`~unisteer.adapt.action_space.ActionSpaceRun`). The learner acts from a frozen snapshot
taken at the start of each round (it changes only between rounds).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from unisteer.adapt.action_space import ActionSpaceRun
from unisteer.adapt.run import RoundStats


class HGDAgger(ActionSpaceRun):
    """``method="hg_dagger"``; see :class:`~unisteer.adapt.run.RunBase` for the arguments."""

    def _build(self, *, resume: bool) -> None:
        super()._build(resume=resume)
        self.noise_gen = torch.Generator().manual_seed(self.cfg.seed)

    def _extra_state(self) -> dict[str, Any]:
        return {**super()._extra_state(), "noise_gen": self.noise_gen.get_state()}

    def _load_extra_state(self, ck: dict[str, Any]) -> None:
        super()._load_extra_state(ck)
        self.noise_gen.set_state(ck["noise_gen"])

    def _episode(self, rs: RoundStats, actor: Any, *, pure: bool, bar: tqdm) -> None:
        st = self.state
        obs = self.start_episode()
        self.human.begin_episode(self.env, pure=pure)
        states: list[dict[str, np.ndarray]] = []  # the takeover segment in progress (records)
        actions: list[np.ndarray] = []
        human_chunks = policy_chunks = 0
        while True:
            z = torch.randn((1, *actor.noise_shape), generator=self.noise_gen)
            proposed = actor.decode(z, actor.encode(obs))[0]
            decision = self.human.intervene(self.env, obs, proposed)
            if decision.chunk is not None:
                if not states:
                    rs.interventions += 1
                res, s, a = self.execute_recorded(decision.chunk)
                states.append(s)
                actions.append(a)
                human_chunks += 1
                rs.human_steps += res.steps
            else:
                self.add_segment(states, actions)  # a hand-back completes the takeover
                states, actions = [], []
                res = self.execute_chunk_policy(proposed)
                policy_chunks += 1
            st.env_steps += res.steps
            st.chunks += 1
            rs.env_steps += res.steps
            bar.update(res.steps)
            obs = res.obs
            if res.terminated or res.truncated:
                break
        self.add_segment(states, actions)
        st.episodes += 1
        rs.end_episode(
            success=res.terminated, human_chunks=human_chunks, policy_chunks=policy_chunks, pure=pure
        )

    def execute_chunk_policy(self, chunk: np.ndarray) -> Any:
        """Execute the learner's chunk ``(H, 7)`` (its first ``execute_steps`` actions)."""
        from unisteer.envs import execute_chunk

        return execute_chunk(self.env, chunk[: self.steered.execute_steps])

    def _play_round(self, rs: RoundStats, bar: tqdm) -> None:
        actor = self.learner_snapshot()
        for e in range(self.cfg.episodes_per_round):
            if self.state.env_steps >= self.cfg.total_env_steps:
                break
            self._episode(rs, actor, pure=e < self.cfg.pure_human_per_round, bar=bar)
        self.fine_tune("hg_dagger")
