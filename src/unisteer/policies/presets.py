"""Named configurations of the built-in policy: ``cpu`` (minutes on 2 cores), ``generalist``
(the multi-task base, tens of minutes on 2 cores) and ``default``.

from unisteer.policies import presets
config = presets.get("cpu", state_dim=12)
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from unisteer.policies.configuration_flow_matching import FlowMatchingPolicyConfig


def cpu(**overrides: Any) -> FlowMatchingPolicyConfig:
    """Small nets (3 x 256 velocity MLP) that fit synthetic chunk data in about a minute on 2 cores."""
    base: dict[str, Any] = dict(
        cond_dim=128,
        encoder_hidden=(128,),
        velocity_hidden=(256, 256, 256),
        time_embed_dim=32,
        image_latent_dim=32,
        cnn_features=(16, 16, 16, 16),
        batch_size=128,
        train_steps=3000,
        lr=3e-3,
        warmup_steps=100,
    )
    return FlowMatchingPolicyConfig(**{**base, **overrides})


def generalist(**overrides: Any) -> FlowMatchingPolicyConfig:
    """The generalist base (several tasks, a task token) sized for 2 CPU cores: a 2 x 256
    observation prefix, a 3 x 512 velocity MLP (the action expert), batch 256. Pass
    ``task_names`` / ``task_state_dims`` / ``state_dim``; trained on the simulated corpus."""
    base: dict[str, Any] = dict(
        cond_dim=256,
        encoder_hidden=(256, 256),
        velocity_hidden=(512, 512, 512),
        time_embed_dim=64,
        task_embed_dim=16,
        image_latent_dim=32,
        cnn_features=(16, 16, 16, 16),
        batch_size=256,
        train_steps=30_000,
        lr=1e-3,
        warmup_steps=500,
    )
    return FlowMatchingPolicyConfig(**{**base, **overrides})


def default(**overrides: Any) -> FlowMatchingPolicyConfig:
    """The bigger stand-in for pi0 (3 x 512 velocity MLP, 20k steps); GPU or patient CPU."""
    return FlowMatchingPolicyConfig(**overrides)


PRESETS: dict[str, Callable[..., FlowMatchingPolicyConfig]] = {
    "cpu": cpu,
    "default": default,
    "generalist": generalist,
}


def get(name: str, **overrides: Any) -> FlowMatchingPolicyConfig:
    """The preset ``name`` with some fields overridden; unknown names raise ``ValueError``."""
    if name not in PRESETS:
        raise ValueError(f"unknown policy preset {name!r}; choose one of {sorted(PRESETS)}")
    return PRESETS[name](**overrides)
