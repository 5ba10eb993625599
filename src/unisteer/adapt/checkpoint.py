"""Run checkpoints (``checkpoint.pt``) that cannot execute code when read.

A checkpoint holds only plain data: tensors, numbers, strings, ``None``, lists, tuples and dicts
(numpy arrays are stored as tensors, numpy scalars as Python numbers). It is read with
``torch.load(weights_only=True)``, whose unpickler refuses any other global, so a crafted file
cannot run code on ``adapt --resume`` or ``eval --policy RUN_DIR``; such a file, a truncated one or
any other unreadable one raises :class:`CheckpointError` naming the file.

Writing is atomic: the bytes go to ``checkpoint.pt.tmp``, are fsync'ed and renamed over the old
checkpoint, so a crash leaves either the old checkpoint or the new one, never half of one.
"""

from __future__ import annotations

import os
import pickle
from pathlib import Path
from typing import Any

import numpy as np
import torch


class CheckpointError(ValueError):
    """A checkpoint that cannot be read safely: truncated, corrupt, or holding non-plain objects."""


def plain(obj: Any) -> Any:
    """``obj`` with numpy arrays turned into tensors and numpy scalars into Python numbers
    (recursively through dicts, lists and tuples); anything else is returned as is."""
    if isinstance(obj, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(obj).copy())
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, dict):
        return {k: plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(plain(v) for v in obj)
    return obj


def save_checkpoint(obj: dict[str, Any], path: str | Path) -> None:
    """Write :func:`plain` of ``obj`` to ``path`` atomically (temporary file, fsync, rename)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        torch.save(plain(obj), f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """The checkpoint at ``path``, read with ``weights_only=True`` (no code runs).

    Raises :class:`CheckpointError` (one line, naming the file) for a missing, truncated or corrupt
    file and for one that holds anything but plain data (e.g. a pickled object).
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint")
    try:
        ck = torch.load(path, weights_only=True, map_location="cpu")
    except (pickle.UnpicklingError, RuntimeError, EOFError, OSError, ValueError, KeyError, IndexError) as err:
        first = str(err).strip().splitlines()
        reason = next((line for line in first if "Unsupported global" in line), first[0] if first else "")
        reason = reason.strip().split(". ")[0] or type(err).__name__  # the first sentence
        raise CheckpointError(f"{path}: not a readable unisteer checkpoint ({reason[:200]})") from None
    if not isinstance(ck, dict) or "state" not in ck or "config" not in ck:
        raise CheckpointError(f"{path}: not a unisteer run checkpoint (no config/state)")
    return ck
