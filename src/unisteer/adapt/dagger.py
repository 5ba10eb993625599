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
import os
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from unisteer.adapt.run import RoundStats, RunBase
from unisteer.adapt.steered import SteeredAgent, SteeredPolicy
from unisteer.envs import execute_chunk
from unisteer.policies import FlowMatchingPolicy, train_policy


class DAgger(RunBase):
    """``method="dagger"``; see :class:`~unisteer.adapt.run.RunBase` for the arguments."""

    def _build(self, *, resume: bool) -> None:
        self.learner: FlowMatchingPolicy = copy.deepcopy(self.steered.policy).requires_grad_(True)
        self.data_path = self.run_dir / "dagger_data.npz"
        self.episodes: list[dict[str, np.ndarray]] = []
        if resume and self.data_path.exists():
            with np.load(self.data_path) as data:
                n = int(data["n"])
                self.episodes = [{"states": data[f"s{i}"], "actions": data[f"a{i}"]} for i in range(n)]
        self.demo_states, self.demo_chunks = self._pretraining_pairs()

    def _pretraining_pairs(self) -> tuple[np.ndarray, np.ndarray]:
        if not self.cfg.dagger_keep_demos:
            return np.zeros((0, self.learner.config.state_dim), np.float32), np.zeros(
                (0, *self.steered.noise_shape), np.float32
            )
        from unisteer.adapt.pretrain import ensure_demos
        from unisteer.envs.demos import chunk_dataset

        episodes = ensure_demos(self.cfg.pretrain_spec(), self.runs_dir, progress=False)
        return chunk_dataset(episodes, horizon=self.steered.horizon)

    def _persisted_rows(self) -> int:
        return len(self.episodes)

    def _save_data(self) -> None:
        arrays: dict[str, Any] = {"n": np.array(len(self.episodes))}
        for i, ep in enumerate(self.episodes):
            arrays[f"s{i}"], arrays[f"a{i}"] = ep["states"], ep["actions"]
        tmp = self.data_path.with_name("dagger_data.tmp.npz")
        np.savez(tmp, **arrays)
        os.replace(tmp, self.data_path)

    def _extra_state(self) -> dict[str, Any]:
        return {"learner": {k: v.clone() for k, v in self.learner.state_dict().items()}}

    def _load_extra_state(self, ck: dict[str, Any]) -> None:
        self.learner.load_state_dict(ck["learner"])

    # ------------------------------------------------------------------ rounds
    def _episode(self, rs: RoundStats, bar: tqdm) -> None:
        obs = self.start_episode()
        self.human.begin_episode(self.env, pure=True)
        u = self.env.unwrapped
        states: list[np.ndarray] = []
        actions: list[np.ndarray] = []
        chunks = 0
        while True:
            decision = self.human.intervene(self.env, obs, np.zeros(self.steered.noise_shape))
            states.append(u.state_vector().astype(np.float32))
            res = execute_chunk(
                self.env,
                decision.chunk[: self.steered.execute_steps],
                on_step=lambda env: states.append(env.state_vector().astype(np.float32)),
            )
            states.pop()  # the state after the last executed action starts the next chunk
            actions.extend(decision.chunk[: res.steps].astype(np.float32))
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
        rs.end_episode(success=res.terminated, human_chunks=chunks, policy_chunks=0)
        self.episodes.append({"states": np.stack(states), "actions": np.stack(actions)})
        self._save_data()

    def _play_round(self, rs: RoundStats, bar: tqdm) -> None:
        from unisteer.envs.demos import Episode, chunk_dataset

        for _ in range(self.cfg.episodes_per_round):
            if self.state.env_steps >= self.cfg.total_env_steps:
                break
            self._episode(rs, bar)
        eps = [
            Episode(states=e["states"], actions=e["actions"], rewards=np.zeros(len(e["actions"]), np.float32))
            for e in self.episodes
        ]
        s, a = chunk_dataset(eps, horizon=self.steered.horizon)
        s, a = np.concatenate([self.demo_states, s]), np.concatenate([self.demo_chunks, a])
        cfg = self.cfg
        result = train_policy(
            self.learner,
            s,
            a,
            steps=cfg.dagger_steps_per_round,
            lr=cfg.dagger_lr,
            batch_size=cfg.dagger_batch_size,
            seed=cfg.seed * 1000 + self.state.round,
            progress=False,
            fit_normalizers=False,
        )
        self.accumulate(
            {
                "dagger/loss": result.final_loss,
                "dagger/pairs": float(len(s)),
                "dagger/grad_steps": float(result.num_grad_steps),
            }
        )

    def eval_agent(self) -> SteeredAgent:
        """The fine-tuned copy, sampled with ``z ~ N(0, I)`` (a frozen snapshot of it)."""
        snapshot = SteeredPolicy(copy.deepcopy(self.learner), execute_steps=self.steered.execute_steps)
        return SteeredAgent(snapshot, seed=0)
