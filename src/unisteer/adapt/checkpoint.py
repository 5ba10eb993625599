"""Run checkpoints (``checkpoint.pt``) that cannot execute code when read, with a checksum.

File layout (version 1)::

    b"USTCKPT1"   8 bytes      magic (format and version)
    length        8 bytes LE   payload length
    crc32         4 bytes LE   zlib.crc32 of the payload
    payload       length bytes the ``torch.save`` zip of the checkpoint dict

A checkpoint holds only plain data: tensors, numbers, strings, ``None``, lists, tuples and dicts
(numpy arrays are stored as tensors, numpy scalars as Python numbers). The payload is read with
``torch.load(weights_only=True)``, whose unpickler refuses any other global, so a crafted file
cannot run code on ``adapt --resume`` or ``eval --policy RUN_DIR``. A short file, a checksum
mismatch, a crafted pickle or any other unreadable file raises :class:`CheckpointError`, one line
naming the file. Checkpoints written before the header existed (a bare ``torch.save`` zip) are still
read, the same safe way, without a checksum.

Writing is atomic: the bytes go to ``checkpoint.pt.tmp``, are fsync'ed and renamed over the old
checkpoint, so a crash leaves either the old checkpoint or the new one, never half of one.
"""

from __future__ import annotations

import io
import os
import pickle
import struct
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import torch

MAGIC = b"USTCKPT1"
_HEAD = struct.Struct("<QI")  # payload length, crc32
_ZIP = b"PK\x03\x04"  # a bare torch.save file (before the header)


class CheckpointError(ValueError):
    """A checkpoint that cannot be read safely: truncated, corrupt, or holding non-plain objects."""


def path_in_run(path: str | Path | None, run_dir: str | Path) -> str | None:
    """``path`` as a run directory records it: relative to ``run_dir`` (so the directory can be
    moved together with what it points to, and read from any working directory)."""
    if path is None:
        return None
    return os.path.relpath(Path(path).absolute(), Path(run_dir).absolute())


def path_from_run(stored: str | None, run_dir: str | Path) -> Path | None:
    """The path a run directory recorded with :func:`path_in_run` (absolute ones as they are)."""
    if not stored:
        return None
    return Path(stored) if Path(stored).is_absolute() else Path(run_dir) / stored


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
    """Write :func:`plain` of ``obj`` to ``path`` with its header and checksum, atomically
    (temporary file, fsync, rename)."""
    path = Path(path)
    bio = io.BytesIO()
    torch.save(plain(obj), bio)
    payload = bio.getvalue()
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(MAGIC + _HEAD.pack(len(payload), zlib.crc32(payload)) + payload)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _payload(path: Path, raw: bytes) -> bytes:
    """The checked torch payload of the file bytes ``raw`` (``CheckpointError`` if damaged)."""
    if raw.startswith(_ZIP):
        return raw  # written before the header: no checksum to check
    if not raw.startswith(MAGIC):
        raise CheckpointError(f"{path}: not a unisteer checkpoint (bad magic)")
    start = len(MAGIC) + _HEAD.size
    if len(raw) < start:
        raise CheckpointError(f"{path}: truncated checkpoint ({len(raw)} bytes, header incomplete)")
    n, crc = _HEAD.unpack_from(raw, len(MAGIC))
    if len(raw) != start + n:
        raise CheckpointError(f"{path}: truncated or extended checkpoint ({len(raw)} bytes, the header "
                              f"says {start + n})")
    payload = raw[start:]
    if zlib.crc32(payload) != crc:
        raise CheckpointError(f"{path}: checksum mismatch (the checkpoint is corrupt)")
    return payload


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """The checkpoint at ``path``, checked against its checksum and read with
    ``weights_only=True`` (no code runs).

    Raises :class:`CheckpointError` (one line, naming the file) for a missing, truncated or corrupt
    file and for one that holds anything but plain data (e.g. a pickled object).
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint")
    payload = _payload(path, path.read_bytes())
    try:
        ck = torch.load(io.BytesIO(payload), weights_only=True, map_location="cpu")
    except (pickle.UnpicklingError, RuntimeError, EOFError, OSError, ValueError, KeyError, IndexError) as err:
        first = str(err).strip().splitlines()
        reason = next((line for line in first if "Unsupported global" in line), first[0] if first else "")
        reason = reason.strip().split(". ")[0] or type(err).__name__  # the first sentence
        raise CheckpointError(f"{path}: not a readable unisteer checkpoint ({reason[:200]})") from None
    if not isinstance(ck, dict) or "state" not in ck or "config" not in ck:
        raise CheckpointError(f"{path}: not a unisteer run checkpoint (no config/state)")
    return ck


def policy_fingerprint(policy: torch.nn.Module) -> str:
    """sha256 over every tensor of ``policy.state_dict()`` (bit-identical weights <=> same hash):
    what a checkpoint and ``summary.json`` (``policy_sha256_before``) name the base by."""
    from unisteer.policies.generator import state_fingerprint

    return state_fingerprint(policy)
