"""What the noise methods measure about their own learning, each round (issue 23's diagnostics).

Pure functions of the agent and the buffers: none draws from an RNG or changes a weight, so a run
measured is the run unmeasured. :class:`~unisteer.adapt.loop.Adaptation` records their outputs in
``metrics.jsonl``; ``unisteer.experiments`` tabulates them (the diagnostics table) and
``benchmarks/curve_stretches.py`` plots them.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from unisteer.rl import reduce_ensemble


def target_at_clip(z: torch.Tensor, lim: float) -> torch.Tensor:
    """``(B,)`` fraction of each target ``z: (B, R, A)``'s entries at the clip, ``|z| >= 0.99 * lim``
    (``lim = target_clip * b``): entries the tanh actor can reach only with a saturated ``u``."""
    return (z.abs() >= 0.99 * lim).flatten(1).float().mean(1)


def target_conflict(demo_buffer: Any, normalize_chunk: Any) -> dict[str, float]:
    """Whether the SFT targets so far conflict: near-identical states with far-apart targets.

    Over the demo buffer's rows (every correction so far): each row's nearest other row by
    normalised state, and the closest quarter of those pairs. ``inversion/target_dist_near`` and
    ``inversion/action_dist_near`` are their targets' and corrections' RMS distance per entry (noise
    units; normalised action units, by ``normalize_chunk(action_h: (N, H, 7)) -> tensor``), and
    ``inversion/target_dist_far`` the targets' distance between rows half the buffer apart (a
    deterministic stand-in for random pairs). ``target_dist_near`` close to ``target_dist_far``
    while ``action_dist_near`` is small: the targets are noise the actor cannot learn from the
    state (docs/adaptation.md "Regularised targets"). Empty below 8 rows."""
    n = len(demo_buffer)
    if n < 8:
        return {}
    rows = demo_buffer.gather(np.arange(n))
    state = rows["obs"]["state"].double()
    z = rows["z"].double().flatten(1)
    a = normalize_chunk(rows["action_h"].numpy()).double().flatten(1)
    dist = torch.cdist(state, state)
    dist.fill_diagonal_(float("inf"))
    nearest = dist.argmin(1)
    closest = dist.min(1).values.argsort()[: max(1, n // 4)]
    i, j = closest, nearest[closest]
    far = (torch.arange(n) + n // 2) % n

    def rms(x: torch.Tensor, y: torch.Tensor) -> float:
        return float((x - y).pow(2).mean(1).sqrt().mean())

    return {
        "inversion/target_dist_near": rms(z[i], z[j]),
        "inversion/action_dist_near": rms(a[i], a[j]),
        "inversion/target_dist_far": rms(z, z[far]),
    }


def value_gaps(agent: Any, buffers: dict[str, Any], rows: int = 256) -> dict[str, float]:
    """How the critic rates the actor's mean against the noise stored in ``buffers`` (``"stored"``:
    the RL buffer, ``"target"``: the demo buffer, either left out when it holds no noise), on up to
    ``rows`` evenly spaced rows of each:

    * ``diag/q_actor_mean`` - ``diag/q_stored``: reduced ``Q(s, b tanh(mu(s)))`` and ``Q(s, z)``
      over RL-buffer rows; ``diag/q_actor_minus_stored`` their mean difference (negative: the
      critic prefers what was executed to what the actor would now choose);
    * ``diag/q_actor_minus_target``: the same at the correction states, against their SFT targets
      (negative: the critic rates the human's noise above the actor's)."""
    out: dict[str, float] = {}
    reduce = agent.cfg.critic_reduction
    for name, buf in buffers.items():
        if len(buf) == 0:
            continue
        idx = np.unique(np.linspace(0, len(buf) - 1, min(rows, len(buf))).round().astype(np.int64))
        batch = buf.gather(idx)
        with torch.no_grad():
            feats = agent.encoder(batch["obs"])
            q_mean = reduce_ensemble(agent.critic(feats, agent.actor.mean(feats)), reduce)
            q_buf = reduce_ensemble(agent.critic(feats, batch["z"].float()), reduce)
        if name == "stored":
            out["diag/q_actor_mean"] = float(q_mean.mean())
            out["diag/q_stored"] = float(q_buf.mean())
        out[f"diag/q_actor_minus_{name}"] = float((q_mean - q_buf).mean())
    return out


def value_fit(agent: Any, rows: Sequence[Sequence[Any]], *, terminated: bool) -> dict[str, float]:
    """Q against the Monte-Carlo return over one episode's stored transitions.

    ``rows``: ``(actor_obs, z, reward)`` per chunk. The discounted return is cut at the episode
    end (exact for a success or failure ending, a lower estimate under a time limit, where Q
    bootstraps); ``diag/q_episode`` is the reduced critic at the stored ``(s, z)``. Empty for an
    episode without rows."""
    if not rows:
        return {}
    gamma = agent.cfg.gamma
    returns, g = [], 0.0
    for _, _, r in reversed(rows):
        g = r + gamma * g
        returns.append(g)
    returns.reverse()
    with torch.no_grad():
        obs = {k: torch.as_tensor(np.stack([o[k] for o, _, _ in rows])) for k in rows[0][0]}
        z = torch.stack([zz for _, zz, _ in rows]).float()
        q = reduce_ensemble(agent.critic(agent.encoder(obs), z), agent.cfg.critic_reduction)
    return {
        "diag/q_episode": float(q.mean()),
        "diag/mc_return": float(np.mean(returns)),
        "diag/mc_return_terminal": float(terminated),
    }
