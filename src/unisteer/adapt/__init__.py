"""Online adaptation of a frozen flow policy: pretraining the base policy, DSRL and UniSteer.

from unisteer.adapt import AdaptConfig, Adaptation
run = Adaptation(AdaptConfig(task="pick_spoon", method="unisteer"), Path("runs/adapt/x"))
summary = run.run()
"""

from unisteer.adapt.agents import register as _register_agents
from unisteer.adapt.checkpoint import policy_fingerprint
from unisteer.adapt.config import AdaptConfig
from unisteer.adapt.dagger import DAgger
from unisteer.adapt.hg_dagger import HGDAgger
from unisteer.adapt.loop import Adaptation
from unisteer.adapt.pretrain import PretrainSpec, pretrain
from unisteer.adapt.run import RunBase
from unisteer.adapt.steered import SteeredAgent, SteeredPolicy

_register_agents()

METHOD_RUNS: dict[str, type[RunBase]] = {
    "dsrl": Adaptation,
    "unisteer": Adaptation,
    "dagger": DAgger,
    "hg_dagger": HGDAgger,
}


def make_run(cfg: AdaptConfig, run_dir, **kwargs) -> RunBase:
    """The run object for ``cfg.method`` (keyword arguments as :class:`RunBase`); with
    ``cfg.learner == "async"`` the asynchronous learner's (:mod:`unisteer.adapt.async_loop`)."""
    if cfg.learner == "async":
        from unisteer.adapt.async_loop import AsyncAdaptation

        return AsyncAdaptation(cfg, run_dir, **kwargs)
    return METHOD_RUNS[cfg.method](cfg, run_dir, **kwargs)


__all__ = [
    "AdaptConfig",
    "Adaptation",
    "RunBase",
    "PretrainSpec",
    "SteeredAgent",
    "SteeredPolicy",
    "policy_fingerprint",
    "pretrain",
]
