"""``unisteer export --format lerobot``: a tiny run directory, built here as the loop builds one
(a frozen policy, its replay ring, intervention buffer and demo journal in ``checkpoint.pt`` /
``demo_buffer.journal``), exported and read back from the parquet / mp4 / meta files."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
import torch

from unisteer.adapt.checkpoint import load_checkpoint, path_in_run, policy_fingerprint, save_checkpoint
from unisteer.adapt.config import AdaptConfig
from unisteer.adapt.learner import actor_obs_spec, steered_policy
from unisteer.cli import main
from unisteer.data import Feature, Frames, check_dataset, export_lerobot, read_dataset, write_dataset
from unisteer.policies import FlowMatchingPolicy, FlowMatchingPolicyConfig
from unisteer.rl.buffer import DemoBuffer, ReplayBuffer

EXEC, H, A, S = 8, 16, 7, 32


def _policy(*, images: bool) -> FlowMatchingPolicy:
    cfg = FlowMatchingPolicyConfig(
        state_dim=7 if images else 9,
        cond_dim=16,
        encoder_hidden=(16,),
        velocity_hidden=(32,),
        time_embed_dim=8,
        use_images=images,
        image_size=S,
        cnn_features=(4, 4, 4, 4),
        cnn_strides=(2, 2, 2, 2),
        image_latent_dim=8,
    )
    p = FlowMatchingPolicy(cfg, seed=0)
    g = torch.Generator().manual_seed(0)
    p.state_normalizer.set_stats(
        torch.randn(cfg.state_dim, generator=g), 0.5 + torch.rand(cfg.state_dim, generator=g)
    )
    p.action_normalizer.set_stats(torch.randn(A, generator=g) * 0.1, 0.05 + torch.rand(A, generator=g) * 0.1)
    return p


def _make_run(
    root: Path,
    *,
    images: bool = False,
    episodes=(3, 4),
    takeovers=((0, 1), (1, 1), (1, 2)),
    capacity: int = 100,
    late: bool = False,
    actor_obs: str = "cnn",
):
    """A run directory with ``episodes`` chunks per episode; ``takeovers``: (episode, chunk) the
    human corrected; ``late``: a takeover's RL rows are added after the next policy chunk's, as
    the asynchronous learner adds them. Returns the run dir and the truth per chunk, in order."""
    policy = _policy(images=images)
    policy.save(root / "policy")
    extra = {"obs_mode": "image", "actor_obs": actor_obs} if images else {}
    cfg = AdaptConfig(execute_steps=EXEC, **extra)
    st = steered_policy(cfg, policy)
    spec = actor_obs_spec(st)
    run = root / "run"
    run.mkdir()
    rl = ReplayBuffer(capacity, spec, st.actor_noise_shape, seed=0)
    itv = ReplayBuffer(capacity, spec, st.actor_noise_shape, seed=2)
    demo = DemoBuffer(
        100, spec, st.actor_noise_shape, chunk_shape=st.noise_shape, journal=run / "demo_buffer.journal"
    )
    rng = np.random.default_rng(0)
    D = policy.config.state_dim

    def observe():
        obs = {"state": rng.normal(size=D).astype(np.float32)}
        if images:  # smooth pictures, which H.264 keeps close
            yy, xx = np.mgrid[0:S, 0:S]
            for k, cam in enumerate(("side", "wrist")):
                base = rng.uniform(40, 200, size=3)
                obs[cam] = np.clip(base + 1.5 * (xx + k * yy)[..., None], 0, 255).astype(np.uint8)
        return obs

    truth, pending = [], []
    for e, n in enumerate(episodes):
        obs = observe()
        for c in range(n):
            cond = st.encode(obs)
            a_obs = st.actor_obs(obs, cond=cond)
            z = torch.randn(1, *st.actor_noise_shape, generator=torch.Generator().manual_seed(10 * e + c))
            proposed = st.decode(z, cond)[0]
            nxt = observe()
            n_obs = st.actor_obs(nxt)
            done = c == n - 1
            flags = dict(terminated=done and e == 0, truncated=done and e != 0)
            reward = float(done and e == 0)
            row = {"obs": obs, "z": z[0].numpy(), "takeover": (e, c) in takeovers, "reward": reward, **flags}
            if row["takeover"]:
                chunk = proposed + 0.01
                res = st.invert(chunk[None], cond, method="fixed_point", iters=8)
                target, err = res.noise.clamp(-2, 2)[0].float(), float(res.recon_mse[0])
                row.update(z=res.noise[0].float().numpy(), human=chunk, target=target.numpy(), error=err)
                pending.append((a_obs, res.noise[0].float(), reward, n_obs, flags))
                demo.add(
                    a_obs,
                    target,
                    reward,
                    n_obs,
                    **flags,
                    action_h=chunk.astype(np.float32),
                    inversion_error=err,
                )
                row["executed"] = chunk[:EXEC]
            else:
                rl.add(a_obs, z[0], reward, n_obs, **flags)
                row["executed"] = proposed[:EXEC]
            if not late or not row["takeover"]:
                for p_obs, p_z, p_r, p_next, p_flags in pending:
                    rl.add(p_obs, p_z, p_r, p_next, **p_flags)
                    itv.add(p_obs, p_z, p_r, p_next, **p_flags)
                pending.clear()
            truth.append(row)
            obs = nxt
    for p_obs, p_z, p_r, p_next, p_flags in pending:
        rl.add(p_obs, p_z, p_r, p_next, **p_flags)
        itv.add(p_obs, p_z, p_r, p_next, **p_flags)
    demo.journal.close()
    save_checkpoint(
        {
            "config": cfg.to_dict(),
            "state": {"round": 1},
            "fingerprint": policy_fingerprint(policy),
            "policy_dir": path_in_run(root / "policy", run),
            "rl_buffer": rl.state_dict(),
            "intervention_buffer": itv.state_dict(),
        },
        run / "checkpoint.pt",
    )
    return run, truth


def test_export_reads_back_as_the_run_stored_it(tmp_path):
    run, truth = _make_run(tmp_path)
    out = tmp_path / "ds"
    rep = export_lerobot(run, out)
    ds = read_dataset(out)
    assert check_dataset(ds) == []
    for rel in (
        "data/chunk-000/file-000.parquet",
        "meta/info.json",
        "meta/stats.json",
        "meta/tasks.parquet",
        "meta/episodes/chunk-000/file-000.parquet",
    ):
        assert (out / rel).is_file(), rel
    n, m = len(truth), 3
    assert (rep.rollout_frames, rep.rollout_episodes, rep.rollout_takeovers) == (n, 2, 3)
    assert (rep.demo_frames, rep.demo_episodes, rep.demo_rows_matched) == (
        m,
        2,
        3,
    )  # takeovers (1,1)+(1,2) chain
    info = ds.info
    assert info["codebase_version"] == "v3.0" and info["fps"] == pytest.approx(30 / EXEC)
    assert info["total_frames"] == n + m and info["video_path"] is None
    assert ds.episodes["length"] == [3, 4, 1, 2] and ds.tasks == {0: "pick_spoon"}
    d = ds.data
    src = d["source"]
    assert src.tolist() == [0] * n + [1] * m
    r = np.flatnonzero(src == 0)
    exe = np.stack([t["executed"] for t in truth]).reshape(n, -1)
    np.testing.assert_allclose(
        d["action"][r], exe, atol=1e-5
    )  # policy chunks decoded again, takeovers the human's
    np.testing.assert_allclose(
        d["observation.state"][r], np.stack([t["obs"]["state"] for t in truth]), atol=1e-5
    )
    np.testing.assert_array_equal(d["noise"][r], np.stack([t["z"] for t in truth]).reshape(n, -1))
    flag = np.array([t["takeover"] for t in truth])
    np.testing.assert_array_equal(d["is_intervention"][r], flag)
    np.testing.assert_array_equal(d["next.done"][r], [t["terminated"] for t in truth])
    np.testing.assert_array_equal(d["next.reward"][r], [t["reward"] for t in truth])
    human = np.stack([t["human"] for t in truth if t["takeover"]]).reshape(3, -1)
    np.testing.assert_allclose(d["action.human"][r][flag], human, atol=1e-6)
    assert (d["action.human"][r][~flag] == 0).all() and (d["inversion_error"][r][~flag] == -1).all()
    errs = np.array([t["error"] for t in truth if t["takeover"]], np.float32)
    np.testing.assert_array_equal(d["inversion_error"][r][flag], errs)
    np.testing.assert_allclose(d["inversion_error"][src == 1], errs)
    np.testing.assert_allclose(d["action.human"][src == 1], human, atol=1e-6)
    np.testing.assert_allclose(
        d["noise.target"][src == 1], np.stack([t["target"] for t in truth if t["takeover"]]).reshape(3, -1)
    )
    # stats.json is the data's, per feature
    np.testing.assert_allclose(ds.stats["action"]["mean"], d["action"].astype(np.float64).mean(0), rtol=1e-6)
    assert ds.stats["index"]["count"] == [n + m]
    assert len(info["features"]["action"]["names"]) == EXEC * A
    import pyarrow as pa
    import pyarrow.parquet as pq

    schema = pq.read_schema(out / "data/chunk-000/file-000.parquet")  # as datasets' Sequence(length=n)
    assert schema.field("action").type == pa.list_(pa.float32(), EXEC * A)
    assert schema.field("is_intervention").type == pa.bool_() and schema.field("index").type == pa.int64()


def test_image_run_writes_one_video_per_camera(tmp_path):
    run, truth = _make_run(tmp_path, images=True, episodes=(2, 3), takeovers=((1, 0),))
    out = tmp_path / "ds"
    rep = export_lerobot(run, out)
    ds = read_dataset(out)
    assert check_dataset(ds) == [] and sorted(rep.videos) == [
        "observation.images.side",
        "observation.images.wrist",
    ]
    for cam in ("side", "wrist"):
        key = f"observation.images.{cam}"
        assert (out / f"videos/{key}/chunk-000/file-000.mp4").is_file()
        assert ds.info["features"][key]["shape"] == [S, S, 3] and key not in ds.data
        frames = ds.videos[key]
        want = np.stack([t["obs"][cam] for t in truth] + [truth[2]["obs"][cam]])  # + the demo buffer's row
        assert frames.shape == want.shape
        assert np.abs(frames.astype(float) - want).mean() < 4  # lossy H.264, smooth pictures
        assert ds.episodes[f"videos/{key}/to_timestamp"][-1] == pytest.approx(len(want) / ds.info["fps"])
    exe = np.stack([t["executed"] for t in truth]).reshape(len(truth), -1)
    np.testing.assert_allclose(ds.data["action"][: len(truth)], exe, atol=1e-5)


def test_image_run_with_the_prefix_view_exports_the_prefix_not_video(tmp_path):
    run, truth = _make_run(tmp_path, images=True, episodes=(2, 2), takeovers=((0, 1),), actor_obs="prefix")
    rep = export_lerobot(run, tmp_path / "ds")
    ds = read_dataset(tmp_path / "ds")
    assert check_dataset(ds) == [] and rep.videos == [] and ds.videos == {}
    assert any("prefix embedding" in note for note in rep.notes)
    assert ds.info["features"]["observation.cond"]["shape"] == [16]
    assert ds.info["features"]["observation.state"]["names"][0] == "tcp_x"
    exe = np.stack([t["executed"] for t in truth]).reshape(len(truth), -1)
    np.testing.assert_allclose(
        ds.data["action"][: len(truth)], exe, atol=1e-5
    )  # decoded from the stored cond


def test_a_full_replay_ring_exports_its_last_chunks_in_order(tmp_path):
    """capacity 5 for 7 chunks: the ring overwrote the 2 oldest and holds the newest first; the
    kept chunks come out in the order they ran, the cut-off first episode as its own episode, and
    the overwritten rows are reported."""
    run, truth = _make_run(tmp_path, capacity=5)
    rep = export_lerobot(run, tmp_path / "ds")
    ds = read_dataset(tmp_path / "ds")
    assert rep.rollout_rows_overwritten == 2 and rep.rollout_frames == 5 and rep.rollout_takeovers == 2
    assert any("overwritten its 2 oldest" in note for note in rep.notes)
    kept = truth[2:]
    r = ds.data["source"] == 0
    np.testing.assert_array_equal(ds.data["noise"][r], np.stack([t["z"] for t in kept]).reshape(5, -1))
    np.testing.assert_allclose(
        ds.data["action"][r], np.stack([t["executed"] for t in kept]).reshape(5, -1), atol=1e-5
    )
    assert ds.episodes["length"][:2] == [1, 4]  # the end of episode 0, then episode 1
    assert rep.demo_frames == 3  # the journal keeps every correction


def test_rows_added_out_of_order_are_put_back_in_the_order_they_ran(tmp_path):
    """The asynchronous learner appends a takeover's RL row after later chunks: the export chains
    the rows by observation (``obs == previous next_obs``), so the episodes come out whole."""
    run, truth = _make_run(tmp_path, late=True)
    state = load_checkpoint(run / "checkpoint.pt")["rl_buffer"]
    stored = np.asarray(state["data"]["z"])[: len(truth)].reshape(len(truth), -1)
    chrono = np.stack([t["z"] for t in truth]).reshape(len(truth), -1)
    assert not np.array_equal(stored, chrono)  # the buffer really holds them out of order
    rep = export_lerobot(run, tmp_path / "ds")
    ds = read_dataset(tmp_path / "ds")
    r = ds.data["source"] == 0
    np.testing.assert_array_equal(ds.data["noise"][r], chrono)
    np.testing.assert_array_equal(ds.data["is_intervention"][r], [t["takeover"] for t in truth])
    assert ds.episodes["length"][:2] == [3, 4] and rep.rollout_takeovers == rep.demo_rows_matched == 3


def test_write_dataset_checks_its_frames(tmp_path):
    with pytest.raises(ValueError, match="expected"):
        Frames({"a": Feature("float32", (3,))}, {"a": np.zeros((4, 2), np.float32)}, [4], ["t"])
    with pytest.raises(ValueError, match="reserved"):
        Frames({"index": Feature("int64", (1,))}, {"index": np.zeros(2, np.int64)}, [2], ["t"])
    write_dataset(
        tmp_path / "ds",
        Frames({"a": Feature("float32", (2,))}, {"a": np.ones((5, 2), np.float32)}, [2, 3], ["t0", "t1"]),
        fps=10,
    )
    ds = read_dataset(tmp_path / "ds")
    assert ds.tasks == {0: "t0", 1: "t1"} and ds.data["task_index"].tolist() == [0, 0, 1, 1, 1]
    ds.data["timestamp"][3] = 0.5
    assert check_dataset(ds) == ["episode 1: timestamps not at 1/fps"]


def _leftovers(parent: Path) -> list[str]:
    return sorted(p.name for p in parent.iterdir() if p.name.startswith("."))


def test_bad_input_is_one_line_and_leaves_nothing(tmp_path, capsys, monkeypatch):
    out = tmp_path / "ds"
    assert main(["export", str(tmp_path / "nope"), "--out", str(out)]) == 2
    assert "is not a directory" in capsys.readouterr().err and not out.exists()
    (tmp_path / "empty").mkdir()
    assert main(["export", str(tmp_path / "empty"), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no checkpoint.pt" in err and not out.exists()
    run, _ = _make_run(tmp_path, episodes=(2,), takeovers=())
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("keep")
    assert main(["export", str(run), "--out", str(tmp_path / "full")]) == 2
    assert "not an empty directory" in capsys.readouterr().err
    assert os.listdir(tmp_path / "full") == ["x"]
    with pytest.raises(SystemExit) as exit_:  # argparse: one line, status 2
        main(["export", str(run), "--format", "csv", "--out", str(out)])
    assert exit_.value.code == 2
    assert "invalid choice" in capsys.readouterr().err and not out.exists()
    (tmp_path / "policy" / "config.json").rename(tmp_path / "policy" / "config.moved")
    assert main(["export", str(run), "--out", str(out)]) == 2
    assert "base policy" in capsys.readouterr().err and not out.exists()
    (tmp_path / "policy" / "config.moved").rename(tmp_path / "policy" / "config.json")
    ck = load_checkpoint(run / "checkpoint.pt")
    save_checkpoint({**ck, "fingerprint": "0" * 64}, run / "checkpoint.pt")
    assert main(["export", str(run), "--out", str(out)]) == 2
    assert "not the one the run steered" in capsys.readouterr().err and not out.exists()
    save_checkpoint(
        {k: v for k, v in ck.items() if k not in ("rl_buffer", "intervention_buffer")}, run / "checkpoint.pt"
    )  # a DAgger run's checkpoint holds no noise-space buffers
    assert main(["export", str(run), "--out", str(out)]) == 2
    assert "keeps no noise-space buffers" in capsys.readouterr().err and not out.exists()
    save_checkpoint(ck, run / "checkpoint.pt")
    # A failure while writing removes the partial dataset.
    import unisteer.data.export as export

    def broken(root, frames, **kw):
        (Path(root) / "data").mkdir(parents=True)
        raise OSError("disk full")

    monkeypatch.setattr(export, "write_dataset", broken)
    with pytest.raises(OSError, match="disk full"):
        export.export_lerobot(run, out)
    assert not out.exists() and _leftovers(tmp_path) == []
    monkeypatch.undo()
    assert main(["export", str(run), "--out", str(out)]) == 0
    assert json.loads(capsys.readouterr().out)["rollout_frames"] == 2 and _leftovers(tmp_path) == []
