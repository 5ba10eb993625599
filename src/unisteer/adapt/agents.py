"""``--policy`` loaders for ``unisteer eval``: a base-policy checkpoint or an adaptation run.

* a directory with ``config.json`` + ``model.safetensors`` (a :class:`FlowMatchingPolicy`): the
  base policy, at ``z = 0`` (``mode="mode"``) or with ``z ~ N(0, I)`` (``"sample"``);
* an adaptation run directory (``checkpoint.pt``): the frozen base policy steered by the run's
  noise actor (its mean ``b * tanh(mu(s))``, or a seeded sample), in the run's observation mode
  and actor view (built by :mod:`unisteer.adapt.learner`, as the run built it).

Both follow the evaluation modes of :mod:`unisteer.adapt.evaluation`, the ones the runs log.

An image policy (``use_images``) must be evaluated with ``obs_mode="image"`` and a state policy
with ``"state"``; a mismatch raises before any trial runs.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from unisteer.adapt.checkpoint import load_checkpoint, path_from_run
from unisteer.adapt.steered import SteeredAgent, SteeredPolicy
from unisteer.policies import FlowMatchingPolicy


def load_run_agent(run_dir: Path, mode: str = "mode") -> tuple[SteeredAgent, dict[str, Any]]:
    """What a run directory's last checkpoint evaluates, in evaluation ``mode``, and the
    checkpoint's counters: the adapted noise actor (DSRL, UniSteer) or the fine-tuned copy of the
    flow policy (DAgger, HG-DAgger), as the run's own evaluations drive them."""
    from unisteer.adapt.config import AdaptConfig
    from unisteer.adapt.evaluation import actor_agent, flow_agent
    from unisteer.adapt.learner import build_noise_agent, steered_policy
    from unisteer.rl import SACConfig

    ck = load_checkpoint(Path(run_dir) / "checkpoint.pt")
    policy_dir = path_from_run(ck.get("policy_dir"), run_dir)  # recorded relative to the run dir
    if policy_dir is None:
        raise ValueError(f"{run_dir}: the run does not record its base policy directory")
    if not (policy_dir / "config.json").is_file():
        raise ValueError(f"{run_dir}: its base policy {policy_dir} is missing")
    cfg = AdaptConfig.from_dict(ck["config"])
    steered = steered_policy(cfg, FlowMatchingPolicy.load(policy_dir))
    if "learner" in ck:  # an action-space run: its checkpoint holds the fine-tuned policy's weights
        steered.policy.load_state_dict(ck["learner"])
        return flow_agent(steered, mode), ck["state"]
    if "agent" not in ck:
        raise ValueError(f"{run_dir}: its checkpoint holds neither a noise actor nor a fine-tuned policy")
    agent = build_noise_agent(cfg, steered, sac=SACConfig.from_dict(ck["agent"]["config"]))
    agent.load_state_dict(ck["agent"])
    return actor_agent(steered, agent, mode, lambda obs: {k: v[None] for k, v in obs.items()}), ck["state"]


def _check_mode(path: Path, agent: SteeredAgent, obs_mode: str) -> SteeredAgent:
    mode = "image" if agent.steered.policy.config.use_images else "state"
    if mode != obs_mode:
        raise ValueError(f"{path} reads obs_mode={mode!r}; evaluate it with --obs-mode {mode}")
    return agent


def checkpoint_agent(
    *, task: str, arg: str | None, obs_mode: str, seed: int, mode: str = "mode"  # noqa: ARG001
) -> SteeredAgent:
    """Factory registered as the ``checkpoint`` policy of :mod:`unisteer.eval.agents`."""
    from unisteer.adapt.evaluation import flow_agent

    path = Path(arg or "")
    if (path / "checkpoint.pt").exists():
        return _check_mode(path, load_run_agent(path, mode)[0], obs_mode)
    if (path / "config.json").exists() and (path / "model.safetensors").exists():
        return _check_mode(path, flow_agent(SteeredPolicy(FlowMatchingPolicy.load(path)), mode), obs_mode)
    raise ValueError(
        f"{path} is neither a policy checkpoint (config.json + model.safetensors) nor an "
        "adaptation run (checkpoint.pt)"
    )


def register() -> None:
    from unisteer.eval.agents import POLICIES, register_policy

    if "checkpoint" not in POLICIES:
        register_policy("checkpoint", checkpoint_agent)
