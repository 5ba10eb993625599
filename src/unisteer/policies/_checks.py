"""Small input checks shared by the policy modules: convert, check shape, refuse NaN/inf."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

ArrayLike = np.ndarray | torch.Tensor


def as_tensor(
    x: Any,
    name: str,
    *,
    shape: Sequence[int | None],
    dtype: torch.dtype | None = None,
    finite: bool = True,
) -> torch.Tensor:
    """Convert ``x`` (numpy or torch) to a tensor and check its shape; ``None`` in ``shape`` is free.

    Raises ``ValueError`` with ``name`` in the message on a type, rank or size mismatch, and (for
    floating-point input with ``finite=True``) on NaN or inf. ``dtype`` converts after the checks.
    """
    if isinstance(x, np.ndarray):
        t = torch.from_numpy(np.ascontiguousarray(x))
    elif isinstance(x, torch.Tensor):
        t = x
    else:
        raise ValueError(f"{name} must be a numpy array or torch tensor, got {type(x).__name__}")
    if t.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, t.shape, strict=True)):
        want = "(" + ", ".join("?" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{name} must have shape {want}, got {tuple(t.shape)}")
    if finite and t.is_floating_point() and not torch.isfinite(t).all():
        raise ValueError(f"{name} contains NaN or inf")
    return t if dtype is None else t.to(dtype)


def check_uint8_images(x: Any, name: str, *, batch: int | None, size: int) -> torch.Tensor:
    """Check one camera batch: ``(B, S, S, 3)`` uint8 (pixel values 0..255)."""
    t = as_tensor(x, name, shape=(batch, size, size, 3), finite=False)
    if t.dtype != torch.uint8:
        raise ValueError(f"{name} must be uint8 RGB (0..255), got dtype {t.dtype}")
    return t
