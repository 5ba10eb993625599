"""What the action-space baselines (DAgger, HG-DAgger) share: a fine-tuned copy of the flow policy.

The frozen base policy is never touched: a *copy* of it (the learner) is fine-tuned with the
flow-matching loss, normalisers kept, on the human-labelled data aggregated with the pretraining
demonstrations (DAgger's D_0, ``dagger_keep_demos``). Human data is kept as *segments* — maximal
runs of consecutive human-executed control steps, ``states: (T, D) float32`` (privileged state
vector before each step) and ``actions: (T, 7) float32`` (environment units) — turned into
(state, ``H``-step chunk) pairs by :func:`unisteer.envs.demos.chunk_dataset` (past a segment's end
its last action repeats). Segments are appended to ``dagger_data.npz`` as each one completes, so a
killed run keeps every completed trajectory or takeover.
"""

from __future__ import annotations

import copy
import os
from typing import Any

import numpy as np

from unisteer.adapt.run import RunBase
from unisteer.adapt.steered import SteeredAgent, SteeredPolicy
from unisteer.envs import execute_chunk
from unisteer.policies import FlowMatchingPolicy, train_policy


class ActionSpaceRun(RunBase):
    """Base of the action-space methods; subclasses implement ``_play_round`` with
    :meth:`execute_recorded`, :meth:`add_segment` and :meth:`fine_tune`."""

    data_file = "dagger_data.npz"

    def _build(self, *, resume: bool) -> None:
        self.learner: FlowMatchingPolicy = copy.deepcopy(self.steered.policy).requires_grad_(True)
        self.data_path = self.run_dir / self.data_file
        self.episodes: list[dict[str, np.ndarray]] = []  # the human-labelled segments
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
        tmp = self.data_path.with_name(self.data_path.stem + ".tmp.npz")
        np.savez(tmp, **arrays)
        os.replace(tmp, self.data_path)

    def _extra_state(self) -> dict[str, Any]:
        return {"learner": {k: v.clone() for k, v in self.learner.state_dict().items()}}

    def _load_extra_state(self, ck: dict[str, Any]) -> None:
        self.learner.load_state_dict(ck["learner"])

    # ------------------------------------------------------------------ shared pieces
    def execute_recorded(self, chunk: np.ndarray) -> tuple[Any, np.ndarray, np.ndarray]:
        """Execute the first ``execute_steps`` actions of a human chunk ``(H, 7)``.

        Returns the :class:`~unisteer.envs.ChunkResult`, the states before each executed step
        ``(T, D) float32`` and the executed actions ``(T, 7) float32`` (``T = result.steps``).
        """
        states = [self.env.unwrapped.state_vector().astype(np.float32)]
        res = execute_chunk(
            self.env,
            chunk[: self.steered.execute_steps],
            on_step=lambda env: states.append(env.state_vector().astype(np.float32)),
        )
        states.pop()  # the state after the last executed action starts the next chunk
        return res, np.stack(states), chunk[: res.steps].astype(np.float32)

    def add_segment(self, states: list[np.ndarray], actions: list[np.ndarray]) -> None:
        """Persist one completed human segment (lists of per-chunk ``(T_i, D)`` / ``(T_i, 7)``)."""
        if not states:
            return
        self.episodes.append({"states": np.concatenate(states), "actions": np.concatenate(actions)})
        self._save_data()

    def fine_tune(self, prefix: str) -> None:
        """Fine-tune the learner on the aggregated data; logs ``<prefix>/loss`` (last step),
        ``loss_start`` / ``loss_end`` (mean of the first / last tenth of the steps), ``pairs`` and
        ``grad_steps``."""
        from unisteer.envs.demos import Episode, chunk_dataset

        cfg = self.cfg
        s, a = self.demo_states, self.demo_chunks
        if self.episodes:
            eps = [
                Episode(
                    states=e["states"], actions=e["actions"], rewards=np.zeros(len(e["actions"]), np.float32)
                )
                for e in self.episodes
            ]
            hs, ha = chunk_dataset(eps, horizon=self.steered.horizon)
            s, a = np.concatenate([s, hs]), np.concatenate([a, ha])
        if len(s) == 0:
            return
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
        k = max(1, len(result.losses) // 10)
        self.accumulate(
            {
                f"{prefix}/loss": result.final_loss,
                f"{prefix}/loss_start": float(np.mean(result.losses[:k])),
                f"{prefix}/loss_end": float(np.mean(result.losses[-k:])),
                f"{prefix}/pairs": float(len(s)),
                f"{prefix}/grad_steps": float(result.num_grad_steps),
            }
        )

    def learner_snapshot(self) -> SteeredPolicy:
        """A frozen copy of the current learner, driven through its noise."""
        return SteeredPolicy(copy.deepcopy(self.learner), execute_steps=self.steered.execute_steps)

    def eval_agent(self, mode: str) -> SteeredAgent:
        """A frozen snapshot of the fine-tuned copy, decoded from ``z = 0`` (``mode``) or a seeded
        ``z ~ N(0, I)`` (``sample``); see :mod:`unisteer.adapt.evaluation`."""
        from unisteer.adapt.evaluation import flow_agent

        return flow_agent(self.learner_snapshot(), mode)
