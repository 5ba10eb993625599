"""Observation encoders for the noise actor and critic: ``encoder(obs) -> features (B, F)``.

``obs`` is a dict of batched tensors, e.g. ``{"state": (B, D) float32}`` or
``{"state": (B, D) float32, "image": (B, C, H, W) uint8}``. Every encoder exposes ``out_dim``
(F). A missing key raises ``KeyError`` naming the key; nothing is skipped.

* :class:`StateEncoder` -- low-dim state used directly (concatenation of the named keys), with an
  optional small MLP trunk.
* :class:`ImageStateEncoder` -- an image CNN (the paper's: features [32, 32, 32, 32], strides
  [3, 2, 2, 2]) with the proprio state concatenated to its output. The CNN is *plugged in*: any
  ``nn.Module`` mapping ``(B, C, H, W)`` to ``(B, F_img)`` with an ``out_dim`` attribute (the
  shared ``unisteer.policies.encoders.ImageEncoder`` is the intended one).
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
    """``cat(cnn(image), state)``: ``image (B, C, H, W)`` through ``cnn``; ``state (B, D)`` appended.

    Args:
        cnn: module ``(B, C, H, W) -> (B, F_img)`` with an integer ``out_dim`` attribute. It is
            given the image as stored (uint8 images are converted to float in [0, 1] here).
        state_dim: D, the proprio-state width (0 for image only).
        image_key, state_key: observation keys.
    """

    def __init__(
        self, cnn: nn.Module, state_dim: int, *, image_key: str = "image", state_key: str = "state"
    ) -> None:
        super().__init__()
        if not hasattr(cnn, "out_dim"):
            raise TypeError("the plugged-in CNN must expose its feature width as `out_dim`")
        self.cnn = cnn
        self.image_key, self.state_key = image_key, state_key
        self.state_dim = int(state_dim)
        self.out_dim = int(cnn.out_dim) + self.state_dim

    def forward(self, obs: Obs) -> torch.Tensor:
        image = _get(obs, self.image_key)
        if image.dtype == torch.uint8:
            image = image.float().div_(255.0)
        feats = self.cnn(image)
        if self.state_dim == 0:
            return feats
        return torch.cat([feats, _get(obs, self.state_key).flatten(1).float()], dim=-1)


def has_parameters(module: nn.Module) -> bool:
    """True if ``module`` owns any parameter (an identity encoder needs no target copy)."""
    return any(True for _ in module.parameters())
