"""The generalist: one flow policy for tasks of different state widths, conditioned on a task token."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from unisteer.flow import invert
from unisteer.policies import FlowMatchingPolicy, presets, train_policy

NAMES = ("short", "long")
DIMS = (9, 12)


def _config(**kw):
    fields = dict(state_dim=max(DIMS), task_names=NAMES, task_state_dims=DIMS)
    return presets.get(
        "cpu", velocity_hidden=(64, 64), cond_dim=32, encoder_hidden=(32,), time_embed_dim=16,
        task_embed_dim=8, **{**fields, **kw},
    )


def _data(n=768, seed=0):
    """Two tasks: task 0 has 9 state entries, task 1 has 12; padded states (zeros past D_k). The
    chunk depends on the task: the same first 9 entries map to different actions per task."""
    rng = np.random.default_rng(seed)
    ids = rng.integers(0, 2, n)
    states = np.zeros((n, max(DIMS)), np.float32)
    for k, d in enumerate(DIMS):
        rows = ids == k
        states[rows, :d] = rng.normal(size=(rows.sum(), d))
    base = np.tanh(states[:, :7]) * 0.3 + np.where(ids[:, None] == 1, 0.8, -0.8)
    chunks = np.repeat(base[:, None, :], 16, axis=1) + rng.normal(0, 0.02, (n, 16, 7))
    return states, chunks.astype(np.float32), ids


@pytest.fixture(scope="module")
def trained():
    torch.set_num_threads(1)
    states, chunks, ids = _data()
    policy = FlowMatchingPolicy(_config(), seed=0)
    result = train_policy(policy, states, chunks, task_ids=ids, steps=400, progress=False)
    return policy, result, (states, chunks, ids)


def test_training_fits_masked_statistics_and_the_loss_falls(trained):
    policy, result, (states, _, ids) = trained
    assert result.num_grad_steps == 400
    assert result.final_loss < 0.5 * result.initial_loss, (result.initial_loss, result.final_loss)
    # entries 9..11 exist only for task 1: their statistics ignore task 0's zero padding
    mean = policy.state_normalizer.mean.numpy()
    np.testing.assert_allclose(mean[9:], states[ids == 1, 9:].mean(0), atol=1e-5)


def test_the_task_token_changes_the_decoded_chunk(trained):
    policy, _, (states, _, _) = trained
    z = torch.zeros(4, 16, 7)
    s = torch.as_tensor(states[:4])
    a0 = policy.sample({"state": s, "task_id": torch.zeros(4, dtype=torch.long)}, noise=z)
    a1 = policy.sample({"state": s, "task_id": torch.ones(4, dtype=torch.long)}, noise=z)
    assert (a1 - a0).mean() > 1.0  # the tasks' chunks sit 1.6 apart; the token selects them


def test_bound_copy_decodes_identically_saves_and_refuses_other_tasks(trained, tmp_path):
    policy, _, (states, _, ids) = trained
    bound = policy.bind("short")
    assert bound.config.state_dim == 9 and bound.config.task == "short"
    s = torch.as_tensor(states[ids == 0][:5])
    z = torch.randn(5, 16, 7, generator=torch.Generator().manual_seed(0))
    full = policy.sample({"state": s, "task_id": torch.zeros(5, dtype=torch.long)}, noise=z)
    own = bound.sample({"state": s[:, :9]}, noise=z)
    torch.testing.assert_close(own, full)
    bound.save(tmp_path / "b")
    again = FlowMatchingPolicy.load(tmp_path / "b")
    assert torch.equal(again.sample({"state": s[:, :9]}, noise=z), own)
    with pytest.raises(ValueError, match="bound to 'short'"):
        bound.encode({"state": s[:, :9], "task_id": torch.ones(5, dtype=torch.long)})
    with pytest.raises(ValueError, match="unbound generalist"):
        bound.bind("long")
    with pytest.raises(ValueError, match="shape"):
        bound.encode({"state": s})  # 12 entries: the padded width, not the task's


def test_invert_round_trips_on_the_bound_generalist(trained):
    policy, _, (states, chunks, ids) = trained
    bound = policy.bind("long").double()
    dec = bound.decoder()
    rows = ids == 1
    cond = dec.encode({"state": torch.as_tensor(states[rows][:8], dtype=torch.float64)})
    target = bound.normalize_actions(torch.as_tensor(chunks[rows][:8], dtype=torch.float64))
    res = invert(dec, target, cond)
    assert bool(res.converged.all())
    assert float(res.recon_mse.max()) < 1e-8
    # in-distribution chunks invert to noise of about unit scale
    assert float(res.noise_rms.median()) < 2.0


def test_unbound_generalist_needs_task_ids():
    states, chunks, _ = _data(32)
    policy = FlowMatchingPolicy(_config(), seed=0)
    with pytest.raises(ValueError, match="task_ids"):
        train_policy(policy, states, chunks, steps=1, progress=False)
    with pytest.raises(ValueError, match=r"\[0, 2\)"):
        train_policy(policy, states, chunks, task_ids=np.full(32, 2), steps=1, progress=False)


@pytest.mark.parametrize(
    "bad, match",
    [
        (dict(task_state_dims=(9,)), "one positive width"),
        (dict(task="other"), "not one of"),
        (dict(task="short"), "state_dim must be 9"),
        (dict(task_names=("a", "a")), "unique"),
    ],
)
def test_generalist_config_is_validated(bad, match):
    with pytest.raises(ValueError, match=match):
        _config(**bad)
