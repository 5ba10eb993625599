"""Supervised updates of the noise actor from human corrections (the paper's L_demo).

Two strategies share the demo buffer (rows: actor obs, inverted target ``z`` = hat z_h,
the executed correction ``action_h`` in environment units, and its inversion error):

* :func:`sft_update` — ``L_demo = mean ||psi(s) - clamp(hat z_h)||^2`` on the actor's deterministic
  output ``psi(s) = b * tanh(mu(s))`` (the same output the policy executes at evaluation). Targets
  are clamped to ``+- clip * b`` because the bounded actor cannot output more.
* :func:`direct_update` — no noise target: ``mean ||G(s, psi(s)) - a_h||^2`` in normalised action
  units, backpropagated through the frozen decoder into the actor (Table 2's third row).

Both return namespaced metrics (``sft/...``).
"""

from __future__ import annotations

from typing import Any

import torch

from unisteer.adapt.steered import SteeredPolicy
from unisteer.rl import SACAgent


def _actor_mean(agent: SACAgent, obs: dict[str, torch.Tensor]) -> torch.Tensor:
    with torch.no_grad():
        feats = agent.encoder(obs)
    return agent.actor.mean(feats)


def _actor_sample(agent: SACAgent, obs: dict[str, torch.Tensor]) -> torch.Tensor:
    """A reparametrised draw ``z ~ psi(.|s)`` (the agent's own generator): ``(B, H, A)``."""
    with torch.no_grad():
        feats = agent.encoder(obs)
    return agent.actor(feats, generator=agent.generator).z


def sft_update(
    agent: SACAgent,
    optimizer: torch.optim.Optimizer,
    batch: dict[str, Any],
    *,
    clip: float,
    max_error: float | None = None,
    output: str = "mean",
) -> dict[str, float]:
    """One step of ``L_demo`` on a demo batch.

    ``output="mean"`` supervises the deterministic output ``b * tanh(mu(s))``; ``"sample"``
    supervises a reparametrised draw ``z ~ psi(.|s)``, whose expected loss is the mean's plus the
    spread, so it also narrows the actor's exploration where corrections were given.

    ``max_error`` (normalised action MSE) leaves out rows whose target, once inside the bound,
    no longer reproduces the correction (``inversion_error`` above it): imitating such a target
    would teach the actor a noise that decodes to some other action. Returns ``sft/loss``,
    ``sft/target_clipped`` and ``sft/rows_used`` (fraction of the batch supervised).
    """
    b = agent.cfg.noise_bound * clip
    target = batch["z"].clamp(-b, b)
    use = torch.ones(target.shape[0], dtype=torch.bool)
    if max_error is not None:
        use = batch["inversion_error"] <= max_error
    metrics = {
        "sft/target_clipped": float((batch["z"].abs() > b).float().mean()),
        "sft/rows_used": float(use.float().mean()),
    }
    if not bool(use.any()):
        return metrics
    if output not in ("mean", "sample"):
        raise ValueError(f"output must be 'mean' or 'sample', got {output!r}")
    sub = {k: v[use] for k, v in batch["obs"].items()}
    pred = _actor_mean(agent, sub) if output == "mean" else _actor_sample(agent, sub)
    loss = (pred - target[use]).pow(2).mean()
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    optimizer.step()
    return {"sft/loss": float(loss.detach()), **metrics}


def direct_update(
    agent: SACAgent, optimizer: torch.optim.Optimizer, batch: dict[str, Any], *, steered: SteeredPolicy
) -> dict[str, float]:
    """One step of direct action supervision through the frozen decoder."""
    policy = steered.policy
    cond = steered.cond_of_stored_state(batch["obs"]["state"])
    with torch.no_grad():
        target = policy.normalize_actions(batch["action_h"].to(policy.dtype))
    z = steered.expand(_actor_mean(agent, batch["obs"])).to(policy.dtype)
    loss = (steered.decoder.decode(z, cond, grad=True) - target).pow(2).mean()
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    optimizer.step()
    return {"sft/loss": float(loss.detach())}
