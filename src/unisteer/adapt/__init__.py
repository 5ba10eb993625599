"""Online adaptation of a frozen flow policy: pretraining the base policy, DSRL and UniSteer.

    from unisteer.adapt import AdaptConfig, Adaptation
    run = Adaptation(AdaptConfig(task="pick_spoon", method="unisteer"), Path("runs/adapt/x"))
    summary = run.run()
"""

from unisteer.adapt.agents import register as _register_agents
from unisteer.adapt.config import AdaptConfig
from unisteer.adapt.loop import Adaptation, policy_fingerprint
from unisteer.adapt.pretrain import PretrainSpec, pretrain
from unisteer.adapt.steered import SteeredAgent, SteeredPolicy

_register_agents()

__all__ = ["AdaptConfig", "Adaptation", "PretrainSpec", "SteeredAgent", "SteeredPolicy", "policy_fingerprint",
           "pretrain"]
