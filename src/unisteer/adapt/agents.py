"""``--policy`` loaders for ``unisteer eval``: a base-policy checkpoint or an adaptation run.

* a directory with ``config.json`` + ``model.safetensors`` (a :class:`FlowMatchingPolicy`):
  evaluated with ``z ~ N(0, I)``, i.e. the base policy;
* an adaptation run directory (``checkpoint.pt``): the frozen base policy steered by the run's
  noise actor (deterministic output ``b * tanh(mu(s))``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from unisteer.adapt.steered import SteeredAgent, SteeredPolicy
from unisteer.policies import FlowMatchingPolicy


def load_run_agent(run_dir: Path) -> tuple[SteeredAgent, dict[str, Any]]:
    """The adapted policy of a run directory, and its checkpoint's counters."""
    from unisteer.adapt.config import AdaptConfig
    from unisteer.adapt.learner import build_noise_agent
    from unisteer.rl import SACConfig

    ck = torch.load(Path(run_dir) / "checkpoint.pt", weights_only=False)
    if not ck.get("policy_dir"):
        raise ValueError(f"{run_dir}: the run does not record its base policy directory")
    cfg = AdaptConfig.from_dict(ck["config"])
    steered = SteeredPolicy(
        FlowMatchingPolicy.load(ck["policy_dir"]),
        execute_steps=cfg.execute_steps,
        noise_param=cfg.noise_param,
    )
    agent = build_noise_agent(cfg, steered, sac=SACConfig.from_dict(ck["agent"]["config"]))
    agent.load_state_dict(ck["agent"])

    def noise_fn(actor_obs):
        return agent.act({k: v[None] for k, v in actor_obs.items()}, deterministic=True)

    return SteeredAgent(steered, noise_fn), ck["state"]


def checkpoint_agent(*, task: str, arg: str | None, obs_mode: str, seed: int) -> SteeredAgent:  # noqa: ARG001
    """Factory registered as the ``checkpoint`` policy of :mod:`unisteer.eval.agents`."""
    path = Path(arg or "")
    if (path / "checkpoint.pt").exists():
        return load_run_agent(path)[0]
    if (path / "config.json").exists() and (path / "model.safetensors").exists():
        return SteeredAgent(SteeredPolicy(FlowMatchingPolicy.load(path)), seed=seed)
    raise ValueError(
        f"{path} is neither a policy checkpoint (config.json + model.safetensors) nor an "
        "adaptation run (checkpoint.pt)"
    )


def register() -> None:
    from unisteer.eval.agents import POLICIES, register_policy

    if "checkpoint" not in POLICIES:
        register_policy("checkpoint", checkpoint_agent)
