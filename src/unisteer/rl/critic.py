"""The noise-space critic ensemble Q_omega(s, z): E LayerNorm MLPs evaluated as one stacked net.

Every member is ``Linear -> LayerNorm -> ReLU`` per hidden width, then ``Linear -> 1``, on the input
``cat(features (B, F), z.flatten (B, H*A))``. The E members' weights are stacked into
``(E, in, out)`` tensors so one batched matmul evaluates all of them (faster on CPU than a Python
loop over E ``nn.Linear`` stacks; see docs/rl.md) and a Polyak update touches a few tensors.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn


class EnsembleCritic(nn.Module):
    """E independent Q-functions.

    Args:
        feature_dim: F, width of the observation features.
        noise_dim: D = H * A.
        hidden_dims: hidden widths of every member.
        num_critics: E.
        ln_eps: LayerNorm epsilon.
    """

    def __init__(
        self,
        feature_dim: int,
        noise_dim: int,
        hidden_dims: Sequence[int],
        num_critics: int = 2,
        *,
        ln_eps: float = 1e-5,
    ) -> None:
        super().__init__()
        if num_critics < 1:
            raise ValueError(f"num_critics must be >= 1, got {num_critics}")
        self.num_critics = int(num_critics)
        self.ln_eps = float(ln_eps)
        dims = [int(feature_dim) + int(noise_dim), *[int(h) for h in hidden_dims], 1]
        E = self.num_critics
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        self.ln_scales = nn.ParameterList()
        self.ln_shifts = nn.ParameterList()
        for i, (d_in, d_out) in enumerate(zip(dims[:-1], dims[1:], strict=True)):
            bound = 1.0 / math.sqrt(d_in)  # nn.Linear's default init, per member
            self.weights.append(nn.Parameter(torch.empty(E, d_in, d_out).uniform_(-bound, bound)))
            self.biases.append(nn.Parameter(torch.empty(E, 1, d_out).uniform_(-bound, bound)))
            if i < len(dims) - 2:
                self.ln_scales.append(nn.Parameter(torch.ones(E, 1, d_out)))
                self.ln_shifts.append(nn.Parameter(torch.zeros(E, 1, d_out)))

    def forward(
        self, features: torch.Tensor, z: torch.Tensor, *, detach_params: bool = False
    ) -> torch.Tensor:
        """Q-values of every member.

        Args:
            features: ``(B, F)`` observation features.
            z: ``(B, H, A)`` or ``(B, D)`` noise.
            detach_params: evaluate with detached weights, so a backward pass computes gradients
                with respect to the inputs only (the actor loss needs dQ/dz, never dQ/domega).
        Returns:
            ``(E, B)`` float tensor.
        """
        x = torch.cat([features, z.reshape(z.shape[0], -1)], dim=-1)  # (B, in)

        def p(t: torch.Tensor) -> torch.Tensor:
            return t.detach() if detach_params else t

        n_hidden = len(self.ln_scales)
        h = torch.matmul(x, p(self.weights[0])) + p(self.biases[0])  # (E, B, out): x broadcast over E
        for i in range(len(self.weights)):
            if i > 0:
                h = torch.baddbmm(p(self.biases[i]), h, p(self.weights[i]))
            if i < n_hidden:
                h = F.layer_norm(h, h.shape[-1:], eps=self.ln_eps)
                h = torch.relu(torch.addcmul(p(self.ln_shifts[i]), h, p(self.ln_scales[i])))
        return h.squeeze(-1).float()  # fp32 even under autocast


def reduce_ensemble(q: torch.Tensor, reduction: str) -> torch.Tensor:
    """``(E, B) -> (B,)`` by ``'min'`` (clipped double-Q) or ``'mean'``."""
    if reduction == "min":
        return q.min(dim=0).values
    if reduction == "mean":
        return q.mean(dim=0)
    raise ValueError(f"unknown ensemble reduction {reduction!r}; use 'min' or 'mean'")
