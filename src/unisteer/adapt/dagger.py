"""The DAgger baseline: the paper's action-space human-in-the-loop method.

Each round the (simulated) human gives ``episodes_per_round`` pure trajectories (8 in the paper).
Every executed step is recorded; the aggregated dataset (optionally with the pretraining
demonstrations, DAgger's D_0) is turned into (state, 16-step chunk) pairs and a *copy* of the flow
policy is fine-tuned on it with the flow-matching loss, normalisers kept. The frozen base policy
is never touched. The human data is appended to ``dagger_data.npz`` episode by episode, so a
killed run keeps every completed trajectory. Evaluation samples the fine-tuned copy with
``z ~ N(0, I)``.
"""

from __future__ import annotations

import copy

import numpy as np
from tqdm.auto import tqdm

from unisteer.adapt.action_space import ActionSpaceRun
from unisteer.adapt.run import RoundStats
from unisteer.adapt.steered import SteeredAgent, SteeredPolicy


class DAgger(ActionSpaceRun):
    """``method="dagger"``; see :class:`~unisteer.adapt.run.RunBase` for the arguments and
    :class:`~unisteer.adapt.action_space.ActionSpaceRun` for the learner and its data."""

    # ------------------------------------------------------------------ rounds
    def _episode(self, rs: RoundStats, bar: tqdm) -> None:
        obs = self.start_episode()
        self.human.begin_episode(self.env, pure=True)
        states: list[dict[str, np.ndarray]] = []  # execute_recorded records
        actions: list[np.ndarray] = []
        chunks = 0
        while True:
            decision = self.human.intervene(self.env, obs, np.zeros(self.steered.noise_shape))
            res, s, a = self.execute_recorded(decision.chunk)
            states.append(s)
            actions.append(a)
            chunks += 1
            self.state.env_steps += res.steps
            self.state.chunks += 1
            rs.env_steps += res.steps
            rs.human_steps += res.steps
            bar.update(res.steps)
            obs = res.obs
            if res.terminated or res.truncated:
                break
        self.state.episodes += 1
        rs.interventions += 1
        rs.end_episode(success=res.terminated, human_chunks=chunks, policy_chunks=0, pure=True)
        self.add_segment(states, actions)

    def _play_round(self, rs: RoundStats, bar: tqdm) -> None:
        for _ in range(self.cfg.episodes_per_round):
            if self.state.env_steps >= self.cfg.total_env_steps:
                break
            self._episode(rs, bar)
        self.fine_tune("dagger")

    def eval_agent(self, mode: str) -> SteeredAgent:
        """A frozen snapshot of the fine-tuned copy, decoded from ``z = 0`` (``mode``) or a seeded
        ``z ~ N(0, I)`` (``sample``); see :mod:`unisteer.adapt.evaluation`."""
        from unisteer.adapt.evaluation import flow_agent

        snapshot = SteeredPolicy(copy.deepcopy(self.learner), execute_steps=self.steered.execute_steps)
        return flow_agent(snapshot, mode)
