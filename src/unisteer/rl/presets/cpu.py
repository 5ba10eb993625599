"""Same algorithm and rates as ``paper``, with 2 x 256 networks that train on a 2-core CPU."""

from unisteer.rl.config import SACConfig


def config() -> SACConfig:
    return SACConfig(actor_hidden_dims=(256, 256), critic_hidden_dims=(256, 256))
