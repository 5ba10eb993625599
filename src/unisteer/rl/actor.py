"""The noise actor psi_phi(z | s): a tanh-squashed diagonal Gaussian over the whole H x A noise.

    u ~ N(mu(s), diag(sigma(s)^2)),  z = b * tanh(u),  so every entry satisfies |z| < b.

``b`` is ``noise_bound`` (DSRL's ``action_magnitude``). Log-density of z, with D = H * A:

    log psi(z|s) = sum_d [ log N(u_d; mu_d, sigma_d) - log b - log(1 - tanh(u_d)^2) ]

The deterministic output (what SFT on inverted corrections supervises, and what evaluation uses)
is ``mean_z = b * tanh(mu)``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

_LOG_2 = math.log(2.0)
_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


class ActorOutput(NamedTuple):
    """``z: (B, H, A)`` reparametrised sample; ``log_prob: (B,)`` nats; ``mean_z: (B, H, A)``."""

    z: torch.Tensor
    log_prob: torch.Tensor
    mean_z: torch.Tensor


def log1m_tanh_sq(u: torch.Tensor) -> torch.Tensor:
    """``log(1 - tanh(u)^2)`` computed stably as ``2 * (log 2 - u - softplus(-2u))``."""
    return 2.0 * (_LOG_2 - u - F.softplus(-2.0 * u))


def mlp(in_dim: int, hidden_dims: Sequence[int], out_dim: int) -> nn.Sequential:
    """``Linear -> ReLU`` per hidden width, then a final ``Linear`` to ``out_dim``."""
    layers: list[nn.Module] = []
    for h in hidden_dims:
        layers += [nn.Linear(in_dim, h), nn.ReLU()]
        in_dim = h
    layers.append(nn.Linear(in_dim, out_dim))
    return nn.Sequential(*layers)


class NoiseActor(nn.Module):
    """psi_phi(z | s) over the flattened ``H * A`` noise.

    Args:
        feature_dim: width F of the observation features it is given.
        noise_shape: ``(H, A)``, e.g. ``(16, 7)``.
        hidden_dims: MLP widths.
        noise_bound: b > 0; outputs lie in ``(-b, b)``.
        log_std_min, log_std_max: clamp of log sigma (paper: -20, and 2).
    """

    def __init__(
        self,
        feature_dim: int,
        noise_shape: tuple[int, int],
        hidden_dims: Sequence[int],
        *,
        noise_bound: float,
        log_std_min: float = -20.0,
        log_std_max: float = 2.0,
    ) -> None:
        super().__init__()
        if noise_bound <= 0:
            raise ValueError(f"noise_bound must be > 0, got {noise_bound}")
        self.noise_shape = (int(noise_shape[0]), int(noise_shape[1]))
        self.noise_dim = self.noise_shape[0] * self.noise_shape[1]
        self.noise_bound = float(noise_bound)
        self.log_std_min, self.log_std_max = float(log_std_min), float(log_std_max)
        self.net = mlp(int(feature_dim), [int(h) for h in hidden_dims], 2 * self.noise_dim)

    def dist_params(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(mu, log_std)``, both ``(B, D)`` with D = H * A; log_std is clamped."""
        mu, log_std = self.net(features).float().chunk(2, dim=-1)  # fp32 even under autocast
        return mu, log_std.clamp(self.log_std_min, self.log_std_max)

    def _unflat(self, x: torch.Tensor) -> torch.Tensor:
        return x.reshape(x.shape[0], *self.noise_shape)

    def forward(self, features: torch.Tensor, *, generator: torch.Generator | None = None) -> ActorOutput:
        """Sample with the reparametrisation trick.

        Args:
            features: ``(B, F)`` observation features.
            generator: optional torch RNG for the Gaussian draw (the agent passes its own, so
                sampling is reproducible and checkpointable without touching the global RNG).
        Returns:
            :class:`ActorOutput` ``(z (B, H, A), log_prob (B,), mean_z (B, H, A))``; ``mean_z`` is the
            deterministic output ``b * tanh(mu)``.
        """
        shape = (features.shape[0], self.noise_dim)
        eps = torch.randn(shape, generator=generator, dtype=torch.float32, device=features.device)
        return self.squash(features, eps)

    def squash(self, features: torch.Tensor, eps: torch.Tensor) -> ActorOutput:
        """:meth:`forward` with the standard-normal draw ``eps: (B, H*A)`` given (a pure function of
        its inputs, so it can be ``torch.compile``-d; the RNG call stays outside)."""
        mu, log_std = self.dist_params(features)
        std = log_std.exp()
        u = mu + std * eps
        # log N(u; mu, std) = -eps^2/2 - log std - log sqrt(2 pi), with eps = (u - mu) / std exactly.
        log_prob = (
            -0.5 * eps.square() - log_std - _HALF_LOG_2PI - math.log(self.noise_bound) - log1m_tanh_sq(u)
        ).sum(-1)
        b = self.noise_bound
        return ActorOutput(self._unflat(b * torch.tanh(u)), log_prob, self._unflat(b * torch.tanh(mu)))

    def mean(self, features: torch.Tensor) -> torch.Tensor:
        """Deterministic noise ``b * tanh(mu(s))``: ``(B, H, A)``, inside ``(-b, b)``."""
        mu, _ = self.dist_params(features)
        return self._unflat(self.noise_bound * torch.tanh(mu))
