"""Network blocks shared by the frozen policies (:mod:`unisteer.policies`) and the learners
(:mod:`unisteer.rl`); this module imports nothing from the package, so both floors may use it.

:class:`ImageEncoder` is the small CNN of the paper's noise actor (features ``[32, 32, 32, 32]``,
strides ``[3, 2, 2, 2]``, as in DrQ / RLPD): all cameras are stacked along the channel axis and run
through one conv stack, so two RGB cameras at ``S x S`` form one ``S x S x 6`` input (the paper's
``224 x 224 x 6``).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn


def conv_output_size(image_size: int, strides: Sequence[int], kernel_size: int = 3) -> int:
    """Side length after the conv stack ('valid' padding): ``s -> (s - k) // stride + 1`` per layer."""
    s = image_size
    for stride in strides:
        s = (s - kernel_size) // stride + 1
    return s


class ImageEncoder(nn.Module):
    """CNN over ``num_cameras`` RGB images -> a flat feature vector.

    Args:
        features: output channels of each 3x3 conv layer, e.g. ``(32, 32, 32, 32)``.
        strides: stride of each layer, same length as ``features``, e.g. ``(3, 2, 2, 2)``.
        image_size: S, every camera gives ``(B, S, S, 3)`` uint8 images.
        num_cameras: number of cameras stacked along channels (input channels ``3 * num_cameras``).
        latent_dim: if given, the flat conv features go through ``Linear -> LayerNorm -> tanh`` to
            ``latent_dim`` (the DrQ / RLPD bottleneck); else the flat conv features are returned.

    ``output_dim`` is ``latent_dim`` when set, else ``features[-1] * s * s`` with
    ``s = conv_output_size(image_size, strides)`` (84 px with strides 3,2,2,2: s = 2, 128 features).

    ``forward(images)`` takes a sequence of ``num_cameras`` tensors ``(B, S, S, 3)`` uint8, scales
    them to [0, 1] in the encoder's dtype and returns ``(B, output_dim)``.
    """

    def __init__(
        self,
        features: Sequence[int] = (32, 32, 32, 32),
        strides: Sequence[int] = (3, 2, 2, 2),
        image_size: int = 84,
        num_cameras: int = 2,
        latent_dim: int | None = None,
    ) -> None:
        super().__init__()
        if len(features) != len(strides) or not features:
            raise ValueError(f"features {features} and strides {strides} must be non-empty, same length")
        side = conv_output_size(image_size, strides)
        if side < 1:
            raise ValueError(f"image_size {image_size} is too small for strides {tuple(strides)}")
        if num_cameras < 1:
            raise ValueError(f"num_cameras must be >= 1, got {num_cameras}")
        layers: list[nn.Module] = []
        in_ch = 3 * num_cameras
        for ch, stride in zip(features, strides, strict=True):
            layers += [nn.Conv2d(in_ch, ch, kernel_size=3, stride=stride), nn.SiLU()]
            in_ch = ch
        self.convs = nn.Sequential(*layers, nn.Flatten())
        self.image_size = image_size
        self.num_cameras = num_cameras
        flat = features[-1] * side * side
        self.head: nn.Module = nn.Identity()
        if latent_dim is not None:
            self.head = nn.Sequential(nn.Linear(flat, latent_dim), nn.LayerNorm(latent_dim), nn.Tanh())
        self.output_dim = latent_dim if latent_dim is not None else flat

    def forward(self, images: Sequence[torch.Tensor]) -> torch.Tensor:
        """``num_cameras`` x ``(B, S, S, 3)`` uint8 -> ``(B, output_dim)``."""
        if len(images) != self.num_cameras:
            raise ValueError(f"expected {self.num_cameras} camera images, got {len(images)}")
        dtype = self.convs[0].weight.dtype
        x = torch.cat([im.to(dtype) / 255.0 for im in images], dim=-1)  # (B, S, S, 3N)
        x = x.permute(0, 3, 1, 2)  # (B, 3N, S, S)
        return self.head(self.convs(x))
