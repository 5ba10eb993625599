"""The adaptation loop: learning, the frozen decoder, buffers, schedules, checkpoints."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from unisteer.adapt.config import AdaptConfig
from unisteer.adapt.loop import Adaptation
from unisteer.adapt.metrics import read_metrics
from unisteer.rl import DemoBuffer

SMALL = dict(
    task="pick_spoon", episodes_per_round=4, warmup_episodes=2, eval_every_rounds=1,
    utd_ratio=2, burst_updates=0, sft_updates_per_chunk=2,
)
"""Small rounds and a light learner (the defaults' 20 updates per chunk and the burst are tested in
test_learner_settings.py), so these tests stay fast."""
NO_EVAL = {**SMALL, "eval_every_rounds": 1000}
"""SMALL without the evaluation after each round (only the base policy's at the start, which the
``no_evaluation`` fixture of conftest.py skips too), for the tests that read no evaluation."""


def _run(cfg, run_dir, policy, rounds=None, resume=False):
    run = Adaptation(cfg, run_dir, policy=policy, resume=resume, progress=False)
    try:
        run.run(max_rounds=rounds)
    finally:
        run.close()
    return run


def test_dsrl_learns_only_in_noise_space(tmp_path, base_policy, few_eval_trials):
    """Adaptation moves the actor and the critics -- the actor's noise for a fixed state changes and
    the critic's TD loss falls -- while the base policy stays bit-identical, so the chunk decoded
    from a fixed noise does not change. (That success rises is tested where steering is the only
    way: test_steering_learns.py.)"""
    before = {k: v.clone() for k, v in base_policy.state_dict().items()}
    cfg = AdaptConfig(method="dsrl", total_env_steps=1500, seed=0, **SMALL)
    run = Adaptation(cfg, tmp_path / "dsrl", policy=base_policy, progress=False)
    obs = run.start_episode()
    cond = run.steered.encode(obs)
    view = {k: torch.as_tensor(v)[None] for k, v in run.steered.actor_obs(obs, cond=cond).items()}
    z_fixed = torch.randn(1, 16, 7, generator=torch.Generator().manual_seed(0))
    chunk_before = run.steered.decode(z_fixed, cond)
    actor_before = run.agent.act(view, deterministic=True).clone()
    critic_before = [p.detach().clone() for p in run.agent.critic.parameters()]
    try:
        run.run()
    finally:
        run.close()
    summary = json.loads((tmp_path / "dsrl" / "summary.json").read_text())
    evals = read_metrics(tmp_path / "dsrl", "eval")
    assert evals[0]["eval/policy"] == "base" and evals[-1]["eval/policy"] == "adapted"
    assert summary["env_steps"] >= 1500 and summary["policy_frozen"]
    after = base_policy.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)
    np.testing.assert_array_equal(run.steered.decode(z_fixed, cond), chunk_before)  # G(s, z) unchanged
    assert run.agent.num_updates > 50
    assert (run.agent.act(view, deterministic=True) - actor_before).abs().max() > 1e-3  # the actor moved
    critic_after = run.agent.critic.parameters()
    assert any(not torch.equal(a, b) for a, b in zip(critic_before, critic_after, strict=True))
    rounds = read_metrics(tmp_path / "dsrl", "round")
    losses = [r["train/critic_loss"] for r in rounds if "train/critic_loss" in r]
    assert len(losses) >= 2 and all(np.isfinite(losses))
    assert losses[-1] < losses[0], losses  # the critic fits its targets better than at the start


@pytest.mark.slow
def test_unisteer_beats_dsrl_at_the_same_budget(tmp_path, default_base_policy_dir):
    """pick_spoon under the shift on the default base (the warmed-up generalist, which the z = 0
    decode solves 1 time in 20): with the same interaction budget and learner, corrections inverted
    into noise targets beat noise-space RL alone on each of two seeds, by a margin larger than the
    20-trial noise. A light learner (2 SAC updates per chunk with one actor step, no burst; the
    default 20 SFT steps per chunk) and evaluations only at the start and the end keep it a few
    minutes; docs/rl.md "UniSteer's update schedule" has the full-size runs."""
    from unisteer.policies import FlowMatchingPolicy

    policy = FlowMatchingPolicy.load(default_base_policy_dir)
    finals: dict[str, list[float]] = {"unisteer": [], "dsrl": []}
    for seed in (0, 1):
        for method in finals:
            cfg = AdaptConfig(method=method, total_env_steps=1500, seed=seed, utd_ratio=2,
                              actor_update_every=2, burst_updates=0, eval_every_rounds=1000)
            _run(cfg, tmp_path / f"{method}{seed}", policy)
            summary = json.loads((tmp_path / f"{method}{seed}" / "summary.json").read_text())
            assert summary["initial"]["eval/overall"] <= 0.15  # the frozen base's z = 0 decode
            assert 1500 <= summary["env_steps"] < 2100
            finals[method].append(summary["final"]["eval/overall"])
    assert all(u >= d + 0.25 for u, d in zip(finals["unisteer"], finals["dsrl"], strict=True)), finals


def test_corrections_land_in_both_buffers_and_invert_back(tmp_path, base_policy, no_evaluation):
    """The paper's targets (``project``) with the exact inverse in the RL rows."""
    cfg = AdaptConfig(method="unisteer", total_env_steps=10_000, seed=1, target_handling="project",
                      rl_correction_noise="exact", **NO_EVAL)
    run = _run(cfg, tmp_path / "u", base_policy, rounds=1)
    rounds = read_metrics(tmp_path / "u", "round")
    human_chunks = rounds[0]["human/chunks"]
    assert human_chunks > 0 and rounds[0]["rollout/pure_human"] >= 1  # the round starts with one
    assert len(run.demo_buffer) == human_chunks
    assert len(run.rl_buffer) == run.state.chunks  # every chunk, autonomous or corrected
    demo = run.demo_buffer.gather(np.arange(len(run.demo_buffer)))
    rl = run.rl_buffer.gather(np.arange(len(run.rl_buffer)))
    steered = run.steered

    def decode_error(z, obs_state, action_h):
        cond = steered.cond_of_stored_state(obs_state)
        target = steered.normalize_chunk(action_h.numpy())
        return (steered.decoder.decode(z, cond) - target).pow(2).flatten(1).mean(1)

    # Each correction's RL row (same state) holds the exact inverse: it decodes back to a_h
    # (the paper's fixed point, M = 16).
    match = [int(((rl["obs"]["state"] == s).all(1)).nonzero()[0, 0]) for s in demo["obs"]["state"]]
    exact = decode_error(rl["z"][match], demo["obs"]["state"], demo["action_h"])
    assert exact.max() < 1e-6, exact.max()
    # The demo row holds the SFT target: inside the actor's bound, its remaining action error
    # recorded exactly, and never worse than the clamped exact inverse.
    lim = cfg.target_clip * cfg.noise_bound
    assert demo["z"].abs().max() <= lim + 1e-5
    handled = decode_error(demo["z"], demo["obs"]["state"], demo["action_h"])
    np.testing.assert_allclose(demo["inversion_error"].numpy(), handled.numpy(), rtol=1e-3, atol=1e-6)
    clamped = decode_error(rl["z"][match].clamp(-lim, lim), demo["obs"]["state"], demo["action_h"])
    assert (handled <= clamped + 1e-6).all()


def test_in_bound_rl_noise_stores_the_sft_target_in_both_buffers(tmp_path, base_policy, no_evaluation):
    cfg = AdaptConfig(method="unisteer", total_env_steps=10_000, seed=1, target_handling="project",
                      rl_correction_noise="in_bound", **NO_EVAL)
    run = _run(cfg, tmp_path / "u", base_policy, rounds=1)
    demo = run.demo_buffer.gather(np.arange(len(run.demo_buffer)))
    rl = run.rl_buffer.gather(np.arange(len(run.rl_buffer)))
    inter = run.intervention_buffer.gather(np.arange(len(run.intervention_buffer)))
    assert len(demo["z"]) > 0 and len(inter["z"]) == len(demo["z"])
    match = [int(((rl["obs"]["state"] == s).all(1)).nonzero()[0, 0]) for s in demo["obs"]["state"]]
    torch.testing.assert_close(rl["z"][match], demo["z"])  # the one in-bound target, not the inverse
    torch.testing.assert_close(inter["z"], demo["z"])
    assert rl["z"][match].abs().max() <= cfg.target_clip * cfg.noise_bound + 1e-5  # the actor can output it
    # ... while the exact inverses of these corrections lay partly beyond it (what `exact` stores)
    assert read_metrics(tmp_path / "u", "round")[0]["inversion/fraction_beyond_bound_mean"] > 0


def test_regularised_targets_are_small_in_bound_and_in_both_buffers(tmp_path, base_policy, no_evaluation):
    """The default targets: least-change in-bound noise (``regularised``), stored in the demo and the
    RL rows alike; smaller than the exact inverses, off the clip, their action error recorded."""
    cfg = AdaptConfig(method="unisteer", total_env_steps=10_000, seed=1, **NO_EVAL)
    assert cfg.target_handling == "regularised" and cfg.rl_correction_noise == "in_bound"
    run = _run(cfg, tmp_path / "u", base_policy, rounds=1)
    demo = run.demo_buffer.gather(np.arange(len(run.demo_buffer)))
    rl = run.rl_buffer.gather(np.arange(len(run.rl_buffer)))
    assert len(demo["z"]) > 0
    match = [int(((rl["obs"]["state"] == s).all(1)).nonzero()[0, 0]) for s in demo["obs"]["state"]]
    torch.testing.assert_close(rl["z"][match], demo["z"])
    lim = cfg.target_clip * cfg.noise_bound
    assert demo["z"].abs().max() <= lim + 1e-5
    steered = run.steered
    cond = steered.cond_of_stored_state(demo["obs"]["state"])
    target = steered.normalize_chunk(demo["action_h"].numpy())
    handled = (steered.decoder.decode(demo["z"], cond) - target).pow(2).flatten(1).mean(1)
    np.testing.assert_allclose(demo["inversion_error"].numpy(), handled.numpy(), rtol=1e-3, atol=1e-6)
    exact = steered.invert(demo["action_h"].numpy(), cond).noise
    assert demo["z"].pow(2).mean().sqrt() < exact.pow(2).mean().sqrt()  # less change than the inverse
    record = read_metrics(tmp_path / "u", "round")[0]
    assert record["inversion/target_at_clip_mean"] < record["inversion/fraction_beyond_bound_mean"]
    # The value diagnostics of the round, recomputed from the buffers as they are at its end.
    assert len(run.rl_buffer) <= 256  # so they read every row
    feats = run.agent.encoder(rl["obs"])
    with torch.no_grad():
        q = run.agent.critic(feats, rl["z"]).min(0).values.mean()
    assert record["diag/q_stored"] == pytest.approx(float(q), rel=1e-5)
    assert record["diag/q_actor_minus_stored"] == pytest.approx(
        record["diag/q_actor_mean"] - record["diag/q_stored"], abs=1e-5)
    assert np.isfinite(record["diag/q_actor_minus_target"])
    assert len(demo["z"]) >= 8  # enough rows for the conflict diagnostics
    assert record["inversion/target_dist_near"] >= 0 and record["inversion/action_dist_near"] >= 0
    assert record["inversion/target_dist_far"] > 0


def test_the_actor_can_read_the_base_s_cond_in_state_mode(tmp_path, base_policy, no_evaluation):
    """``state_actor_obs="prefix"``: the buffers hold the frozen policy's cond beside the state, and
    it is the cond of that state (recomputed from the stored normalised state)."""
    cfg = AdaptConfig(method="unisteer", total_env_steps=10_000, seed=0, state_actor_obs="prefix", **NO_EVAL)
    run = _run(cfg, tmp_path / "p", base_policy, rounds=1)
    rl = run.rl_buffer.gather(np.arange(len(run.rl_buffer)))
    assert set(rl["obs"]) == {"cond", "state"} and run.agent.num_updates > 0
    cond = run.steered.cond_of_stored_state(rl["obs"]["state"]).float()
    torch.testing.assert_close(rl["obs"]["cond"], cond, rtol=1e-4, atol=1e-5)


def test_warmup_demonstrations_supervise_the_actor_beside_the_corrections(tmp_path, base_policy, runs_dir,
                                                                          no_evaluation, monkeypatch):
    """``sft_demo_fraction``: the base's demonstrations become in-bound targets (one every
    ``execute_steps`` steps) in a buffer of their own, SFT draws that fraction of each batch from
    it (all of it before the first correction), and the corrections' journal holds only
    corrections."""
    cfg = AdaptConfig(method="unisteer", total_env_steps=10_000, seed=0, sft_demo_fraction=0.5,
                      base="task", **NO_EVAL)
    run = Adaptation(cfg, tmp_path / "w", runs_dir=runs_dir, policy=base_policy, progress=False)
    prior = run.prior_buffer.gather(np.arange(len(run.prior_buffer)))
    assert len(prior["z"]) > 30 and prior["z"].abs().max() <= cfg.target_clip * cfg.noise_bound + 1e-5
    assert float(prior["inversion_error"].median()) < 0.05  # they reproduce the demonstrated chunks
    sizes: list[tuple[int, int]] = []
    real = run._sft_step

    def counting() -> None:
        before = (run.prior_buffer.rng.bit_generator.state["state"]["state"],
                  run.demo_buffer.rng.bit_generator.state["state"]["state"])
        real()
        after = (run.prior_buffer.rng.bit_generator.state["state"]["state"],
                 run.demo_buffer.rng.bit_generator.state["state"]["state"])
        sizes.append((int(before[0] != after[0]), int(before[1] != after[1])))

    monkeypatch.setattr(run, "_sft_step", counting)
    try:
        run.run(max_rounds=1)
    finally:
        run.close()
    assert sizes and (1, 1) in sizes  # mixed batches once corrections are in
    assert run.demo_buffer.num_added == read_metrics(tmp_path / "w", "round")[0]["human/chunks"]
    with pytest.raises(ValueError, match="sft_demo_fraction"):
        AdaptConfig(method="dsrl", sft_demo_fraction=0.5)


def test_dsrl_never_asks_the_human(tmp_path, base_policy, no_evaluation):
    cfg = AdaptConfig(method="dsrl", total_env_steps=10_000, seed=0, **NO_EVAL)
    run = _run(cfg, tmp_path / "d", base_policy, rounds=1)
    assert run.human is None and len(run.demo_buffer) == 0
    assert read_metrics(tmp_path / "d", "round")[0]["human/chunks"] == 0


@pytest.mark.parametrize(
    "schedule,expected",
    [
        ("sft_then_rl", ["sft", "rl"]),
        ("rl_then_sft", ["rl", "sft"]),
        ("sft_only", ["sft"]),
        ("rl_only", ["rl"]),
    ],
)
def test_schedule_order(tmp_path, base_policy, schedule, expected, no_evaluation):
    cfg = AdaptConfig(
        method="unisteer",
        schedule=schedule,
        total_env_steps=10_000,
        **{**NO_EVAL, "utd_ratio": 1, "sft_updates_per_chunk": 1},
    )
    run = Adaptation(cfg, tmp_path / schedule, policy=base_policy, progress=False)
    calls: list[list[str]] = []
    sft, upd, chunk_update = run._sft_step, run.agent.update, run._update
    run._sft_step = lambda: (calls[-1].append("sft"), sft())[1]
    run.agent.update = lambda batch: (calls[-1].append("rl"), upd(batch))[1]
    run._update = lambda: (calls.append([]), chunk_update())[1]
    run.run(max_rounds=1)
    run.close()
    # Every chunk after warm-up runs the configured sequence once the demo buffer has rows
    # (the first round starts with a pure human trajectory, so it has them from the first update).
    assert len(calls) >= 5
    assert all(group == expected for group in calls), calls[:5]


@pytest.mark.slow
def test_resume_continues_with_the_same_metrics(tmp_path, base_policy, few_eval_trials):
    cfg = AdaptConfig(method="unisteer", total_env_steps=10_000, seed=2, **SMALL)
    _run(cfg, tmp_path / "straight", base_policy, rounds=2)
    _run(cfg, tmp_path / "pieces", base_policy, rounds=1)
    _run(cfg, tmp_path / "pieces", base_policy, rounds=1, resume=True)
    clock = {"wall_seconds", "train_seconds"}

    def strip(rows):
        return [{k: v for k, v in r.items() if k not in clock and "seconds" not in k} for r in rows]

    a, b = read_metrics(tmp_path / "straight"), read_metrics(tmp_path / "pieces")
    assert len(a) == len(b) == 5  # base eval, then (round, eval) x 2; no resume record: nothing moved
    assert strip(a) == strip(b)


def test_a_killed_run_keeps_every_completed_correction(tmp_path, base_policy, no_evaluation):
    cfg = AdaptConfig(method="unisteer", total_env_steps=10_000, seed=3, **NO_EVAL)
    run = Adaptation(cfg, tmp_path / "k", policy=base_policy, progress=False)
    run.run(max_rounds=1)  # checkpoint after round 1
    # Round 2 is cut short after a few more corrections, before its checkpoint.
    from unisteer.adapt.loop import RoundStats

    rs = RoundStats()
    from tqdm import tqdm

    at_checkpoint = len(run.demo_buffer)
    run._episode(rs, pure=True, bar=tqdm(disable=True))
    done = len(run.demo_buffer)
    assert rs.human_chunks > 0 and done > at_checkpoint
    del run  # killed: no checkpoint, no close
    journal = tmp_path / "k" / "demo_buffer.journal"
    torn = b"\xabREC" + b"\x00" * 9  # and killed inside an append: a torn final record
    journal.write_bytes(journal.read_bytes() + torn)
    resumed = Adaptation(cfg, tmp_path / "k", policy=base_policy, resume=True, progress=False)
    # The corrections written after the checkpoint are moved aside (not lost), not re-added: the
    # replayed round regenerates them, and they are checked against the set-aside copies.
    aside = DemoBuffer.from_journal(tmp_path / "k" / "demo_buffer.journal.aside-1", 100, resume=False)
    assert len(aside) == done - at_checkpoint
    assert len(resumed.demo_buffer) == at_checkpoint
    assert len(resumed.rl_buffer) == resumed.state.chunks
    resumed.run(max_rounds=1)
    resumed.close()
    assert resumed.replay is None  # reported after the replayed round's checkpoint
    events = [json.loads(line) for line in (tmp_path / "k" / "resume.jsonl").read_text().splitlines()]
    assert [e["event"] for e in events] == ["resume", "replay_checked"]
    assert events[1]["replay_matched"] == done - at_checkpoint
    assert events[1]["replay_mismatched"] == events[1]["unreplayed"] == 0
    # The torn record was moved aside, byte for byte, and counted in the metrics.
    assert (tmp_path / "k" / "demo_buffer.journal.torn-1").read_bytes() == torn
    resume_rec = read_metrics(tmp_path / "k", "resume")
    assert [(r["resume/torn_records"], r["resume/torn_bytes"]) for r in resume_rec] == [(1, len(torn))]
    assert resume_rec[0]["resume/set_aside_records"] == events[0]["set_aside"] > 0


def test_non_empty_run_dir_needs_resume(tmp_path, base_policy):
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "something").write_text("keep me")
    with pytest.raises(FileExistsError):
        Adaptation(AdaptConfig(**SMALL), tmp_path / "x", policy=base_policy, progress=False)
    assert (tmp_path / "x" / "something").read_text() == "keep me"


@pytest.mark.parametrize(
    "bad",
    [
        dict(method="ppo"),
        dict(schedule="both"),
        dict(total_env_steps=0),
        dict(ood_fraction=1.5),
        dict(noise_bound=0.0),
        dict(pure_human_per_round=9),
        dict(target_clip=0.0),
        dict(sft_output="mode"),
        dict(rl_correction_noise="clamped"),
    ],
)
def test_bad_config_raises(bad):
    with pytest.raises(ValueError):
        AdaptConfig(**bad)


def test_dagger_fine_tunes_a_copy_on_pure_human_rounds(tmp_path, base_policy, no_evaluation):
    from unisteer.adapt import DAgger
    from unisteer.adapt.checkpoint import policy_fingerprint

    cfg = AdaptConfig(method="dagger", total_env_steps=10_000, dagger_steps_per_round=50, **NO_EVAL)
    run = DAgger(cfg, tmp_path / "dg", policy=base_policy, progress=False)
    before = policy_fingerprint(run.learner)
    run.run(max_rounds=1)
    run.close()
    rnd = read_metrics(tmp_path / "dg", "round")[0]
    assert rnd["rollout/pure_human"] == cfg.episodes_per_round and rnd["rollout/model_only"] == 0
    assert rnd["dagger/grad_steps"] == 50
    assert policy_fingerprint(run.learner) != before  # the copy learned
    assert json.loads((tmp_path / "dg" / "summary.json").read_text())["policy_frozen"]  # the base did not
    with np.load(tmp_path / "dg" / "dagger_data.npz") as data:
        n = int(data["n"])
        assert n == cfg.episodes_per_round
        assert all(data[f"s{i}"].shape[0] == data[f"a{i}"].shape[0] for i in range(n))
        assert sum(data[f"a{i}"].shape[0] for i in range(n)) == rnd["human/steps"]


def test_direct_supervision_has_no_noise_targets(tmp_path, base_policy, no_evaluation):
    from unisteer.adapt.loop import NO_INVERSION

    cfg = AdaptConfig(method="unisteer", supervision="direct", total_env_steps=10_000, **NO_EVAL)
    run = _run(cfg, tmp_path / "direct", base_policy, rounds=1)
    rnd = read_metrics(tmp_path / "direct", "round")[0]
    assert rnd["human/chunks"] > 0 and len(run.demo_buffer) == rnd["human/chunks"]
    demo = run.demo_buffer.gather(np.arange(len(run.demo_buffer)))
    assert (demo["inversion_error"] == NO_INVERSION).all() and (demo["z"] == 0).all()
    assert len(run.rl_buffer) == run.state.chunks - rnd["human/chunks"]  # only autonomous chunks
    assert "sft/loss" in rnd and np.isfinite(rnd["sft/loss"])  # the action loss was optimised


def test_the_schedule_table_lists_every_schedule_and_its_steps():
    from unisteer.adapt.config import SCHEDULES
    from unisteer.adapt.loop import SCHEDULE_ORDER, chunk_update_steps

    assert set(SCHEDULE_ORDER) == set(SCHEDULES)
    assert chunk_update_steps("sft_then_rl", rl_updates=3, sft_updates=2) == ["sft", "rl", "sft", "rl", "rl"]
    assert chunk_update_steps("rl_then_sft", rl_updates=1, sft_updates=3) == ["rl", "sft", "sft", "sft"]
    assert chunk_update_steps("sft_only", rl_updates=3, sft_updates=2) == ["sft", "sft"]
    assert chunk_update_steps("rl_only", rl_updates=2, sft_updates=5) == ["rl", "rl"]
    assert chunk_update_steps("sft_then_rl", rl_updates=2, sft_updates=0) == ["rl", "rl"]


def test_base_eval_off_skips_the_base_s_evaluation(tmp_path, base_policy, few_eval_trials):
    """``base_eval=False`` (a real robot's operator reaching training sooner): no base evaluation
    is run or logged, the summary's ``initial`` is null, and the result table shows ``-`` there."""
    from unisteer.adapt.commands import result_table

    cfg = AdaptConfig(method="dsrl", total_env_steps=400, seed=0, base_eval=False, **SMALL)
    _run(cfg, tmp_path / "r", base_policy)
    evals = read_metrics(tmp_path / "r", "eval")
    assert evals and all(e["eval/policy"] == "adapted" for e in evals)
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["initial"] is None and summary["final"]["eval/policy"] == "adapted"
    table = result_table("dsrl", summary["initial"], summary["final"]).splitlines()
    assert [row.count("| - ") for row in table[2:]] == [3, 3, 0, 0]  # the base's rows, the adapted's
