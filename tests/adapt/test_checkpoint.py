"""Run checkpoints hold plain data only and are read without executing code."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from unisteer.adapt.agents import load_run_agent
from unisteer.adapt.checkpoint import CheckpointError, load_checkpoint, plain, save_checkpoint


class _Payload:
    """Unpickling this would create ``marker`` (a harmless stand-in for arbitrary code)."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def test_plain_turns_numpy_into_tensors_and_numbers():
    out = plain({"a": np.arange(3), "b": [np.float32(1.5), (np.int64(2), "x")], "c": None})
    assert isinstance(out["a"], torch.Tensor) and out["a"].tolist() == [0, 1, 2]
    assert out["b"] == [1.5, (2, "x")] and type(out["b"][0]) is float
    assert out["c"] is None


def test_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    obj = {"config": {"x": 1}, "state": {"round": 2}, "rng": rng.bit_generator.state, "t": torch.ones(2)}
    save_checkpoint(obj, tmp_path / "c.pt")
    ck = load_checkpoint(tmp_path / "c.pt")
    restored = np.random.default_rng()
    restored.bit_generator.state = ck["rng"]
    assert restored.random() == rng.random()
    assert not (tmp_path / "c.pt.tmp").exists()


def test_a_crafted_pickle_is_refused_without_running_it(tmp_path):
    marker = tmp_path / "pwned"
    path = tmp_path / "checkpoint.pt"
    torch.save({"config": {}, "state": {}, "agent": _Payload(marker)}, path)
    with pytest.raises(CheckpointError) as err:
        load_checkpoint(path)
    assert not marker.exists()
    msg = str(err.value)
    assert str(path) in msg and "\n" not in msg


def test_eval_of_a_run_dir_with_a_crafted_checkpoint_is_refused(tmp_path):
    marker = tmp_path / "pwned"
    torch.save({"config": {}, "state": {}, "x": _Payload(marker)}, tmp_path / "checkpoint.pt")
    with pytest.raises(CheckpointError, match="checkpoint.pt"):
        load_run_agent(tmp_path)
    assert not marker.exists()


@pytest.mark.parametrize("damage", ["half", "garbage", "empty"])
def test_a_damaged_checkpoint_names_the_file(tmp_path, damage):
    path = tmp_path / "checkpoint.pt"
    save_checkpoint({"config": {}, "state": {}, "w": torch.randn(1000)}, path)
    raw = path.read_bytes()
    path.write_bytes({"half": raw[: len(raw) // 2], "garbage": b"\x00garbage" * 50, "empty": b""}[damage])
    with pytest.raises(CheckpointError) as err:
        load_checkpoint(path)
    assert str(path) in str(err.value) and "\n" not in str(err.value)


def _framed(payload: bytes) -> bytes:
    import struct
    import zlib

    from unisteer.adapt.checkpoint import MAGIC

    return MAGIC + struct.pack("<QI", len(payload), zlib.crc32(payload)) + payload


def test_a_crafted_pickle_with_a_valid_header_and_checksum_is_refused(tmp_path):
    import io

    marker = tmp_path / "pwned"
    bio = io.BytesIO()
    torch.save({"config": {}, "state": {}, "agent": _Payload(marker)}, bio)
    path = tmp_path / "checkpoint.pt"
    path.write_bytes(_framed(bio.getvalue()))
    with pytest.raises(CheckpointError, match="Unsupported global"):
        load_checkpoint(path)
    assert not marker.exists()


def test_one_flipped_byte_is_a_checksum_mismatch_and_the_file_is_kept(tmp_path):
    path = tmp_path / "checkpoint.pt"
    save_checkpoint({"config": {}, "state": {}, "w": torch.randn(1000)}, path)
    raw = bytearray(path.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    path.write_bytes(bytes(raw))
    with pytest.raises(CheckpointError, match="checksum mismatch"):
        load_checkpoint(path)
    assert path.read_bytes() == bytes(raw)


def test_a_checkpoint_without_the_header_is_still_read(tmp_path):
    path = tmp_path / "checkpoint.pt"
    torch.save({"config": {"x": 1}, "state": {"round": 3}}, path)  # the format before the header
    assert load_checkpoint(path)["state"] == {"round": 3}
