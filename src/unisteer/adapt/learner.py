"""The noise-space learner of a run: one factory used by the adaptation loop and by the loaders.

``build_noise_agent(cfg, steered)`` builds the :class:`~unisteer.rl.SACAgent` whose action is the
noise the actor chooses, in the steered policy's parametrisation (``(H, A)`` full, ``(1, A)``
tied), reading the policy-normalised state (``steered.actor_obs``) of the policy's own width.
"""

from __future__ import annotations

import numpy as np

from unisteer.adapt.config import AdaptConfig
from unisteer.adapt.steered import SteeredPolicy
from unisteer.rl import SACAgent, SACConfig, StateEncoder


def actor_obs_spec(steered: SteeredPolicy) -> dict[str, tuple[tuple[int, ...], type]]:
    """``{key: (shape, dtype)}`` of what the actor and critic read (the buffers' ``obs_spec``)."""
    return {"state": ((int(steered.policy.config.state_dim),), np.float32)}


def build_noise_agent(cfg: AdaptConfig, steered: SteeredPolicy, *, sac: SACConfig | None = None) -> SACAgent:
    """The run's noise actor + critic ensemble.

    Args:
        cfg: the run's configuration (seed; ``sac_config()`` when ``sac`` is not given).
        steered: the frozen policy; fixes the noise parametrisation and the observation width.
        sac: an explicit learner config (a checkpoint's), else ``cfg.sac_config()``.
    """
    sac = sac if sac is not None else cfg.sac_config()
    encoder = StateEncoder({"state": int(steered.policy.config.state_dim)})
    return SACAgent(sac, encoder, steered.actor_noise_shape, seed=cfg.seed)
