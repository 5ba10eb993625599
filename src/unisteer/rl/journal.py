"""Append-only on-disk journal of buffer rows (crash-safe growth of the demo buffer).

File layout: the 8-byte magic ``b"USTJRNL1"``, then records, each an 8-byte little-endian payload
length followed by the payload. Record 0 is a UTF-8 JSON header (the buffer's field layout);
every further record is an uncompressed ``.npz`` of one ``add_rows`` call (flat field names,
leading dimension N). Each append is flushed (and fsync'ed if asked), so at most the last record
can be torn by a crash; :func:`read_journal` detects that and raises unless ``repair=True``.
"""

from __future__ import annotations

import io
import json
import os
import struct
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

MAGIC = b"USTJRNL1"
_LEN = struct.Struct("<Q")


class JournalError(RuntimeError):
    """The journal is malformed, torn, or belongs to a buffer with another layout."""


def _frame(payload: bytes) -> bytes:
    return _LEN.pack(len(payload)) + payload


class Journal:
    """Writer. Creates ``path`` with ``header``, or appends to an existing journal whose header matches."""

    def __init__(self, path: str | Path, header: Mapping[str, Any], *, fsync: bool = False) -> None:
        self.path = Path(path)
        self.fsync = fsync
        if self.path.exists() and self.path.stat().st_size > 0:
            existing, _, _ = read_journal(self.path)
            if existing != dict(header):
                raise JournalError(f"{self.path} was written for another buffer layout: {existing}")
            self._f = open(self.path, "ab")  # noqa: SIM115 -- kept open for the buffer's lifetime
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._f = open(self.path, "wb")  # noqa: SIM115
            self._f.write(MAGIC + _frame(json.dumps(dict(header), sort_keys=True).encode()))
            self._flush()

    def _flush(self) -> None:
        self._f.flush()
        if self.fsync:
            os.fsync(self._f.fileno())

    def append(self, rows: Mapping[str, np.ndarray]) -> None:
        """Append one record holding ``rows`` (flat field name -> ``(N, ...)`` array)."""
        bio = io.BytesIO()
        np.savez(bio, **rows)
        self._f.write(_frame(bio.getvalue()))
        self._flush()

    def close(self) -> None:
        self._f.close()


def read_journal(
    path: str | Path, *, repair: bool = False
) -> tuple[dict[str, Any], list[dict[str, np.ndarray]], int]:
    """``(header, records, dropped_bytes)`` of the journal at ``path``.

    A torn final record raises :class:`JournalError`; with ``repair=True`` the file is truncated to
    the last complete record and the number of dropped bytes is returned instead.
    """
    path = Path(path)
    raw = path.read_bytes()
    if not raw.startswith(MAGIC):
        raise JournalError(f"{path} is not a unisteer journal (bad magic)")
    pos = len(MAGIC)
    payloads: list[bytes] = []
    good_end = pos
    while pos < len(raw):
        if pos + _LEN.size > len(raw):
            break
        (n,) = _LEN.unpack_from(raw, pos)
        if pos + _LEN.size + n > len(raw):
            break
        payloads.append(raw[pos + _LEN.size : pos + _LEN.size + n])
        pos += _LEN.size + n
        good_end = pos
    dropped = len(raw) - good_end
    if dropped:
        if not repair:
            raise JournalError(f"{path}: torn final record ({dropped} bytes); pass repair=True to drop it")
        with open(path, "r+b") as f:
            f.truncate(good_end)
    if not payloads:
        raise JournalError(f"{path} has no header record")
    header = json.loads(payloads[0].decode())
    records = []
    for p in payloads[1:]:
        with np.load(io.BytesIO(p), allow_pickle=False) as f:
            records.append({k: f[k] for k in f.files})
    return header, records, dropped
