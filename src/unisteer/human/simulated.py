"""The simulated human: the task's scripted expert plus a takeover rule.

Takeover rule (evaluated at every chunk boundary while the policy is in control):

* **deviation** — the policy's proposed chunk strays from what the expert would do from this
  state: the mean distance between their position targets over the chunk exceeds
  ``deviation_threshold`` (m), or their gripper commands disagree by more than
  ``gripper_threshold`` on average;
* **stall** — the end effector moved less than ``stall_distance`` (m) over the last
  ``stall_chunks`` chunks without the task being solved.

The human reacts ``reaction_chunks`` chunks after the rule first fires (the policy keeps acting
meanwhile), then provides the expert's chunk (with the expert's own action noise, delay and speed
knobs) for at least ``min_chunks`` chunks and hands back once the proposal agrees with the expert
again (deviation below ``handback_threshold``) or after ``max_chunks``; after handing back it lets
the policy act for ``cooldown_chunks`` chunks before it may take over again. A per-round budget
caps the corrected chunks. Everything random is seeded.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from unisteer.human.base import Decision


@dataclass(frozen=True)
class SimulatedHumanConfig:
    """Knobs of the simulated human (distances in metres, durations in chunks)."""

    deviation_threshold: float = 0.03
    gripper_threshold: float = 0.5
    handback_threshold: float = 0.015
    stall_chunks: int = 3
    stall_distance: float = 0.01
    reaction_chunks: int = 0
    min_chunks: int = 1
    max_chunks: int = 3
    cooldown_chunks: int = 1
    budget_chunks_per_round: int = 60
    action_noise: float = 0.0  # expert position noise std (m)
    reaction_delay: int = 0  # expert delay (control steps) inside a chunk
    speed: float = 1.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("deviation_threshold", "handback_threshold", "stall_distance"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0")
        for name in ("stall_chunks", "min_chunks", "max_chunks"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1")
        if self.reaction_chunks < 0 or self.budget_chunks_per_round < 0 or self.cooldown_chunks < 0:
            raise ValueError("reaction_chunks, budget_chunks_per_round and cooldown_chunks must be >= 0")
        if self.min_chunks > self.max_chunks:
            raise ValueError("min_chunks must be <= max_chunks")


def chunk_deviation(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """``(mean position distance (m), mean gripper difference)`` between two ``(H, 7)`` chunks."""
    pos = float(np.linalg.norm(a[:, :3] - b[:, :3], axis=1).mean())
    grip = float(np.abs(a[:, 6] - b[:, 6]).mean())
    return pos, grip


class SimulatedHuman:
    """Expert-backed :class:`~unisteer.human.base.InterventionSource` (rule in the module docstring)."""

    def __init__(self, task: str, config: SimulatedHumanConfig | None = None, *, horizon: int = 16) -> None:
        from unisteer.envs.experts import make_expert

        self.config = config or SimulatedHumanConfig()
        c = self.config
        self.horizon = horizon
        self.expert = make_expert(
            task, action_noise=c.action_noise, reaction_delay=c.reaction_delay, speed=c.speed, seed=c.seed
        )
        self.budget_left = c.budget_chunks_per_round
        self._reset_episode(pure=False)

    def _reset_episode(self, *, pure: bool) -> None:
        self.pure = pure
        self.in_control = False
        self.control_chunks = 0
        self.pending = -1  # chunks until a triggered takeover happens (-1: none pending)
        self.cooldown = 0  # chunks the policy is left alone after a hand-back
        self.pending_reason = ""
        self.ee_history: list[np.ndarray] = []

    def begin_round(self, round_index: int) -> None:  # noqa: ARG002
        self.budget_left = self.config.budget_chunks_per_round

    def begin_episode(self, env: Any, *, pure: bool = False) -> None:
        self.expert.reset(env)
        self._reset_episode(pure=pure)

    def _trigger(self, env: Any, proposed: np.ndarray, plan: np.ndarray) -> str:
        c = self.config
        pos, grip = chunk_deviation(proposed, plan)
        if pos > c.deviation_threshold or grip > c.gripper_threshold:
            return "deviation"
        h = self.ee_history
        if len(h) > c.stall_chunks and np.linalg.norm(h[-1] - h[-1 - c.stall_chunks]) < c.stall_distance:
            return "stall"
        return ""

    def intervene(self, env: Any, obs: dict[str, np.ndarray], proposed: np.ndarray) -> Decision:
        c = self.config
        u = env.unwrapped
        self.ee_history.append(np.asarray(u.ee_pos, dtype=np.float64).copy())
        if self.pure:
            return Decision(self.expert.plan_chunk(u, self.horizon), "pure")
        plan = self.expert.plan_chunk(u, self.horizon)
        if self.in_control:
            pos, grip = chunk_deviation(proposed, plan)
            agrees = pos < c.handback_threshold and grip <= c.gripper_threshold
            if (
                self.budget_left <= 0
                or self.control_chunks >= c.max_chunks
                or (self.control_chunks >= c.min_chunks and agrees)
            ):
                self.in_control = False
                self.ee_history.clear()
                self.cooldown = c.cooldown_chunks
                return Decision(None, "handback")
            return self._take(plan, "continue")
        if self.budget_left <= 0:
            return Decision(None, "budget")
        if self.cooldown > 0:
            self.cooldown -= 1
            return Decision(None, "cooldown")
        if self.pending < 0:
            reason = self._trigger(u, proposed, plan)
            if not reason:
                return Decision(None, "")
            self.pending, self.pending_reason = c.reaction_chunks, reason
        if self.pending > 0:
            self.pending -= 1
            return Decision(None, "reacting")
        self.pending = -1
        self.in_control = True
        self.control_chunks = 0
        return self._take(plan, self.pending_reason)

    def _take(self, plan: np.ndarray, reason: str) -> Decision:
        self.control_chunks += 1
        self.budget_left -= 1
        return Decision(plan, reason)

    def state_dict(self) -> dict[str, Any]:
        return {
            "config": asdict(self.config),
            "budget_left": self.budget_left,
            "expert_rng": self.expert._rng.bit_generator.state,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.budget_left = int(state["budget_left"])
        self.expert._rng.bit_generator.state = state["expert_rng"]
