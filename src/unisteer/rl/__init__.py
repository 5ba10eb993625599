"""Noise-space RL (DSRL-style SAC over the decoder's initial noise) and the replay buffers.

Public API::

    from unisteer.rl import SACAgent, SACConfig, get_preset, StateEncoder, ReplayBuffer, DemoBuffer
    cfg = get_preset("cpu")                          # or "paper"; get_preset("cpu", noise_bound=2.0)
    agent = SACAgent(cfg, StateEncoder({"state": 64}), noise_shape=(16, 7), seed=0)
    z = agent.act(obs, deterministic=False)          # (B, H, A), |z| < cfg.noise_bound
    metrics = agent.update(buffer.sample(cfg.batch_size))  # one SAC update, float metrics

The pieces (``NoiseActor``, ``EnsembleCritic``, ``update_critic`` / ``update_actor`` /
``update_temperature`` / ``soft_update`` / ``td_target``) are importable on their own.
"""

from unisteer.rl.actor import ActorOutput, NoiseActor
from unisteer.rl.agent import SACAgent
from unisteer.rl.buffer import DemoBuffer, ReplayBuffer, sample_mixed
from unisteer.rl.config import SACConfig
from unisteer.rl.critic import EnsembleCritic, reduce_ensemble
from unisteer.rl.encoders import ImageStateEncoder, StateEncoder
from unisteer.rl.journal import JournalError
from unisteer.rl.presets import available_presets, get_preset
from unisteer.rl.sac import soft_update, td_target, update_actor, update_critic, update_temperature

__all__ = [
    "ActorOutput", "DemoBuffer", "EnsembleCritic", "ImageStateEncoder", "JournalError", "NoiseActor",
    "ReplayBuffer", "SACAgent", "SACConfig", "StateEncoder", "available_presets", "get_preset",
    "reduce_ensemble", "sample_mixed", "soft_update", "td_target", "update_actor", "update_critic",
    "update_temperature",
]
