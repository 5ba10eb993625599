"""train_policy: the loss really falls, gradient steps run, logs are written, seeds reproduce."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from unisteer.policies import FlowMatchingPolicy, train_policy


def test_training_loss_falls_and_weights_move(config, data, tmp_path):
    policy = FlowMatchingPolicy(config, seed=0)
    before = [p.detach().clone() for p in policy.parameters()]
    result = train_policy(
        policy, data.states, data.actions, steps=1500, seed=0, log_dir=tmp_path, progress=False
    )
    assert result.num_grad_steps == 1500 == len(result.losses)
    assert all(np.isfinite(result.losses))
    assert result.final_loss < 0.6 * result.initial_loss, (result.initial_loss, result.final_loss)
    assert all(not torch.equal(b, p) for b, p in zip(before, policy.parameters(), strict=True))
    assert not policy.training
    lines = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert lines[0]["step"] == 0 and lines[-1]["step"] == 1499
    assert {"pretrain/loss", "pretrain/grad_norm", "pretrain/lr"} <= set(lines[0])
    assert lines[-1]["pretrain/loss"] == pytest.approx(result.losses[-1])


def test_trained_policy_beats_untrained_on_held_out_loss(config, data):
    from unisteer.policies.synthetic import make_synthetic_chunks

    held = make_synthetic_chunks(256, state_dim=config.state_dim, seed=1)
    obs = {"state": torch.as_tensor(held.states)}
    acts = torch.as_tensor(held.actions)
    policy = FlowMatchingPolicy(config, seed=0)
    policy.fit_normalizers(torch.as_tensor(data.states), torch.as_tensor(data.actions))
    noise = torch.randn(256, config.horizon, config.action_dim, generator=torch.Generator().manual_seed(0))
    t = torch.rand(256, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        untrained = float(policy.loss(obs, acts, noise=noise, t=t))
    train_policy(policy, data.states, data.actions, steps=1500, seed=0, progress=False)
    with torch.no_grad():
        trained = float(policy.loss(obs, acts, noise=noise, t=t))
    assert trained < 0.6 * untrained, (untrained, trained)


def test_training_is_deterministic_under_a_seed(config, data):
    runs = []
    for _ in range(2):
        policy = FlowMatchingPolicy(config, seed=3)
        runs.append(train_policy(policy, data.states, data.actions, steps=15, seed=7, progress=False).losses)
    assert runs[0] == runs[1]
    other = train_policy(
        FlowMatchingPolicy(config, seed=3), data.states, data.actions, steps=15, seed=8, progress=False
    )
    assert other.losses != runs[0]


def test_training_restores_the_global_rng(config, data):
    torch.manual_seed(123)
    expected = torch.rand(3)
    torch.manual_seed(123)
    train_policy(FlowMatchingPolicy(config), data.states, data.actions, steps=2, progress=False)
    assert torch.equal(torch.rand(3), expected)


def test_tensorboard_events_are_written(config, data, tmp_path):
    train_policy(
        FlowMatchingPolicy(config),
        data.states,
        data.actions,
        steps=3,
        log_dir=tmp_path,
        tensorboard=True,
        progress=False,
    )
    assert list(tmp_path.glob("events.out.tfevents.*"))


def test_train_accepts_torch_and_numpy_alike(config, data):
    a = train_policy(FlowMatchingPolicy(config, seed=0), data.states, data.actions, steps=5, progress=False)
    b = train_policy(
        FlowMatchingPolicy(config, seed=0),
        torch.as_tensor(data.states),
        torch.as_tensor(data.actions),
        steps=5,
        progress=False,
    )
    assert a.losses == b.losses
