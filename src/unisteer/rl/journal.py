"""Append-only on-disk journal of buffer rows (crash-safe growth of the demo buffer).

File layout (version 2): the 8-byte magic ``b"USTJRNL2"``, then records, each framed as

    b"\\xabREC"   4 bytes      record marker (lets a reader tell a torn tail from mid-file damage)
    length       8 bytes LE   payload length
    crc32        4 bytes LE   zlib.crc32 of the payload
    payload      length bytes

Record 0 is a UTF-8 JSON header (the buffer's field layout); every further record is an
uncompressed ``.npz`` of one ``add_rows`` call (flat field names, leading dimension N). Version 1
files (magic ``b"USTJRNL1"``: an 8-byte length and the payload, no marker, no checksum) are still
read, and appended to in their own format.

Each append is flushed (and fsync'ed if asked), so a crash can tear at most the last record.
:func:`scan_journal` tells the two kinds of damage apart: a bad record followed by no valid record
is a *torn tail*; a bad record followed by valid ones is *corruption* and raises
:class:`JournalError` naming the file and the byte offset. Nothing here ever cuts a file in place:
a torn tail, or the records a resume rewinds, are first copied to a side file
(``<name>.torn-<i>``, ``<name>.aside-<i>``, fsync'ed), then the journal is atomically replaced by
its intact prefix.
"""

from __future__ import annotations

import io
import json
import os
import struct
import sys
import zlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from unisteer.files import (
    corrupt_message,
    move_tail_aside,
    scan_frames,
    side_path,
    write_atomic,
    write_synced,
)

MAGIC_V1 = b"USTJRNL1"
MAGIC = b"USTJRNL2"
MARK = b"\xabREC"
_LEN = struct.Struct("<Q")
_HEAD = struct.Struct("<4sQI")  # marker, length, crc32


class JournalError(RuntimeError):
    """The journal is malformed, corrupt, torn, or belongs to a buffer with another layout."""


def _frame(payload: bytes, version: int = 2) -> bytes:
    if version == 1:
        return _LEN.pack(len(payload)) + payload
    return _HEAD.pack(MARK, len(payload), zlib.crc32(payload)) + payload


def _frame_at(raw: bytes, pos: int, version: int) -> int | None:
    """End offset of a valid record starting at ``pos``, or ``None``."""
    if version == 1:
        if pos + _LEN.size > len(raw):
            return None
        (n,) = _LEN.unpack_from(raw, pos)
        end = pos + _LEN.size + n
        return end if end <= len(raw) else None
    if pos + _HEAD.size > len(raw):
        return None
    mark, n, crc = _HEAD.unpack_from(raw, pos)
    end = pos + _HEAD.size + n
    if mark != MARK or end > len(raw) or zlib.crc32(raw[pos + _HEAD.size : end]) != crc:
        return None
    return end


def _payload(raw: bytes, start: int, end: int, version: int) -> bytes:
    return raw[start + (_LEN.size if version == 1 else _HEAD.size) : end]


def _rows(record: Mapping[str, np.ndarray]) -> int:
    return len(next(iter(record.values()))) if record else 0


@dataclass
class JournalScan:
    """What :func:`scan_journal` found. ``starts[i]`` / ``ends[i]``: byte range of data record
    ``i``; ``torn``: offset where a torn tail starts (``None`` if the file ends cleanly)."""

    path: Path
    raw: bytes
    version: int
    header: dict[str, Any]
    header_end: int
    records: list[dict[str, np.ndarray]] = field(default_factory=list)
    starts: list[int] = field(default_factory=list)
    ends: list[int] = field(default_factory=list)
    torn: int | None = None

    @property
    def rows(self) -> int:
        return sum(_rows(r) for r in self.records)


def scan_journal(path: str | Path) -> JournalScan:
    """Read and check every record of the journal at ``path`` (the file is not modified).

    Raises :class:`JournalError` for a bad magic, a missing or unreadable header, and for
    corruption in the middle (a bad record followed by valid ones), with the byte offset.
    """
    path = Path(path)
    raw = path.read_bytes()
    if raw.startswith(MAGIC):
        version = 2
    elif raw.startswith(MAGIC_V1):
        version = 1
    else:
        raise JournalError(f"{path} is not a unisteer journal (bad magic)")
    spans, torn, later = scan_frames(
        raw, len(MAGIC), lambda r, pos: _frame_at(r, pos, version), MARK if version == 2 else None
    )
    if later is not None:
        raise JournalError(corrupt_message(path, torn, later))
    if not spans:
        raise JournalError(f"{path} has no header record")
    try:
        header = json.loads(_payload(raw, *spans[0], version).decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise JournalError(f"{path}: unreadable header record at byte {len(MAGIC)}: {err}") from None
    scan = JournalScan(path, raw, version, header, spans[0][1], torn=torn)
    for start, end in spans[1:]:
        try:
            with np.load(io.BytesIO(_payload(raw, start, end, version)), allow_pickle=False) as f:
                scan.records.append({k: f[k] for k in f.files})
        except (ValueError, OSError, EOFError) as err:  # a checksum-valid v2 record never gets here
            raise JournalError(f"{path}: unreadable record at byte {start}: {err}") from None
        scan.starts.append(start)
        scan.ends.append(end)
    return scan


@dataclass
class JournalRewind:
    """What :func:`rewind_journal` moved aside: ``records`` (decoded) into ``aside``, and
    ``torn_bytes`` of a torn tail into ``torn``."""

    records: list[dict[str, np.ndarray]] = field(default_factory=list)
    aside: Path | None = None
    torn: Path | None = None
    torn_bytes: int = 0


def rewind_journal(path: str | Path, keep_rows: int) -> JournalRewind:
    """Keep the first ``keep_rows`` rows of the journal at ``path`` and move the rest aside.

    The complete records after them go to ``<name>.aside-<i>`` (itself a journal with the same
    header), a torn tail to ``<name>.torn-<i>``; both are written and fsync'ed before the journal is
    atomically replaced by its prefix, so a crash at any point loses nothing. Raises
    :class:`JournalError` if the journal holds fewer rows than ``keep_rows`` or ``keep_rows`` falls
    inside a record.
    """
    path = Path(path)
    scan = scan_journal(path)
    k, rows = 0, 0
    while k < len(scan.records) and rows < keep_rows:
        rows += _rows(scan.records[k])
        k += 1
    if rows != keep_rows:
        raise JournalError(
            f"{path} holds {scan.rows} rows but the checkpoint counted {keep_rows} (at a record boundary)"
        )
    keep_end = scan.ends[k - 1] if k else scan.header_end
    out = JournalRewind(records=scan.records[k:])
    raw = scan.raw
    if scan.torn is not None:  # the torn tail first, to its own side file
        out.torn, out.torn_bytes = move_tail_aside(path, raw, scan.torn, "torn"), len(raw) - scan.torn
        raw = raw[: scan.torn]
    if out.records:
        out.aside = side_path(path, "aside")
        magic = MAGIC if scan.version == 2 else MAGIC_V1
        head = raw[len(magic) : scan.header_end]
        write_synced(out.aside, magic + head + raw[scan.starts[k] : scan.ends[-1]])
    if keep_end < len(raw):
        write_atomic(path, raw[:keep_end])  # the records past it are in the aside file
    return out


class Journal:
    """Writer. Creates ``path`` with ``header``, or appends to an existing journal whose header matches.

    ``on_append``, if set, is called with every appended record (e.g. to compare a replayed round
    with the records a resume set aside).
    """

    def __init__(self, path: str | Path, header: Mapping[str, Any], *, fsync: bool = False) -> None:
        self.path = Path(path)
        self.fsync = fsync
        self.on_append: Callable[[Mapping[str, np.ndarray]], None] | None = None
        if self.path.exists() and self.path.stat().st_size > 0:
            scan = scan_journal(self.path)
            if scan.torn is not None:
                raise JournalError(
                    f"{self.path}: torn final record at byte {scan.torn}; read it with repair=True"
                )
            if scan.header != dict(header):
                raise JournalError(f"{self.path} was written for another buffer layout: {scan.header}")
            self.version = scan.version
            self._f = open(self.path, "ab")  # noqa: SIM115 -- kept open for the buffer's lifetime
        else:
            self.version = 2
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
        self._f.write(_frame(bio.getvalue(), self.version))
        self._flush()
        if self.on_append is not None:
            self.on_append(rows)

    def close(self) -> None:
        self._f.close()


def read_journal(
    path: str | Path, *, repair: bool = False
) -> tuple[dict[str, Any], list[dict[str, np.ndarray]], int]:
    """``(header, records, torn_bytes)`` of the journal at ``path``.

    A torn final record raises :class:`JournalError`; with ``repair=True`` it is moved aside to
    ``<name>.torn-<i>`` (the journal is then atomically replaced by its intact prefix, never cut in
    place), a one-line message goes to stderr, and its size is returned. Corruption in the middle
    always raises, naming the byte offset.
    """
    path = Path(path)
    scan = scan_journal(path)
    dropped = 0
    if scan.torn is not None:
        dropped = len(scan.raw) - scan.torn
        if not repair:
            raise JournalError(f"{path}: torn final record ({dropped} bytes at byte {scan.torn}); "
                               "pass repair=True to move it aside")
        side = move_tail_aside(path, scan.raw, scan.torn, "torn")
        print(f"{path}: torn final record ({dropped} bytes) moved aside to {side.name}", file=sys.stderr)
    return scan.header, scan.records, dropped
