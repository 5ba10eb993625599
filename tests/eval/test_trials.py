"""Every trial differs (seeded jitter + actuation noise), the same for every agent; --trials; Wilson."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from unisteer.cli import main
from unisteer.envs import ID, OOD, TASKS, make, task_class
from unisteer.envs.layouts import EvalProtocol, Region, check_trials, jitter_placement
from unisteer.eval import evaluate, wilson
from unisteer.eval.intervals import format_interval


class Recorder:
    """A deterministic agent (always the same target chunk) that records what it observed."""

    def __init__(self):
        self.seen: list[list[np.ndarray]] = []

    def reset(self, env):
        self.seen.append([])

    def act_chunk(self, obs, env):
        self.seen[-1].append(obs["state"].copy())
        return np.tile([0.0, 0.0, 0.05, 0.0, 0.0, 0.0, 0.0], (8, 1))


@pytest.mark.parametrize("task", sorted(TASKS))
def test_trials_jitter_inside_their_region_and_repeat_identically(task):
    cls = task_class(task)
    trials = cls.eval_trials(seed=0)
    proto = cls.protocol
    assert len(trials) == 20 and trials == cls.eval_trials(seed=0)  # the same list for every caller
    for t in trials:
        region = cls.region(t.split)
        assert region.contains(t.placement), (t.index, t.placement)
        for name in region.bounds:
            half = proto.jitter_rad if name.endswith("yaw") else proto.jitter_m
            assert abs(t.placement[name] - t.nominal[name]) <= half + 1e-12
        for name in region.choices:
            assert t.placement[name] == t.nominal[name]
    # every trial is a different layout, and the two repeats of a cell share its nominal placement
    keys = {tuple(sorted(t.placement.items())) for t in trials}
    assert len(keys) == 20
    if proto.repeats == 2:
        for a, b in zip(trials[::2], trials[1::2], strict=True):
            assert a.placement_index == b.placement_index and a.nominal == b.nominal
            assert a.placement != b.placement
    assert cls.eval_trials(seed=5) != trials  # the jitter comes from the trial seed


def test_jitter_is_clamped_into_the_region_at_its_corners():
    region = Region(bounds={"x": (0.0, 0.01), "yaw": (-0.1, 0.1)}, choices={"tilt": (0.0, 1.0)})
    rng = np.random.default_rng(0)
    for corner in ({"x": 0.0, "yaw": -0.1, "tilt": 1.0}, {"x": 0.01, "yaw": 0.1, "tilt": 0.0}):
        for _ in range(200):
            p = jitter_placement(corner, region, rng, jitter_m=0.05, jitter_rad=0.5)
            assert region.contains(p) and p["tilt"] == corner["tilt"]
    with pytest.raises(ValueError, match="jitter"):
        jitter_placement(corner, region, rng, jitter_m=-1.0, jitter_rad=0.0)


def test_a_deterministic_agents_two_repeats_differ_and_every_agent_meets_the_same_trials():
    trials = task_class("pick_spoon").eval_trials(seed=0)[:2]  # the two repeats of cell 0
    agent = Recorder()
    report = evaluate("pick_spoon", agent, trials=trials, progress=False, episode_seconds=1.0)
    first, second = (np.stack(s) for s in agent.seen)
    assert not np.allclose(first[0], second[0])  # a different initial layout
    assert report.trials[0].placement != report.trials[1].placement
    # a second run (another agent instance) sees bit-identical trials and noise
    again = Recorder()
    evaluate("pick_spoon", again, trials=trials, progress=False, episode_seconds=1.0)
    for a, b in zip(agent.seen, again.seen, strict=True):
        np.testing.assert_array_equal(np.stack(a), np.stack(b))
    # the old protocol (no jitter, no noise) made the repeats bit-identical: the check can fail
    flat = [replace(t, placement=t.nominal) for t in trials]
    old = Recorder()
    evaluate("pick_spoon", old, trials=flat, progress=False, episode_seconds=1.0, action_noise=0.0)
    np.testing.assert_array_equal(np.stack(old.seen[0]), np.stack(old.seen[1]))


def test_actuation_noise_is_seeded_and_off_by_default():
    placement = task_class("stack_blocks").eval_trials()[0].placement
    action = np.r_[0.05, 0.02, 0.1, 0.0, 0.0, 0.0, 1.0]

    def roll(seed, **overrides):
        env = make("stack_blocks", **overrides)
        env.reset(seed=seed, options={"placement": placement})
        for _ in range(10):
            env.step(action)
        out = env.state_vector()
        env.close()
        return out

    clean = roll(0)
    np.testing.assert_array_equal(clean, roll(1))  # training default: the seed draws nothing
    noisy = roll(0, action_noise=0.002)
    np.testing.assert_array_equal(noisy, roll(0, action_noise=0.002))  # seeded
    assert not np.allclose(noisy, clean) and not np.allclose(noisy, roll(1, action_noise=0.002))
    with pytest.raises(ValueError, match="action_noise"):
        make("stack_blocks", action_noise=-0.1)


def test_trial_counts_scale_with_the_same_split():
    cls = task_class("insert_square")
    trials = cls.eval_trials(n_trials=40)
    assert len(trials) == 40 and [t.split for t in trials].count(OOD) == 8
    assert [t.placement_index for t in trials[:5]] == [0, 0, 0, 0, 1]
    assert len({t.placement_index for t in trials}) == 10
    towel = task_class("fold_towel").eval_trials(n_trials=60)
    assert len(towel) == 60 and all(t.split == ID for t in towel)
    assert len({t.placement_index for t in towel}) == 60
    for bad in (0, 10, 30, -20, 2.5):
        with pytest.raises(ValueError, match="multiple of 20"):
            check_trials(bad)
        with pytest.raises(ValueError, match="multiple of 20"):
            cls.eval_trials(n_trials=bad)
    assert EvalProtocol(n_id=1, n_ood=1, repeats=1).with_trials(4).n_trials == 4


def test_eval_command_trials(capsys, monkeypatch):
    with pytest.raises(SystemExit) as exc:
        main(["eval", "--task", "pick_spoon", "--trials", "30"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "--trials: must be a positive multiple of 20" in err
    # a 2-trial protocol scaled to 40 keeps the command quick: 1 ID + 1 OOD cell, 20 repeats each
    monkeypatch.setattr(TASKS["insert_square"], "protocol", EvalProtocol(n_id=1, n_ood=1, repeats=1))
    code = main(["eval", "--task", "insert_square", "--trials", "40", "--json", "--no-progress"])
    data = json.loads(capsys.readouterr().out)
    assert code == 0 and len(data["trials"]) == 40 and data["counts"]["ood"] == [data["counts"]["ood"][0], 20]
    assert data["intervals"]["overall"] == list(wilson(*data["counts"]["overall"]))


def test_wilson_known_values():
    # Newcombe (1998), Table I: 81/263 -> 0.2553-0.3662, 15/148 -> 0.0624-0.1605, 0/10 -> 0-0.2775
    np.testing.assert_allclose(wilson(81, 263), (0.2553, 0.3662), atol=5e-5)
    np.testing.assert_allclose(wilson(15, 148), (0.0624, 0.1605), atol=5e-5)
    np.testing.assert_allclose(wilson(0, 10), (0.0, 0.2775), atol=5e-5)
    np.testing.assert_allclose(wilson(1, 29), (0.0061, 0.1718), atol=5e-5)
    lo, hi = wilson(20, 20)
    assert hi == 1.0 and lo == pytest.approx(0.8389, abs=5e-5)
    assert wilson(10, 20) == pytest.approx((0.2993, 0.7007), abs=5e-5)
    lo90, hi90 = wilson(10, 20, z=1.645)
    assert lo90 > 0.2993 and hi90 < 0.7007  # a narrower interval at 90 %
    assert format_interval(8, 20) == "[21.9, 61.3]"
    for bad in ((3, 2), (-1, 5), (1, 0), (1.5, 4)):
        with pytest.raises(ValueError):
            wilson(*bad)
