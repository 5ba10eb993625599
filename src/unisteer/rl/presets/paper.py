"""The paper's learner (appendix hyperparameter table): 3 x 1024 actor and critics. GPU-sized."""

from unisteer.rl.config import SACConfig


def config() -> SACConfig:
    return SACConfig(actor_hidden_dims=(1024, 1024, 1024), critic_hidden_dims=(1024, 1024, 1024))
