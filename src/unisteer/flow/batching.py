"""Helpers for the batch dimension of ``cond`` (a tensor or a nested dict/tuple/list of tensors)."""

from __future__ import annotations

from typing import Any

import torch


def cond_batch_sizes(cond: Any) -> set[int]:
    """Leading sizes of every tensor leaf in ``cond`` (empty when ``cond`` holds no tensors)."""
    if isinstance(cond, torch.Tensor):
        return {int(cond.shape[0])} if cond.ndim > 0 else set()
    if isinstance(cond, dict):
        return set().union(*(cond_batch_sizes(v) for v in cond.values())) if cond else set()
    if isinstance(cond, (tuple, list)):
        return set().union(*(cond_batch_sizes(v) for v in cond)) if cond else set()
    return set()


def index_cond(cond: Any, idx: torch.Tensor) -> Any:
    """Select rows ``idx`` of every tensor leaf of ``cond`` (non-tensor leaves pass through)."""
    if isinstance(cond, torch.Tensor):
        return cond[idx] if cond.ndim > 0 else cond
    if isinstance(cond, dict):
        return {k: index_cond(v, idx) for k, v in cond.items()}
    if isinstance(cond, tuple):
        return tuple(index_cond(v, idx) for v in cond)
    if isinstance(cond, list):
        return [index_cond(v, idx) for v in cond]
    return cond


def check_cond_batch(cond: Any, batch: int) -> None:
    """Raise ``ValueError`` when a tensor leaf of ``cond`` has a batch size other than ``batch``."""
    sizes = cond_batch_sizes(cond)
    if sizes and sizes != {batch}:
        raise ValueError(f"cond batch size(s) {sorted(sizes)} do not match the {batch} action chunks")
