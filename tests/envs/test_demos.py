"""Demo store: append episode by episode, survive a crash, read back without unisteer."""

from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from unisteer.envs import demos
from unisteer.envs.demos import Episode, chunk_dataset, load_episodes, record_demos

TASK = "insert_square"  # the quickest expert


def test_record_append_and_read_back(tmp_path):
    store = record_demos(TASK, 2, tmp_path, seed=5, progress=False)
    assert [e["seed"] for e in store.episodes] == [5, 6]
    record_demos(TASK, 1, tmp_path, seed=5, progress=False)  # appends, continues the seed sequence
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert [e["seed"] for e in manifest["episodes"]] == [5, 6, 7]
    episodes = load_episodes(tmp_path)
    assert len(episodes) == 3 and all(e.meta["success"] for e in episodes)
    # readable with plain pyarrow, schema as documented
    table = pq.read_table(tmp_path / manifest["episodes"][0]["file"])
    assert table.column_names == ["step", "state", "action", "reward", "terminated", "truncated"]
    actions = np.stack(table.column("action").to_pylist())
    np.testing.assert_allclose(actions, episodes[0].actions)
    assert table.column("terminated").to_pylist()[-1] and table.column("reward").to_pylist()[-1] == 1.0
    # demonstrations come from the ID region, in demo conditions
    from unisteer.envs import TASKS

    assert all(TASKS[TASK].id_region.contains(e.meta["placement"]) for e in episodes)
    assert manifest["shift"] is False


def test_store_refuses_a_different_task(tmp_path):
    record_demos(TASK, 1, tmp_path, progress=False)
    with pytest.raises(ValueError, match="task"):
        record_demos("stack_blocks", 1, tmp_path, progress=False)


def test_crash_loses_only_the_episode_in_progress(tmp_path, monkeypatch):
    real = demos._rollout
    calls = {"n": 0}

    def crashing(env, expert, seed):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt("simulated crash mid-episode")
        return real(env, expert, seed)

    monkeypatch.setattr(demos, "_rollout", crashing)
    with pytest.raises(KeyboardInterrupt):
        record_demos(TASK, 5, tmp_path, progress=False)
    episodes = load_episodes(tmp_path)
    assert len(episodes) == 2
    assert not list(tmp_path.glob("*.tmp"))
    monkeypatch.setattr(demos, "_rollout", real)
    record_demos(TASK, 1, tmp_path, progress=False)
    assert len(load_episodes(tmp_path)) == 3


def test_image_store_round_trip(tmp_path):
    record_demos(TASK, 1, tmp_path, obs_mode="image", image_size=16, progress=False)
    (ep,) = load_episodes(tmp_path)
    assert ep.images["side"].shape == (len(ep), 16, 16, 3) and ep.images["side"].dtype == np.uint8
    assert ep.states.shape[1] == json.loads((tmp_path / "manifest.json").read_text())["state_dim"]


def test_chunk_dataset_pads_with_last_action():
    actions = np.arange(5 * 7, dtype=np.float32).reshape(5, 7)
    ep = Episode(states=np.zeros((5, 3), np.float32), actions=actions, rewards=np.zeros(5, np.float32))
    states, chunks = chunk_dataset([ep, ep], horizon=4)
    assert states.shape == (10, 3) and chunks.shape == (10, 4, 7) and chunks.dtype == np.float32
    np.testing.assert_array_equal(chunks[0], actions[0:4])
    np.testing.assert_array_equal(chunks[3], actions[[3, 4, 4, 4]])
    np.testing.assert_array_equal(chunks[4], actions[[4, 4, 4, 4]])
    np.testing.assert_array_equal(chunks[5], actions[0:4])


def test_speed_jitter_gives_each_demonstrator_its_own_pace(tmp_path):
    store = record_demos("pick_spoon", 3, tmp_path / "j", seed=0, speed_jitter=0.4, progress=False)
    speeds = [e["expert_speed"] for e in store.episodes]
    assert len(set(speeds)) == 3 and all(0.6 <= s <= 1.4 for s in speeds)
    again = record_demos("pick_spoon", 3, tmp_path / "k", seed=0, speed_jitter=0.4, progress=False)
    assert [e["expert_speed"] for e in again.episodes] == speeds  # seeded
    lengths = [len(e) for e in load_episodes(tmp_path / "j")]
    assert len(set(lengths)) > 1  # different paces give different trajectories
    with pytest.raises(ValueError):
        record_demos("pick_spoon", 1, tmp_path / "bad", speed_jitter=1.0, progress=False)


def _tiny_store(root, n=2, steps=5):
    store = demos.DemoStore(root, header={"task": TASK, "obs_mode": "state", "state_dim": 3})
    for i in range(n):
        rng = np.random.default_rng(i)
        store.append(Episode(states=rng.normal(size=(steps, 3)).astype(np.float32),
                             actions=rng.normal(size=(steps, 7)).astype(np.float32),
                             rewards=np.zeros(steps, np.float32), meta={"seed": i, "success": True}))
    return store


def _files(root):
    return {p.name: p.read_bytes() for p in root.iterdir()}


def test_damaged_store_names_file_and_offset_and_is_left_as_it_is(tmp_path, monkeypatch):
    monkeypatch.setattr(demos, "BLOCK_BYTES", 256)  # several blocks per tiny episode file
    _tiny_store(tmp_path)
    assert json.loads((tmp_path / "manifest.json").read_text())["format"] == "unisteer-demos/2"
    assert len(load_episodes(tmp_path)) == 2
    ep = tmp_path / "episode_000001.parquet"
    good = ep.read_bytes()
    ep.write_bytes(good[:600] + bytes([good[600] ^ 0xFF]) + good[601:])  # in block 2 (512..768)
    before = _files(tmp_path)
    for read in (load_episodes, lambda root: demos.DemoStore(root).verify()):  # verify: before an append
        with pytest.raises(demos.DemoStoreError, match=r"000001.parquet: corrupt bytes in 512\.\.768"):
            read(tmp_path)
    ep.write_bytes(good[:-7])
    cut = rf"{len(good) - 7} bytes but the manifest recorded {len(good)}"
    with pytest.raises(demos.DemoStoreError, match=cut):
        load_episodes(tmp_path)
    ep.write_bytes(good)
    manifest = tmp_path / "manifest.json"
    manifest.write_bytes(manifest.read_bytes().replace(b'"seed": 1', b'"seed": 9'))  # edited: checksum
    with pytest.raises(demos.DemoStoreError, match="manifest.json: checksum mismatch"):
        demos.DemoStore(tmp_path, header={"task": TASK})  # an append refuses it too
    manifest.write_bytes(b'{"format": "unisteer-demos/2", "task')
    with pytest.raises(demos.DemoStoreError, match="manifest.json: not valid JSON .*: byte 31"):
        load_episodes(tmp_path)
    assert _files(tmp_path).keys() == before.keys()  # nothing removed or added


def test_unlisted_episode_file_is_moved_aside_and_v1_store_still_reads(tmp_path):
    store = _tiny_store(tmp_path, n=1)
    orphan = tmp_path / "episode_000001.parquet"
    orphan.write_bytes(b"a crash before the manifest")
    _tiny_store(tmp_path, n=1)  # appends episode 1 over the unlisted file's name
    assert (tmp_path / "episode_000001.parquet.aside-1").read_bytes() == b"a crash before the manifest"
    assert len(load_episodes(tmp_path)) == 2
    legacy = {k: v for k, v in store.manifest.items() if k != "block_bytes"}  # the format before checksums
    legacy["format"] = "unisteer-demos/1"
    legacy["episodes"] = [{k: v for k, v in e.items() if k not in ("bytes", "block_crc32")}
                          for e in json.loads((tmp_path / "manifest.json").read_text())["episodes"]]
    (tmp_path / "manifest.json").write_text(json.dumps(legacy))
    assert [len(e) for e in load_episodes(tmp_path)] == [5, 5]
