"""Shared fixtures: a tiny policy config and synthetic chunk data; one torch thread (shared CPUs)."""

from __future__ import annotations

import pytest
import torch
from policy_helpers import STATE_DIM, tiny_config

from unisteer.policies import FlowMatchingPolicy, FlowMatchingPolicyConfig
from unisteer.policies.synthetic import SyntheticChunks, make_synthetic_chunks

torch.set_num_threads(1)


@pytest.fixture
def config() -> FlowMatchingPolicyConfig:
    return tiny_config()


@pytest.fixture(scope="session")
def data() -> SyntheticChunks:
    return make_synthetic_chunks(512, state_dim=STATE_DIM, seed=0)


@pytest.fixture
def fitted_policy(config, data) -> FlowMatchingPolicy:
    """Untrained weights, normalisers fitted on ``data``."""
    policy = FlowMatchingPolicy(config, seed=0)
    policy.fit_normalizers(torch.as_tensor(data.states), torch.as_tensor(data.actions))
    return policy.eval()
