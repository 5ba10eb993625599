"""Tiny building blocks: smooth MLPs and the sinusoidal flow-time embedding."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn

ACTIVATIONS: dict[str, type[nn.Module]] = {"silu": nn.SiLU, "gelu": nn.GELU}
"""Smooth activations only: the decoder is inverted by fixed-point iteration, which needs a
velocity field with a moderate Lipschitz constant in ``x`` (no kinks, no normalisation layers)."""


def mlp(in_dim: int, hidden: Sequence[int], out_dim: int, activation: str = "silu") -> nn.Sequential:
    """``Linear -> act -> ... -> Linear``: ``(.., in_dim) -> (.., out_dim)``; no activation at the end."""
    act = ACTIVATIONS[activation]
    layers: list[nn.Module] = []
    dims = [in_dim, *hidden]
    for d_in, d_out in zip(dims[:-1], dims[1:], strict=True):
        layers += [nn.Linear(d_in, d_out), act()]
    layers.append(nn.Linear(dims[-1], out_dim))
    return nn.Sequential(*layers)


def sinusoidal_time_embedding(
    t: torch.Tensor, dim: int, *, min_period: float = 4e-3, max_period: float = 4.0
) -> torch.Tensor:
    """Embed flow times ``t: (B,)`` in [0, 1] as ``(B, dim)`` ``[sin, cos]`` features.

    Periods are log-spaced from ``min_period`` to ``max_period`` (pi0 uses 4e-3 .. 4.0), so the
    embedding resolves both the coarse position along the path and fine differences between
    Euler steps. Computed in ``t``'s dtype.
    """
    if dim % 2:
        raise ValueError(f"time embedding dim must be even, got {dim}")
    frac = torch.linspace(0.0, 1.0, dim // 2, dtype=t.dtype, device=t.device)
    period = min_period * (max_period / min_period) ** frac
    angle = t[:, None] * (2.0 * math.pi / period)[None, :]
    return torch.cat([torch.sin(angle), torch.cos(angle)], dim=-1)
