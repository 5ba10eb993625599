"""A person on a takeover device in the adaptation loop (``AdaptConfig.takeover_device``,
``unisteer adapt --human NAME``): the device's chunks are executed and journaled as corrections,
and a resume keeps the corrections a person gave after the last checkpoint (a person cannot replay
a round) instead of setting them aside."""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass

import numpy as np
import pytest

from tests.adapt.test_loop import _run
from unisteer.adapt import Adaptation
from unisteer.adapt.config import AdaptConfig
from unisteer.adapt.metrics import read_metrics
from unisteer.cli import main
from unisteer.human.devices import DEVICES, Command
from unisteer.rl.journal import scan_journal

SMALL = dict(
    task="pick_spoon", base="task", episodes_per_round=3, warmup_episodes=1, eval_every_rounds=1000,
    utd_ratio=2, burst_updates=0, sft_updates_per_chunk=2, pure_human_per_round=1,
)


@dataclass
class ScriptedConfig:
    period: int = 4
    """Boundaries per cycle; the device is engaged on the first ``engaged`` of every cycle."""
    engaged: int = 2


class ScriptedDevice:
    """A recorded operator: engaged on boundaries ``0 .. engaged-1`` of every ``period``, pushing
    the TCP up at half speed; counts its reads and engaged reads."""

    name = "scripted"

    def __init__(self, config: ScriptedConfig) -> None:
        if config.engaged > config.period:
            raise ValueError("engaged cannot exceed period")
        self.config = config
        self.reads = self.engaged_reads = self.opens = 0

    def open(self) -> None:
        self.opens += 1

    def read(self) -> Command:
        on = self.reads % self.config.period < self.config.engaged
        self.reads += 1
        self.engaged_reads += on
        return Command(engaged=on, velocity=np.array([0.0, 0.0, 0.5, 0.0, 0.0, 0.0]))

    def close(self) -> None:
        pass


@pytest.fixture
def scripted(monkeypatch):
    monkeypatch.setitem(DEVICES, "scripted", (ScriptedDevice, ScriptedConfig))


def test_config_checks_the_device_and_its_options(scripted):
    with pytest.raises(ValueError, match="unknown takeover device 'nosuch'"):
        AdaptConfig(takeover_device="nosuch")
    with pytest.raises(ValueError, match="uses no human"):
        AdaptConfig(method="dsrl", takeover_device="scripted")
    with pytest.raises(ValueError, match="unknown options"):
        AdaptConfig(takeover_device="scripted", takeover_options={"bogus": 1})
    with pytest.raises(ValueError, match="engaged cannot exceed period"):
        AdaptConfig(takeover_device="scripted", takeover_options={"engaged": 5})
    with pytest.raises(ValueError, match="need a takeover_device"):
        AdaptConfig(takeover_options={"engaged": 1})
    options = {"engaged": 1, "teleop": {"max_lin_speed": 0.1}}
    cfg = AdaptConfig(takeover_device="scripted", takeover_options=options)
    source = cfg.takeover_source(horizon=16)
    assert source.device.config.engaged == 1 and source.config.max_lin_speed == 0.1
    assert source.replayable is False


@pytest.mark.slow
def test_a_persons_chunks_are_journaled_and_a_resume_keeps_those_after_the_checkpoint(
    tmp_path, base_policy, scripted, no_evaluation
):
    """Round 1 with a scripted person: every chunk they give is executed, counted and journaled.
    Then a kill after round 2's corrections but before its checkpoint (round 1's run directory with
    round 2's journal): a resume keeps those rows (counted as kept) and sets nothing aside, as a
    person cannot replay the round (the simulated human's set-aside is test_loop's)."""
    cfg = AdaptConfig(method="unisteer", total_env_steps=2000, seed=0, takeover_device="scripted", **SMALL)
    straight = tmp_path / "straight"
    run = _run(cfg, straight, base_policy, rounds=1)
    device = run.human.device
    assert device.opens == 1  # opened once, at the first episode
    (record,) = read_metrics(straight, "round")
    # every chunk the person gave was executed and counted: the engaged reads, plus the chunks of
    # the pure episode (a pure episode is the person's whether or not they are engaged)
    assert record["human/chunks"] == run.human.counters["chunks"] > device.engaged_reads > 0
    assert record["rollout/pure_human"] == 1 and record["human/interventions"] > 0
    rows_at_checkpoint = scan_journal(straight / "demo_buffer.journal").rows
    assert rows_at_checkpoint == run.demo_buffer.num_added > 0  # every correction is in the journal
    assert json.loads((straight / "config.json").read_text())["takeover_device"] == "scripted"

    killed = tmp_path / "killed"
    shutil.copytree(straight, killed)
    _run(cfg, straight, base_policy, rounds=1, resume=True)  # round 2, with its checkpoint
    rows_after_round2 = scan_journal(straight / "demo_buffer.journal").rows
    assert rows_after_round2 > rows_at_checkpoint
    shutil.copy(straight / "demo_buffer.journal", killed / "demo_buffer.journal")

    run = Adaptation(cfg, killed, policy=base_policy, resume=True, progress=False)
    try:
        assert run.demo_buffer.num_added == rows_after_round2  # nothing set aside
        assert not list(killed.glob("demo_buffer.journal.aside-*"))
        event = [json.loads(line) for line in (killed / "resume.jsonl").read_text().splitlines()][-1]
        assert event["kept"] == rows_after_round2 - rows_at_checkpoint and event["set_aside"] == 0
        run.run(max_rounds=1)  # the replayed round adds the person's new corrections after them
        assert scan_journal(killed / "demo_buffer.journal").rows > rows_after_round2
    finally:
        run.close()
    resumes = read_metrics(killed, "resume")
    assert resumes[-1]["resume/kept_rows"] == rows_after_round2 - rows_at_checkpoint


@pytest.mark.slow
def test_cli_runs_a_person_on_a_real_sdl_gamepad(tmp_path, runs_dir, base_policy_dir):
    """``unisteer adapt --human gamepad`` on SDL's virtual joystick (the real pygame path): RB held
    and the right stick up, so the person acts on every chunk; each is a journaled correction."""
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    from tests.human.devices.test_gamepad import VirtualPad, pygame

    pad = VirtualPad()
    try:
        pad.button(5, True)
        pad.axis(4, -0.5)
        out = tmp_path / "run"
        rc = main([
            "adapt", "--task", "pick_spoon", "--budget", "300", "--runs", str(runs_dir), "--out", str(out),
            "--no-progress", "--human", "gamepad", "--human-set", "teleop.max_lin_speed=0.05",
            "--set", "base=task", "--set", "episodes_per_round=2", "--set", "warmup_episodes=1",
            "--set", "sft_updates_per_chunk=1", "--set", "utd_ratio=1", "--set", "burst_updates=0",
        ])
    finally:
        pad.unplug()
        pygame.quit()
    assert rc == 0
    rounds = [r for r in read_metrics(out, "round")]
    assert rounds and all(r["human/chunk_fraction"] == 1.0 for r in rounds)
    assert scan_journal(out / "demo_buffer.journal").rows > 0
    saved = json.loads((out / "config.json").read_text())
    assert saved["takeover_device"] == "gamepad"
    assert saved["takeover_options"] == {"teleop": {"max_lin_speed": 0.05}}


def test_cli_a_missing_device_is_one_line_and_creates_nothing(tmp_path, capsys):
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    out = tmp_path / "run"
    rc = main(["adapt", "--task", "pick_spoon", "--out", str(out), "--human", "gamepad",
               "--human-set", "index=7"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.count("\n") == 0 and "no joystick 7" in err
    assert not out.exists()
