"""Per-dimension mean/std normalisation whose statistics live in buffers and must be fitted.

Why mean/std (and not min/max -> [-1, 1]): the decoder starts from ``z ~ N(0, I)`` and the
flow's linear path mixes noise and action at the same scale, so standardised actions (zero mean,
unit variance per dimension) match the noise the policy sees. It is also what openpi uses for pi0.

A normaliser that was never fitted raises :class:`NormalizerNotFittedError` instead of passing
raw values through (the silent-identity pitfall of LeRobot issue #2353).
"""

from __future__ import annotations

import torch
from torch import nn


class NormalizerNotFittedError(RuntimeError):
    """A normaliser was asked to (un)normalise before its statistics were set."""


class Normalizer(nn.Module):
    """``normalize(x) = (x - mean) / std`` per dimension of the last axis.

    Buffers (saved with the model): ``mean (dim,)``, ``std (dim,)``, ``fitted ()`` bool and
    ``clamped (dim,)`` bool, true where the data's std was below ``min_std`` and ``min_std`` was
    used instead (a constant dimension, e.g. a gripper never opened in the data).
    """

    mean: torch.Tensor
    std: torch.Tensor
    fitted: torch.Tensor
    clamped: torch.Tensor

    def __init__(self, dim: int, *, name: str, min_std: float = 1e-3) -> None:
        super().__init__()
        if dim < 1 or min_std <= 0:
            raise ValueError(f"need dim >= 1 and min_std > 0, got dim={dim}, min_std={min_std}")
        self.dim, self.name, self.min_std = dim, name, min_std
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("std", torch.ones(dim))
        self.register_buffer("fitted", torch.tensor(False))
        self.register_buffer("clamped", torch.zeros(dim, dtype=torch.bool))

    @property
    def is_fitted(self) -> bool:
        return bool(self.fitted.item())

    def fit(self, data: torch.Tensor) -> int:
        """Set the statistics from ``data: (..., dim)`` (all leading axes pooled).

        Returns the number of dimensions whose std was clamped to ``min_std``.
        """
        if data.shape[-1] != self.dim or data.numel() == 0:
            raise ValueError(f"{self.name}: fit data must be (..., {self.dim}), got {tuple(data.shape)}")
        flat = data.reshape(-1, self.dim).to(torch.float64)
        if not torch.isfinite(flat).all():
            raise ValueError(f"{self.name}: fit data contains NaN or inf")
        mean = flat.mean(0)
        std = flat.std(0, correction=0)
        self.set_stats(mean, std)
        return int(self.clamped.sum())

    def set_stats(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        """Set known statistics ``mean, std: (dim,)`` (original units); std below ``min_std`` is clamped."""
        mean = torch.as_tensor(mean, dtype=torch.float64).flatten()
        std = torch.as_tensor(std, dtype=torch.float64).flatten()
        if mean.numel() != self.dim or std.numel() != self.dim:
            raise ValueError(f"{self.name}: mean and std must have {self.dim} entries")
        if not (torch.isfinite(mean).all() and torch.isfinite(std).all()) or (std < 0).any():
            raise ValueError(f"{self.name}: statistics must be finite with std >= 0")
        self.clamped.copy_(std < self.min_std)
        self.mean.copy_(mean)
        self.std.copy_(std.clamp_min(self.min_std))
        self.fitted.fill_(True)

    def _check(self, x: torch.Tensor) -> None:
        if not self.is_fitted:
            raise NormalizerNotFittedError(
                f"the {self.name} normaliser has no statistics; fit it first (train_policy() does, or "
                f"policy.fit_normalizers(states, action_chunks)). Refusing to pass raw values through."
            )
        if x.shape[-1] != self.dim:
            raise ValueError(f"{self.name}: last axis must be {self.dim}, got shape {tuple(x.shape)}")

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        """Original units ``(..., dim)`` -> standardised ``(..., dim)``, in ``x``'s dtype."""
        self._check(x)
        return (x - self.mean.to(x.dtype)) / self.std.to(x.dtype)

    def unnormalize(self, x: torch.Tensor) -> torch.Tensor:
        """Standardised ``(..., dim)`` -> original units ``(..., dim)``, in ``x``'s dtype."""
        self._check(x)
        return x * self.std.to(x.dtype) + self.mean.to(x.dtype)

    def extra_repr(self) -> str:
        return f"name={self.name!r}, dim={self.dim}, min_std={self.min_std}"
