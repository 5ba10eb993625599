"""The learner unisteer runs on a 2-core CPU: the paper's rates with 2 x 256 networks, and the
settings the settings benchmark chose (docs/rl.md, "Which settings, and why"): the hard TD backup
(dsrl_pi0, HIL-SERL, RLPD) and 20 SAC updates per chunk (dsrl_pi0 in sim, ajwagen/dsrl, RLPD), the
actor stepping once per chunk (REDQ's and RLPD's schedule; docs/rl.md "UniSteer's update
schedule": an actor step per critic step overrode the SFT steps on corrections)."""

from unisteer.rl.config import SACConfig


def config() -> SACConfig:
    return SACConfig(
        actor_hidden_dims=(256, 256), critic_hidden_dims=(256, 256), backup_entropy=False, utd_ratio=20,
        actor_update_every=20,
    )
