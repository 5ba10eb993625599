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
    # decode returns environment units: z = 0 decodes near the (de-normalised) mean action.
    assert np.isfinite(chunk).all()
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
