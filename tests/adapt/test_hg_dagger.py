"""HG-DAgger: the learner acts, the human takes over on failures, takeovers fine-tune the copy."""

from __future__ import annotations

import json

import numpy as np
from tqdm import tqdm

from unisteer.adapt import HGDAgger
from unisteer.adapt.accounting import RoundStats
from unisteer.adapt.action_space import load_segments
from unisteer.adapt.checkpoint import policy_fingerprint
from unisteer.adapt.config import AdaptConfig
from unisteer.adapt.metrics import read_metrics

TINY = dict(
    task="pick_spoon",
    method="hg_dagger",
    episodes_per_round=4,
    pure_human_per_round=1,
    eval_every_rounds=1,
    total_env_steps=10_000,
    dagger_steps_per_round=100,
    seed=1,
)


def test_hg_dagger_takes_over_in_learner_rollouts_and_fine_tunes(tmp_path, base_policy, no_evaluation):
    cfg = AdaptConfig(**TINY)
    run = HGDAgger(cfg, tmp_path / "hg", policy=base_policy, progress=False)
    before = policy_fingerprint(run.learner)
    run.run(max_rounds=1)
    run.close()
    rnd = read_metrics(tmp_path / "hg", "round")[0]
    assert rnd["rollout/pure_human"] == 1
    assert rnd["rollout/mixed"] >= 1 and rnd["human/interventions"] > 1  # takeovers inside rollouts
    assert rnd["rollout/mixed"] + rnd["rollout/model_only"] == cfg.episodes_per_round - 1
    assert rnd["hg_dagger/grad_steps"] == 100
    assert rnd["hg_dagger/loss_end"] < rnd["hg_dagger/loss_start"]  # the fine-tuning moved the loss
    assert policy_fingerprint(run.learner) != before
    assert json.loads((tmp_path / "hg" / "summary.json").read_text())["policy_frozen"]
    with np.load(tmp_path / "hg" / "dagger_data.npz") as data:
        n = int(data["n"])
        assert n == rnd["human/interventions"]  # one persisted segment per takeover
        assert all(data[f"s{i}"].shape[0] == data[f"a{i}"].shape[0] for i in range(n))
        assert sum(data[f"a{i}"].shape[0] for i in range(n)) == rnd["human/steps"]
    for mode in ("mode", "sample"):
        agent = run.eval_agent(mode)
        assert hasattr(agent, "act_chunk")


def test_an_action_space_run_directory_evaluates_its_fine_tuned_copy(tmp_path, runs_dir, base_policy_dir,
                                                                     base_policy, no_evaluation):
    from unisteer.adapt.agents import load_run_agent

    cfg = AdaptConfig(**{**TINY, "base": "task"})  # the cached base policy, recorded by directory
    run = HGDAgger(cfg, tmp_path / "hg", runs_dir=runs_dir, progress=False)
    run.run(max_rounds=1)
    run.close()
    agent, state = load_run_agent(tmp_path / "hg", "mode")  # `unisteer eval --policy <run dir>`
    assert state["round"] == 1
    assert policy_fingerprint(agent.steered.policy) == policy_fingerprint(run.learner)
    assert policy_fingerprint(agent.steered.policy) != policy_fingerprint(base_policy)


def test_a_killed_hg_dagger_run_keeps_its_takeovers_and_resumes(tmp_path, base_policy, no_evaluation):
    cfg = AdaptConfig(**{**TINY, "dagger_steps_per_round": 20})
    run = HGDAgger(cfg, tmp_path / "k", policy=base_policy, progress=False)
    run.run(max_rounds=1)  # checkpoint after round 1
    rows = len(run.episodes)
    actor, rs = run.learner_snapshot(), RoundStats()
    run.human.begin_round(run.state.round)  # as run() starts round 2: the human's budget renewed
    for _ in range(6):  # round 2 is cut short once a takeover has completed
        run._episode(rs, actor, pure=False, bar=tqdm(disable=True))
        if len(run.episodes) > rows:
            break
    done = len(run.episodes)
    assert done > rows and rs.interventions > 0
    del run  # killed: no checkpoint, no close
    resumed = HGDAgger(cfg, tmp_path / "k", policy=base_policy, resume=True, progress=False)
    # The takeovers after the checkpoint are moved aside (kept, not re-added: the replayed round
    # makes its own); the run continues from the checkpoint's data.
    aside = load_segments(tmp_path / "k" / "dagger_data.aside-1.npz", ())
    assert len(aside) == done - rows and len(resumed.episodes) == rows and resumed.state.round == 1
    resumed.run(max_rounds=1)
    resumed.close()
    assert resumed.state.round == 2 and len(resumed.episodes) >= rows
    assert len(read_metrics(tmp_path / "k", "round")) == 2
