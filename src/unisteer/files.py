"""Crash-safe files: atomic writes, side files, checksummed JSON and scans of framed records.

Every on-disk format of unisteer (the demo buffer's journal, ``checkpoint.pt``, a run's
``config.json`` and ``metrics.jsonl``, the demonstration store) is written with these, so the rules
live in one place:

* a file is only appended to, or replaced atomically (:func:`write_atomic`: a temporary file in the
  same directory, fsync'ed, renamed over the old one); nothing is ever cut in place;
* bytes that must leave a file (a torn final record, the records a resume rewinds) are first copied
  to a side file ``<name>.<kind>-<i>`` (fsync'ed), then the file is atomically replaced by the
  prefix it keeps (:func:`move_tail_aside`);
* a JSON object is sealed with ``"crc32"``: zlib.crc32 of its canonical form (UTF-8, sorted keys,
  no spaces) without that key (:func:`seal` / :func:`unseal`), so it stays plain JSON for any reader
  and its layout (indentation, key order) may change without breaking the check;
* :func:`scan_frames` walks a file of framed records and tells a *torn tail* (a bad record that no
  valid record follows: what a crash inside an append leaves) from *corruption* (a bad record
  followed by a valid one), for which :func:`corrupt_message` names the byte offset.

This module imports nothing from the package (floor 0), so every layer may use it.
"""

from __future__ import annotations

import json
import os
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

CRC_KEY = "crc32"

FrameEnd = Callable[[bytes, int], "int | None"]
"""``frame_end(raw, pos)``: end offset of the valid record that starts at ``pos``, or ``None``."""


# ---------------------------------------------------------------- writing
def write_synced(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` (created or replaced) and fsync it."""
    with open(path, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def write_atomic(path: str | Path, data: bytes | str) -> None:
    """Replace ``path`` by ``data`` (``str``: UTF-8) atomically: ``<name>.tmp`` in the same
    directory, fsync'ed, renamed over ``path``. A crash leaves the old file or the new one."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        write_synced(tmp, data.encode() if isinstance(data, str) else data)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def side_path(path: Path, kind: str) -> Path:
    """The first free ``<name>.<kind>-<i>`` beside ``path`` (``i`` = 1, 2, ...)."""
    i = 1
    while (p := path.with_name(f"{path.name}.{kind}-{i}")).exists():
        i += 1
    return p


def move_tail_aside(path: Path, raw: bytes, offset: int, kind: str) -> Path:
    """Copy ``raw[offset:]`` (the bytes of ``path``) to a new side file ``<name>.<kind>-<i>``
    (fsync'ed), then atomically replace ``path`` by ``raw[:offset]``; returns the side file."""
    side = side_path(path, kind)
    write_synced(side, raw[offset:])
    write_atomic(path, raw[:offset])
    return side


# ---------------------------------------------------------------- checksummed JSON
def json_crc(obj: dict[str, Any]) -> int:
    """zlib.crc32 of the canonical JSON form of ``obj`` without its ``crc32`` key."""
    body = {k: v for k, v in obj.items() if k != CRC_KEY}
    return zlib.crc32(json.dumps(body, sort_keys=True, separators=(",", ":"), ensure_ascii=False).encode())


def seal(obj: dict[str, Any]) -> dict[str, Any]:
    """``obj`` with ``"crc32"`` (its :func:`json_crc`) as the last key."""
    body = {k: v for k, v in obj.items() if k != CRC_KEY}
    return {**body, CRC_KEY: json_crc(body)}


def unseal(obj: Any) -> dict[str, Any] | None:
    """The JSON object ``obj`` without its ``crc32`` key if that checksum matches; ``None`` if
    ``obj`` is not an object, has no checksum or a wrong one."""
    if not isinstance(obj, dict) or not isinstance(obj.get(CRC_KEY), int) or json_crc(obj) != obj[CRC_KEY]:
        return None
    return {k: v for k, v in obj.items() if k != CRC_KEY}


def parse_json(path: Path, raw: bytes) -> Any:
    """``raw`` (the bytes of ``path``) parsed as UTF-8 JSON; ``ValueError`` with a one-line message
    naming the file and the byte offset where it stops being valid (the file is not touched)."""
    try:
        text = raw.decode()
    except UnicodeDecodeError as err:
        raise ValueError(f"{path}: not UTF-8 text (byte {err.start}); the file was left as it is") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as err:
        at = len(text[: err.pos].encode())
        msg = f"{path}: not valid JSON ({err.msg}: byte {at}); the file was left as it is"
        raise ValueError(msg) from None


# ---------------------------------------------------------------- framed records
def next_frame(
    raw: bytes, pos: int, frame_end: FrameEnd, marker: bytes, *, after: bool = False
) -> int | None:
    """Start of the first valid record at or past ``pos`` whose frame begins at an occurrence of
    ``marker`` (``after=True``: just after one, e.g. the newline ending the line before), or ``None``."""
    while (hit := raw.find(marker, pos)) != -1:
        start = hit + len(marker) if after else hit
        if start < len(raw) and frame_end(raw, start) is not None:
            return start
        pos = hit + 1
    return None


def scan_frames(
    raw: bytes, pos: int, frame_end: FrameEnd, marker: bytes | None = None, *, after: bool = False
) -> tuple[list[tuple[int, int]], int | None, int | None]:
    """Walk the records of ``raw`` from ``pos``.

    Returns ``(spans, bad, later)``: ``spans`` the ``(start, end)`` byte ranges of the valid
    records before the first bad one; ``bad`` the offset of that bad record (``None``: the file
    ends cleanly); ``later`` the start of a valid record after it, found by resynchronising on
    ``marker`` (see :func:`next_frame`; without a marker none is searched). ``bad`` with ``later``
    ``None`` is a torn tail; with ``later`` set it is corruption in the middle.
    """
    spans: list[tuple[int, int]] = []
    while pos < len(raw):
        end = frame_end(raw, pos)
        if end is None:
            later = next_frame(raw, pos + 1, frame_end, marker, after=after) if marker else None
            return spans, pos, later
        spans.append((pos, end))
        pos = end
    return spans, None, None


def corrupt_message(path: Path, bad: int, later: int) -> str:
    """The one-line message for corruption in the middle of ``path``."""
    return (f"{path}: corrupt record at byte {bad} (valid records follow at byte {later}); "
            "the file was left as it is")
