"""A real ``unisteer adapt`` run, SIGKILLed at random moments and resumed, ends as a straight run.

The harness is the soak benchmark's (``benchmarks/soak_resume.py``, 50 kills); here 2 kills of a
small run, each at a random moment after the piece's first new checkpoint, so that every kill
lands inside a later round (bounded: every piece has a timeout, the kills are counted).
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest


def _soak_module():
    path = Path(__file__).resolve().parents[2] / "benchmarks" / "soak_resume.py"
    spec = importlib.util.spec_from_file_location("soak_resume", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
def test_sigkilled_run_resumes_to_the_straight_run(tmp_path, runs_dir, base_policy_dir):
    soak = _soak_module()
    res = soak.soak(tmp_path, runs_dir, kills=2, budget=1400, kill_seed=3, timeout=300, after_checkpoint=1.0)
    assert res["kills"] == 2
    rounds = res["resumed_from_rounds"]  # each resume continued from a later checkpoint than the last
    assert len(rounds) == 2 and rounds[0] >= 1 and rounds == sorted(set(rounds)), rounds
    assert res["records_straight"] > 0
    assert res["lost"] == 0 and res["duplicated"] == 0
    assert res["records_killed"] == res["records_straight"]
    assert res["metrics_identical"], res["metric_records_differing"]
    rs = res["resume_summary"]
    assert rs["replay_mismatched"] == 0  # every regenerated record equals its set-aside copy
