"""SteeredPolicy: unit conversions, unbatched observations (state and image mode), the prefix."""

import numpy as np
import pytest
import torch

from unisteer.adapt.steered import SteeredAgent, SteeredPolicy
from unisteer.policies import FlowMatchingPolicy, presets


def _policy(use_images: bool) -> FlowMatchingPolicy:
    p = FlowMatchingPolicy(presets.get("cpu", state_dim=7, use_images=use_images), seed=0)
    g = torch.Generator().manual_seed(0)
    p.fit_normalizers(torch.randn(64, 7, generator=g), torch.randn(64, 16, 7, generator=g) * 0.1 + 0.3)
    return p


@pytest.mark.parametrize("use_images", [False, True])
def test_unbatched_observation_encodes_and_decodes(use_images):
    st = SteeredPolicy(_policy(use_images), execute_steps=8)
    obs = {"state": np.zeros(7, np.float32)}
    if use_images:
        obs |= {"side": np.zeros((84, 84, 3), np.uint8), "wrist": np.full((84, 84, 3), 9, np.uint8)}
    cond = st.encode(obs)
    chunk = st.decode(torch.zeros(1, 16, 7), cond)
    assert cond.shape[0] == 1 and chunk.shape == (1, 16, 7)
    # decode returns environment units: the same chunk as the policy's own normalised decode,
    # mapped through the action statistics (per action dimension, fitted above).
    normalised = st.decoder.decode(torch.zeros(1, 16, 7), cond)
    np.testing.assert_allclose(chunk, st.policy.unnormalize_actions(normalised).double().numpy(), atol=1e-5)
    mean, std = st.policy.action_normalizer.mean.numpy(), st.policy.action_normalizer.std.numpy()
    np.testing.assert_allclose(chunk[0], normalised[0].numpy() * std + mean, atol=1e-5)  # per action dim
    assert not np.allclose(chunk, normalised.numpy(), atol=0.05)  # units differ: a real conversion
    # normalize_chunk inverts the policy's un-normalisation exactly.
    back = st.policy.unnormalize_actions(st.normalize_chunk(chunk)).numpy()
    np.testing.assert_allclose(back, chunk, atol=1e-5)
    agent = SteeredAgent(st, seed=0)
    assert agent.act_chunk(obs, None).shape == (8, 7)  # only the executed prefix


def test_policy_is_frozen_and_prefix_validated():
    st = SteeredPolicy(_policy(False))
    assert not any(p.requires_grad for p in st.policy.parameters())
    assert st.execute_steps == 16
    with pytest.raises(ValueError):
        SteeredPolicy(_policy(False), execute_steps=0)
    with pytest.raises(ValueError):
        SteeredPolicy(_policy(False), execute_steps=17)


@pytest.mark.parametrize("use_images", [False, True])
def test_the_encoder_runs_once_per_acted_chunk(use_images):
    """One encode per chunk (also in image mode, where the actor reads the encoder's prefix) and
    K velocity evaluations: the decoder and the actor share the one cond."""
    st = SteeredPolicy(_policy(use_images))
    encodes, velocities = [], []
    encode, velocity = st.decoder.encoder, st.decoder.velocity
    st.decoder.encoder = lambda obs: (encodes.append(1), encode(obs))[1]
    st.decoder.velocity = lambda x, t, c: (velocities.append(1), velocity(x, t, c))[1]
    seen = []
    agent = SteeredAgent(st, lambda view: (seen.append(view), torch.zeros(1, 16, 7))[1], seed=0)
    obs = {"state": np.zeros(7, np.float32)}
    if use_images:
        obs |= {"side": np.zeros((84, 84, 3), np.uint8), "wrist": np.full((84, 84, 3), 9, np.uint8)}
    for _ in range(3):
        agent.act_chunk(obs, None)
    assert len(encodes) == 3 and len(velocities) == 3 * st.policy.config.num_steps
    assert ("cond" in seen[0]) == use_images  # the prefix view got the chunk's cond, not a re-encode
