"""Replay / demo buffers: wraparound, seeded sampling, validation, snapshots and the journal."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tests.rl.helpers import NOISE_SHAPE, OBS_DIM, fill_random
from unisteer.rl import DemoBuffer, JournalError, ReplayBuffer

SPEC = {"state": ((OBS_DIM,), np.float32)}


def add_numbered(buf: ReplayBuffer, i: int, **extra) -> None:
    buf.add({"state": np.full(OBS_DIM, i)}, np.full(NOISE_SHAPE, i / 10), float(i),
            {"state": np.full(OBS_DIM, -i)}, terminated=i % 2 == 0, truncated=i % 3 == 0, **extra)


def test_wraparound_keeps_the_newest_rows() -> None:
    buf = ReplayBuffer(5, SPEC, NOISE_SHAPE)
    for i in range(7):
        add_numbered(buf, i)
    assert len(buf) == 5 and buf.ptr == 2 and buf.num_added == 7
    assert sorted(buf.data["reward"].tolist()) == [2.0, 3.0, 4.0, 5.0, 6.0]
    assert buf.data["reward"][:2].tolist() == [5.0, 6.0]  # overwrote the two oldest slots
    batch = buf.sample(100)
    r = batch["reward"]
    assert set(r.tolist()) <= {2.0, 3.0, 4.0, 5.0, 6.0}
    torch.testing.assert_close(batch["obs"]["state"][:, 0], r)  # rows stay aligned across fields
    torch.testing.assert_close(batch["next_obs"]["state"][:, 0], -r)
    torch.testing.assert_close(batch["terminated"], (r % 2 == 0).float())
    assert batch["z"].shape == (100, *NOISE_SHAPE) and batch["truncated"].dtype == torch.float32


def test_seeded_sampling_is_reproducible() -> None:
    a, b, c = (ReplayBuffer(100, SPEC, NOISE_SHAPE, seed=s) for s in (1, 1, 2))
    for buf in (a, b, c):
        fill_random(buf, 50)
    sa, sb, sc = a.sample(16), b.sample(16), c.sample(16)
    torch.testing.assert_close(sa["reward"], sb["reward"])
    assert not torch.equal(sa["reward"], sc["reward"])


def test_add_validates_keys_shapes_and_values() -> None:
    buf = ReplayBuffer(10, SPEC, NOISE_SHAPE)
    with pytest.raises(KeyError, match="state"):
        buf.add({}, np.zeros(NOISE_SHAPE), 0.0, {"state": np.zeros(OBS_DIM)},
                terminated=False, truncated=False)
    with pytest.raises(ValueError, match="shape"):
        buf.add({"state": np.zeros(3)}, np.zeros(NOISE_SHAPE), 0.0, {"state": np.zeros(3)},
                terminated=False, truncated=False)
    with pytest.raises(ValueError, match="NaN"):
        buf.add({"state": np.zeros(OBS_DIM)}, np.full(NOISE_SHAPE, np.nan), 0.0, {"state": np.zeros(OBS_DIM)},
                terminated=False, truncated=False)
    with pytest.raises(RuntimeError):
        buf.sample(4)


def test_snapshot_round_trip_continues_sampling_identically(tmp_path) -> None:
    buf = DemoBuffer(20, SPEC, NOISE_SHAPE, seed=3)
    for i in range(25):
        add_numbered(buf, i, action_h=np.full(NOISE_SHAPE, i), inversion_error=1e-6 * i)
    buf.sample(8)
    buf.save(tmp_path / "demo.npz")
    loaded = DemoBuffer.load(tmp_path / "demo.npz")
    assert isinstance(loaded, DemoBuffer) and len(loaded) == 20 and loaded.ptr == buf.ptr
    assert isinstance(ReplayBuffer.load(tmp_path / "demo.npz"), DemoBuffer)  # the saved kind wins
    x, y = buf.sample(8), loaded.sample(8)
    for k in ("reward", "z", "action_h", "inversion_error", "terminated"):
        torch.testing.assert_close(x[k], y[k])
    torch.testing.assert_close(x["obs"]["state"], y["obs"]["state"])


def test_demo_journal_round_trip_append_and_torn_tail(tmp_path) -> None:
    path = tmp_path / "demo.journal"
    buf = DemoBuffer(100, SPEC, NOISE_SHAPE, journal=path)
    for i in range(3):
        add_numbered(buf, i, action_h=np.full(NOISE_SHAPE, i), inversion_error=0.1 * i)
    buf.journal.close()

    rebuilt = DemoBuffer.from_journal(path, capacity=100)
    assert len(rebuilt) == 3
    np.testing.assert_array_equal(rebuilt.data["action_h"][:3], buf.data["action_h"][:3])
    np.testing.assert_allclose(rebuilt.data["inversion_error"][:3], [0.0, 0.1, 0.2], rtol=1e-6)
    add_numbered(rebuilt, 3, action_h=np.full(NOISE_SHAPE, 3), inversion_error=0.3)  # keeps journaling
    rebuilt.journal.close()
    assert len(DemoBuffer.from_journal(path, capacity=100, resume=False)) == 4

    with open(path, "ab") as f:  # a crash in the middle of a record
        f.write(b"\x40\x00\x00\x00\x00\x00\x00\x00partial")
    with pytest.raises(JournalError, match="torn"):
        DemoBuffer.from_journal(path, capacity=100, resume=False)
    repaired = DemoBuffer.from_journal(path, capacity=100, resume=False, repair=True)
    assert len(repaired) == 4 and repaired.journal_dropped_bytes == 15

    other = tmp_path / "other.journal"
    ReplayBuffer(10, SPEC, NOISE_SHAPE, journal=other).journal.close()
    with pytest.raises(JournalError, match="layout"):
        DemoBuffer(10, SPEC, NOISE_SHAPE, journal=other)


def test_demo_buffer_requires_its_extra_fields() -> None:
    buf = DemoBuffer(10, SPEC, NOISE_SHAPE)
    with pytest.raises(KeyError, match="action_h"):
        add_numbered(buf, 0)
    add_numbered(buf, 1, action_h=np.zeros(NOISE_SHAPE), inversion_error=0.0)
    assert buf.sample(2)["action_h"].shape == (2, *NOISE_SHAPE)


def test_sample_mixed_draws_the_stated_share_from_each_buffer():
    from unisteer.rl import ReplayBuffer, sample_mixed

    spec = {"state": ((3,), np.float32)}

    def buffer(reward: float, n: int, seed: int) -> ReplayBuffer:
        buf = ReplayBuffer(100, spec, (1, 7), seed=seed)
        for _ in range(n):
            obs = {"state": np.zeros(3, np.float32)}
            buf.add(obs, np.zeros((1, 7), np.float32), reward, obs, terminated=False, truncated=False)
        return buf

    online, offline, empty = buffer(0.0, 20, 0), buffer(1.0, 5, 1), buffer(1.0, 0, 2)
    batch = sample_mixed(online, offline, 64, 0.5)
    assert batch["z"].shape == (64, 1, 7) and batch["obs"]["state"].shape == (64, 3)
    assert int(batch["reward"].sum()) == 32  # exactly half from the offline buffer
    assert int(sample_mixed(online, offline, 10, 0.25)["reward"].sum()) == 2  # round(2.5) -> 2
    assert float(sample_mixed(online, empty, 64, 0.5)["reward"].sum()) == 0.0  # empty: all online
    assert float(sample_mixed(online, offline, 8, 1.0)["reward"].sum()) == 8.0
    with pytest.raises(ValueError, match="offline_fraction"):
        sample_mixed(online, offline, 8, 1.5)
