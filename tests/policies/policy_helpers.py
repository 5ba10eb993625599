"""Helpers for the policy tests (a uniquely named module, so imports never hit another conftest)."""

from __future__ import annotations

import torch

from unisteer.policies import FlowMatchingPolicyConfig
from unisteer.policies.synthetic import SyntheticChunks

STATE_DIM = 6


def tiny_config(**overrides) -> FlowMatchingPolicyConfig:
    base = dict(
        state_dim=STATE_DIM,
        cond_dim=32,
        encoder_hidden=(32,),
        velocity_hidden=(64, 64),
        time_embed_dim=16,
        image_latent_dim=16,
        cnn_features=(8, 8, 8, 8),
        image_size=48,
        batch_size=64,
        lr=3e-3,
        warmup_steps=10,
    )
    return FlowMatchingPolicyConfig(**{**base, **overrides})


def obs_of(data: SyntheticChunks, n: int = 8) -> dict[str, torch.Tensor]:
    return {"state": torch.as_tensor(data.states[:n])}
