"""Noise-space SAC learns to steer a frozen flow policy where steering is the only way to succeed.

The task is one chunk long: the frozen policy was fitted to bimodal chunks (a detour to the left
or to the right that the state does not determine), and the reward is 1 only for the right-hand
detour. With ``z ~ N(0, I)`` the base policy succeeds about half the time; its weights never
change, so any gain must come from the noise actor choosing the noise.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from unisteer.policies import FlowMatchingPolicy, presets, train_policy
from unisteer.policies.synthetic import make_synthetic_chunks, synthetic_chunk_mean
from unisteer.rl import ReplayBuffer, SACAgent, StateEncoder, get_preset

D = 8


def _reward(policy, states: np.ndarray, chunks: np.ndarray) -> np.ndarray:
    """1 where the chunk is nearer the right-hand (+1) detour than the left-hand one."""
    plus = synthetic_chunk_mean(states, np.ones(len(states)), 16, 7)
    minus = synthetic_chunk_mean(states, -np.ones(len(states)), 16, 7)
    scale = policy.action_normalizer.std.numpy()
    d_plus = (((chunks - plus) / scale) ** 2).sum((1, 2))
    d_minus = (((chunks - minus) / scale) ** 2).sum((1, 2))
    return (d_plus < d_minus).astype(np.float32)


@pytest.mark.slow
def test_dsrl_steers_the_frozen_policy_to_the_rewarded_mode():
    data = make_synthetic_chunks(4096, state_dim=D, seed=0)
    policy = FlowMatchingPolicy(presets.get("cpu", state_dim=D), seed=0)
    train_policy(policy, data.states, data.actions, steps=800, progress=False)
    policy.requires_grad_(False)
    before = {k: v.clone() for k, v in policy.state_dict().items()}
    dec = policy.decoder()

    def act(states, z):
        with torch.no_grad():
            cond = dec.encode({"state": torch.as_tensor(states)})
            return policy.unnormalize_actions(dec.decode(z, cond)).numpy()

    rng = np.random.default_rng(1)
    test_states = rng.uniform(-1, 1, (256, D)).astype(np.float32)
    base = _reward(
        policy,
        test_states,
        act(test_states, torch.randn(256, 16, 7, generator=torch.Generator().manual_seed(0))),
    )
    assert 0.25 < base.mean() < 0.75, base.mean()  # the noise decides the mode

    agent = SACAgent(get_preset("cpu", noise_bound=2.0, batch_size=128), StateEncoder({"state": D}), seed=0)
    buf = ReplayBuffer(5000, {"state": ((D,), np.float32)}, seed=0)
    for step in range(600):
        s = rng.uniform(-1, 1, (1, D)).astype(np.float32)
        obs = {"state": s}
        z = agent.act(obs)
        r = _reward(policy, s, act(s, z))[0]
        buf.add({"state": s[0]}, z[0], float(r), {"state": s[0]}, terminated=True, truncated=False)
        if step >= 100:
            agent.update(buf.sample(128))
    z = agent.act({"state": test_states}, deterministic=True)
    adapted = _reward(policy, test_states, act(test_states, z))
    assert adapted.mean() >= base.mean() + 0.3, (base.mean(), adapted.mean())
    after = policy.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)  # only the noise changed
