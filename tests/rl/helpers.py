"""Helpers shared by the RL tests (a tiny config, random rows, agent factory)."""

from __future__ import annotations

import numpy as np

from unisteer.rl import ReplayBuffer, SACAgent, SACConfig, StateEncoder

OBS_DIM = 8
NOISE_SHAPE = (4, 3)


def tiny_config(**overrides: object) -> SACConfig:
    """A small, fast config (same algorithm as the presets)."""
    base = dict(actor_hidden_dims=(32, 32), critic_hidden_dims=(32, 32), batch_size=32, replay_capacity=500)
    base.update(overrides)
    return SACConfig(**base)


def fill_random(buf: ReplayBuffer, n: int, seed: int = 0, *, bound: float = 1.5) -> None:
    rng = np.random.default_rng(seed)
    h, a = buf.noise_shape
    rows = {
        "obs/state": rng.standard_normal((n, OBS_DIM)),
        "next_obs/state": rng.standard_normal((n, OBS_DIM)),
        "z": rng.uniform(-bound, bound, (n, h, a)),
        "reward": rng.standard_normal(n),
        "terminated": rng.random(n) < 0.2,
        "truncated": rng.random(n) < 0.2,
    }
    for k, (shape, dtype) in buf.extra_spec.items():
        rows[k] = rng.standard_normal((n, *shape)).astype(dtype)
    buf.add_rows(rows)


def make_agent(cfg: SACConfig | None = None, seed: int = 0) -> SACAgent:
    return SACAgent(cfg or tiny_config(), StateEncoder({"state": OBS_DIM}), NOISE_SHAPE, seed=seed)
