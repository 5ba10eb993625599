"""The adaptation loop through the robot protocol: the same seed gives the same run as the direct loop."""

from __future__ import annotations

import json

import numpy as np
import pytest

from unisteer.adapt.config import AdaptConfig
from unisteer.adapt.generalist import base_generalist, shipped_generalist
from unisteer.adapt.loop import Adaptation
from unisteer.adapt.metrics import read_metrics
from unisteer.adapt.run import RunBase
from unisteer.envs import execute_chunk, make
from unisteer.envs.experts import make_expert
from unisteer.policies import FlowMatchingPolicy
from unisteer.robots import RobotEnv, make_robot_env

TINY = dict(
    task="pick_spoon", method="unisteer", seed=3, total_env_steps=200, episodes_per_round=2,
    warmup_episodes=1, pure_human_per_round=1, utd_ratio=1, burst_updates=0, sft_updates_per_chunk=1,
    eval_every_rounds=1000, project_steps=5,
)
"""One round of two episodes: a pure human one (the expert plans on the simulator behind the robot)
and one with the noise actor learning and the human on call (288 steps); a few seconds each way."""
CLOCK = ("wall_seconds", "train_seconds", "train/update_seconds")
"""Wall-time fields (they differ between any two runs) and the inversion's timings."""


@pytest.fixture(scope="module")
def policy() -> FlowMatchingPolicy:
    """The shipped generalist (a trained policy, no pretraining), bound to pick_spoon."""
    return FlowMatchingPolicy.load(shipped_generalist(base_generalist("generalist"))).bind("pick_spoon")


def _run(tmp_path, name, policy, monkeypatch, **kwargs) -> tuple[list[dict], RunBase]:
    # the 20-trial evaluation builds its own envs (it never goes through a robot): left out here
    monkeypatch.setattr(RunBase, "_evaluate", lambda self, t0, base=False: {})
    run = Adaptation(AdaptConfig(**TINY), tmp_path / name, policy=policy, progress=False, **kwargs)
    try:
        run.run()
    finally:
        run.close()
    return read_metrics(tmp_path / name, "round"), run


def _comparable(rec: dict) -> dict:
    return {k: v for k, v in rec.items()
            if k not in CLOCK and "seconds" not in k and not k.startswith("safety/")}


def test_sim_piper_run_is_bit_identical_to_the_direct_loop(tmp_path, policy, monkeypatch):
    direct, _ = _run(tmp_path, "direct", policy, monkeypatch)
    robot, run = _run(tmp_path, "robot", policy, monkeypatch, robot="sim-piper")
    assert isinstance(run.env, RobotEnv)
    assert len(direct) == len(robot) >= 1
    assert [_comparable(r) for r in robot] == [_comparable(r) for r in direct]
    last = robot[-1]
    # every executed step went through the safety layer, and it changed nothing (no limit was hit)
    assert last["safety/steps"] == sum(r["rollout/env_steps"] for r in robot)
    # the two limits the env has no counterpart of never bound; the workspace and gripper clamps
    # (the policy's openness overshoots [0, 1]) use the env's own bounds, so the env's clip that
    # follows sees a target already inside them: the executed targets are the same floats
    assert last["safety/clamped_translation"] == last["safety/clamped_rotation"] == 0
    assert last["safety/clamped_gripper"] > 0 and last["safety/refused_chunks"] == 0
    assert sum(r["human/chunks"] for r in robot) >= 1  # the human acted too
    # the corrections journaled by the two runs are the same bytes
    assert (tmp_path / "robot" / "demo_buffer.journal").read_bytes() == (
        tmp_path / "direct" / "demo_buffer.journal"
    ).read_bytes()
    assert json.loads((tmp_path / "robot" / "summary.json").read_text())["policy_frozen"]


def test_a_binding_limit_changes_what_is_executed_and_says_so():
    """The same expert chunk through a tight translation limit: the sim follows the clamped targets
    and the count says how many were clamped."""
    from dataclasses import replace

    direct, sim = make("pick_spoon", seed=0), make("pick_spoon", seed=0)
    robot = make_robot_env("sim-piper", sim)
    robot.safe.config = replace(robot.safe.config, max_step_translation=0.002)
    direct.reset(seed=1)
    robot.reset(seed=1)
    chunk = make_expert("pick_spoon").plan_chunk(direct, 16)
    a, b = execute_chunk(direct, chunk), execute_chunk(robot, chunk)
    assert robot.counters()["safety/clamped_translation"] > 0
    assert not np.array_equal(a.obs["state"], b.obs["state"])
    moved = np.linalg.norm(b.obs["state"][:3] - direct.config.home_pos)
    assert moved <= 16 * 0.002 + 0.01  # at most the limit per step (plus the TCP's lag behind its target)
    robot.close()
    direct.close()


def test_cli_robot_flag_reaches_the_run_and_names_the_run_directory(tmp_path, monkeypatch, capsys):
    import unisteer.adapt
    from unisteer.cli import main

    seen = {}

    class Fake:
        def __init__(self, cfg, out, **kw):
            seen.update(out=out, **kw)

        def run(self):
            return {"initial": {}, "final": {}, "env_steps": 0, "policy_frozen": True}

        def close(self):
            pass

    monkeypatch.setattr(unisteer.adapt, "make_run", Fake)
    assert main(["adapt", "--task", "pick_spoon", "--robot", "sim-piper", "--runs", str(tmp_path)]) == 0
    assert seen["robot"] == "sim-piper" and seen["out"].name == "pick_spoon-unisteer-sim-piper-seed0"
    with pytest.raises(SystemExit) as err:
        main(["adapt", "--task", "pick_spoon", "--robot", "no-such-arm", "--runs", str(tmp_path)])
    assert err.value.code == 2 and "no-such-arm" in capsys.readouterr().err
