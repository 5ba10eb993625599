"""The paper's learner (appendix hyperparameter table): 3 x 1024 actor and critics, GPU-sized, with
the same algorithmic settings as ``cpu`` (hard backup, 20 updates per chunk, the actor once per
chunk; docs/rl.md). On a GPU dsrl_pi0 runs 30 updates per chunk on the robot; set ``utd_ratio=30``
(and ``actor_update_every=30``) for that."""

from unisteer.rl.config import SACConfig


def config() -> SACConfig:
    return SACConfig(
        actor_hidden_dims=(1024, 1024, 1024),
        critic_hidden_dims=(1024, 1024, 1024),
        backup_entropy=False,
        utd_ratio=20,
        actor_update_every=20,
    )
