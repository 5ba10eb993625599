"""Observation encoders for the noise actor and critic: ``encoder(obs) -> features (B, F)``.

``obs`` is a dict of batched tensors, e.g. ``{"state": (B, D) float32}`` or
``{"state": (B, D) float32, "image": (B, C, H, W) uint8}``. Every encoder exposes ``out_dim``
(F). A missing key raises ``KeyError`` naming the key; nothing is skipped.

* :class:`StateEncoder` -- low-dim state used directly (concatenation of the named keys), with an
  optional small MLP trunk.
* :class:`ImageStateEncoder` -- camera images ``(B, S, S, 3)`` uint8 through the shared
  :class:`unisteer.nets.ImageEncoder` (the paper's CNN: features [32, 32, 32, 32],
  strides [3, 2, 2, 2]; ``ImageStateEncoder.paper(...)`` builds it), proprio state concatenated.
  The critic loss trains the CNN; the actor sees detached features; the target critic uses a
  Polyak copy.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
from torch import nn

Obs = Mapping[str, torch.Tensor]


def _get(obs: Obs, key: str) -> torch.Tensor:
    if key not in obs:
        raise KeyError(f"observation is missing key {key!r}; it has {sorted(obs)}")
    return obs[key]


class StateEncoder(nn.Module):
    """Concatenate ``keys`` of the observation (each ``(B, d_i)``) into ``(B, sum d_i)``.

    With ``hidden_dims`` non-empty, a ``Linear -> LayerNorm -> ReLU`` trunk follows and ``out_dim``
    is its last width; otherwise the encoder has no parameters (identity on the concatenation).
    """

    def __init__(self, dims: Mapping[str, int], hidden_dims: Sequence[int] = ()) -> None:
        super().__init__()
        if not dims:
            raise ValueError("StateEncoder needs at least one observation key")
        self.keys = tuple(dims)
        in_dim = sum(int(d) for d in dims.values())
        layers: list[nn.Module] = []
        for h in hidden_dims:
            layers += [nn.Linear(in_dim, int(h)), nn.LayerNorm(int(h)), nn.ReLU()]
            in_dim = int(h)
        self.trunk = nn.Sequential(*layers)
        self.out_dim = in_dim

    def forward(self, obs: Obs) -> torch.Tensor:
        parts = [_get(obs, k).flatten(1).float() for k in self.keys]
        x = parts[0] if len(parts) == 1 else torch.cat(parts, dim=-1)
        return self.trunk(x)


class ImageStateEncoder(nn.Module):
    """``cat(cnn([obs[cam] for cam in camera_keys]), obs[state_key])``: CNN features + proprio.

    Args:
        cnn: the shared :class:`unisteer.nets.ImageEncoder` (or any module taking a list
            of ``(B, S, S, 3)`` uint8 camera tensors and exposing ``output_dim``).
        camera_keys: observation keys of the cameras, in the CNN's channel order.
        state_dim: D, width of ``obs[state_key]`` (0 for images only).
    """

    def __init__(
        self, cnn: nn.Module, camera_keys: Sequence[str], state_dim: int, *, state_key: str = "state"
    ) -> None:
        super().__init__()
        if not hasattr(cnn, "output_dim"):
            raise TypeError("the plugged-in CNN must expose its feature width as `output_dim`")
        if not camera_keys:
            raise ValueError("ImageStateEncoder needs at least one camera key")
        self.cnn = cnn
        self.camera_keys = tuple(camera_keys)
        self.state_key = state_key
        self.state_dim = int(state_dim)
        self.out_dim = int(cnn.output_dim) + self.state_dim

    @classmethod
    def paper(
        cls,
        camera_keys: Sequence[str],
        state_dim: int,
        *,
        image_size: int = 84,
        latent_dim: int | None = None,
    ) -> ImageStateEncoder:
        """The paper's CNN (features [32, 32, 32, 32], strides [3, 2, 2, 2]) over ``camera_keys``."""
        from unisteer.nets import ImageEncoder

        cnn = ImageEncoder((32, 32, 32, 32), (3, 2, 2, 2), image_size=image_size,
                           num_cameras=len(camera_keys), latent_dim=latent_dim)
        return cls(cnn, camera_keys, state_dim)

    def forward(self, obs: Obs) -> torch.Tensor:
        feats = self.cnn([_get(obs, k) for k in self.camera_keys])
        if self.state_dim == 0:
            return feats
        return torch.cat([feats, _get(obs, self.state_key).flatten(1).float()], dim=-1)


def has_parameters(module: nn.Module) -> bool:
    """True if ``module`` owns any parameter (an identity encoder needs no target copy)."""
    return any(True for _ in module.parameters())
