"""A run directory records its base policy relative to itself, so it is read from any working
directory (the loader of ``unisteer eval --policy <run dir>``)."""

from __future__ import annotations

import json
import os

import numpy as np

from unisteer.adapt.checkpoint import load_checkpoint
from unisteer.adapt.config import AdaptConfig
from unisteer.adapt.loop import Adaptation
from unisteer.envs import make
from unisteer.eval.agents import load_policy

CFG = AdaptConfig(method="dsrl", task="pick_spoon", base="task", total_env_steps=10_000, seed=1,
                  episodes_per_round=1,
                  warmup_episodes=1, eval_every_rounds=100, utd_ratio=1, burst_updates=0)


def _act(agent_dir, cwd, monkeypatch):
    monkeypatch.chdir(cwd)
    agent = load_policy(os.fspath(agent_dir), task="pick_spoon", obs_mode="state", seed=0, mode="mode")
    env = make("pick_spoon")
    obs, _ = env.reset(seed=0)
    agent.reset(env)
    action = np.asarray(agent.act_chunk(obs, env))
    env.close()
    assert action.shape[-1] == 7 and np.isfinite(action).all()


def test_a_run_dir_is_read_from_another_working_directory(tmp_path, runs_dir, base_policy_dir, monkeypatch):
    made_in = tmp_path / "a" / "b"
    made_in.mkdir(parents=True)
    monkeypatch.chdir(made_in)  # the run is made with paths relative to this working directory
    run = Adaptation(CFG, "run", runs_dir=os.path.relpath(runs_dir, made_in), progress=False)
    run.run(max_rounds=1)
    run.close()
    recorded = load_checkpoint(made_in / "run" / "checkpoint.pt")["policy_dir"]
    summary = json.loads((made_in / "run" / "summary.json").read_text())
    assert recorded == summary["policy_dir"] and not os.path.isabs(recorded)
    assert (made_in / "run" / recorded).resolve() == base_policy_dir.resolve()

    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    _act(os.path.relpath(made_in / "run", elsewhere), elsewhere, monkeypatch)
