"""Noise targets for a bounded noise actor.

The noise actor outputs ``z = b * tanh(u)``, so ``|z| < b``; an inverted target ``hat z`` may lie
beyond ``b`` (a correction the policy would never make often inverts to a large noise). Clamping
it changes the decoded action. :func:`project_to_bound` instead searches the box for the noise
that best reproduces the action: Adam on ``u`` with ``z = b * tanh(u)``, started from the clamped
target, minimising ``mean((G(s, z) - a)**2)`` through the frozen decoder.
"""

from __future__ import annotations

from typing import Any

import torch

from unisteer.flow.batching import index_cond
from unisteer.flow.decoder import FlowDecoder


def project_to_bound(
    decoder: FlowDecoder,
    noise: torch.Tensor,
    actions: torch.Tensor,
    cond: Any,
    bound: float,
    *,
    clip: float = 0.98,
    steps: int = 50,
    lr: float = 0.05,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Reachable targets ``(B, H, A)`` with ``|z| <= clip * bound`` and their action MSE ``(B,)``.

    Args:
        noise: ``(B, H, A)`` inverted targets (any magnitude).
        actions: ``(B, H, A)`` the corrections they should decode to (decoder units).
        bound: the actor's ``b``; ``clip < 1`` keeps targets off the tanh asymptote.
        steps: Adam steps (0 returns the clamped targets); rows already inside the box are kept
            as they are.
    """
    if not bound > 0 or not 0 < clip <= 1:
        raise ValueError(f"need bound > 0 and 0 < clip <= 1, got {bound}, {clip}")
    lim = clip * bound
    inside = (noise.abs() <= lim).flatten(1).all(1)
    z = noise.clamp(-lim, lim)
    if steps > 0 and not bool(inside.all()):
        idx = (~inside).nonzero().flatten()
        sub_cond = cond if idx.numel() == noise.shape[0] else index_cond(cond, idx)
        u = torch.atanh(z[idx] / lim * 0.999).detach().requires_grad_(True)
        opt = torch.optim.Adam([u], lr=lr)
        target = actions[idx]
        best = z[idx].clone()
        best_err = torch.full((idx.numel(),), float("inf"), dtype=noise.dtype, device=noise.device)
        for _ in range(steps + 1):
            zu = lim * torch.tanh(u)
            err = (decoder.decode(zu, sub_cond, grad=True) - target).pow(2).flatten(1).mean(1)
            better = err.detach() < best_err
            best = torch.where(better[:, None, None], zu.detach(), best)
            best_err = torch.where(better, err.detach(), best_err)
            opt.zero_grad(set_to_none=True)
            err.sum().backward()
            opt.step()
        z = z.clone()
        z[idx] = best
    with torch.no_grad():
        mse = (decoder.decode(z, cond) - actions).pow(2).flatten(1).mean(1)
    return z.detach(), mse

