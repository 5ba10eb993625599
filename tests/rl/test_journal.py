"""The journal fails loudly and never destroys data: torn tails are moved aside, mid-file damage
stops with the byte offset, a rewind moves records to a side file."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from unisteer.rl.journal import MAGIC_V1, Journal, JournalError, read_journal, rewind_journal, scan_journal

HEADER = {"kind": "test"}


def _write(path, n):
    j = Journal(path, HEADER)
    for i in range(n):
        j.append({"x": np.full((1, 3), i, np.float32)})
    j.close()
    return path.read_bytes()


def test_round_trip_with_checksums(tmp_path):
    _write(tmp_path / "j", 4)
    header, records, dropped = read_journal(tmp_path / "j")
    assert header == HEADER and dropped == 0
    assert [int(r["x"][0, 0]) for r in records] == [0, 1, 2, 3]


def test_a_torn_tail_is_moved_aside_not_cut(tmp_path, capsys):
    path = tmp_path / "j"
    raw = _write(path, 3)
    path.write_bytes(raw[:-5])  # a crash 5 bytes before the end of the last record
    with pytest.raises(JournalError, match="torn"):
        read_journal(path)
    assert path.read_bytes() == raw[:-5]  # refusing leaves the file alone
    _, records, dropped = read_journal(path, repair=True)
    side = tmp_path / "j.torn-1"
    assert len(records) == 2 and dropped == side.stat().st_size
    assert path.read_bytes() + side.read_bytes() == raw[:-5]  # every byte is still on disk
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "j.torn-1" in err


def test_damage_in_the_middle_stops_with_the_offset_and_leaves_the_file(tmp_path):
    path = tmp_path / "j"
    raw = bytearray(_write(path, 6))
    start = scan_journal(path).starts[2]
    raw[start + 20 : start + 40] = np.random.default_rng(0).integers(0, 256, 20, dtype=np.uint8).tobytes()
    path.write_bytes(bytes(raw))
    for call in (lambda: read_journal(path, repair=True), lambda: rewind_journal(path, 2),
                 lambda: Journal(path, HEADER)):
        with pytest.raises(JournalError, match=f"corrupt record at byte {start}") as err:
            call()
        assert str(path) in str(err.value) and "\n" not in str(err.value)
    assert path.read_bytes() == bytes(raw)


def test_rewind_moves_later_records_to_a_side_journal(tmp_path):
    path = tmp_path / "j"
    raw = _write(path, 5)
    rw = rewind_journal(path, 2)
    assert [int(r["x"][0, 0]) for r in rw.records] == [2, 3, 4] and rw.aside == tmp_path / "j.aside-1"
    assert [int(r["x"][0, 0]) for r in read_journal(path)[1]] == [0, 1]
    assert [int(r["x"][0, 0]) for r in read_journal(rw.aside)[1]] == [2, 3, 4]
    assert len(path.read_bytes()) + len(rw.aside.read_bytes()) - raw.index(b"\xabREC", 9) == len(raw)
    with pytest.raises(JournalError, match="checkpoint counted 3"):
        rewind_journal(path, 3)
    assert rewind_journal(path, 2).aside is None  # nothing past the checkpoint: nothing moved


def test_version_1_journals_are_still_read_and_appended(tmp_path):
    import io
    import json

    path = tmp_path / "old"
    bio = io.BytesIO()
    np.savez(bio, x=np.zeros((1, 3), np.float32))
    frame = lambda b: struct.pack("<Q", len(b)) + b  # noqa: E731
    path.write_bytes(MAGIC_V1 + frame(json.dumps(HEADER).encode()) + frame(bio.getvalue()))
    j = Journal(path, HEADER)
    j.append({"x": np.ones((1, 3), np.float32)})
    j.close()
    assert scan_journal(path).version == 1 and len(read_journal(path)[1]) == 2
