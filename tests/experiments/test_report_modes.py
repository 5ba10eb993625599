"""Two-mode evaluation records, Wilson intervals and human effort in the reproduction report;
old single-mode records still read."""

from __future__ import annotations

import json

import numpy as np
import pytest

from unisteer.eval import wilson
from unisteer.experiments.aggregate import eval_counts, human_effort, load_run
from unisteer.experiments.config import ExperimentPreset, Table1Config
from unisteer.experiments.plan import build_plan
from unisteer.experiments.report import build_report

# final Overall successes out of 20 per seed: (mode, sample)
FINAL = {"unisteer": [(11, 9), (14, 10), (18, 12)], "dsrl": [(6, 5), (6, 7), (12, 9)]}
BASE = (4, 3)  # the base policy: z = 0 / z ~ N(0, I)
HUMAN = {"unisteer": (120, 3, 9), "dsrl": (0, 0, 0)}  # per round: steps, interventions, chunks


def _counts(k: int) -> dict[str, int]:
    """Overall k of 20 split as ID / OOD (16 / 4): every OOD trial fails unless k > 16."""
    ood = max(0, k - 16)
    return {"id": k - ood, "ood": ood, "overall": k}


def _eval(mode_k: int, sample_k: int, env_steps: int, policy: str) -> dict:
    rec = {"kind": "eval", "eval/policy": policy, "eval/headline": "mode", "eval/trials": 20}
    for mode, k in (("mode", mode_k), ("sample", sample_k)):
        for split, n in (("id", 16), ("ood", 4), ("overall", 20)):
            c = _counts(k)[split]
            rec.update({f"eval/{mode}/{split}": c / n, f"eval/{mode}/{split}_successes": c})
            rec[f"eval/{mode}/{split}_trials"] = n
    rec.update({f"eval/{s}": rec[f"eval/mode/{s}"] for s in ("id", "ood", "overall")})
    return {**rec, "env_steps": env_steps, "train_seconds": env_steps / 10, "wall_seconds": env_steps}


def _round(n: int, method: str) -> dict:
    steps, interventions, chunks = HUMAN[method]
    human = method == "unisteer"
    return {
        "kind": "round",
        "round": n,
        "rollout/model_only": 2 if human else 4,
        "rollout/mixed": 1 if human else 0,
        "rollout/pure_human": 1 if human else 0,
        "human/steps": steps,
        "human/interventions": interventions,
        "human/chunks": chunks,
    }


@pytest.fixture
def two_mode(tmp_path):
    preset = ExperimentPreset(
        name="modes",
        seeds=(0, 1, 2),
        budget_env_steps={"pick_spoon": 300},
        table1=Table1Config(tasks=("pick_spoon",), methods=("unisteer", "dsrl")),
        tables=(1,),
    )
    plan = build_plan(preset)
    out = tmp_path / "exp"
    for spec in plan.runs:
        evals = [_eval(*BASE, 0, "base"), _eval(*FINAL[spec.method][spec.seed], 310, "adapted")]
        rounds = [_round(1, spec.method), _round(2, spec.method)]
        d = spec.run_dir(out)
        d.mkdir(parents=True)
        cfg = spec.config.to_dict()
        (d / "config.json").write_text(json.dumps(cfg))
        (d / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in [*evals, *rounds]))
        summary = {"config": cfg, "initial": evals[0], "final": evals[-1], "pure_human_per_round": 1.0}
        (d / "summary.json").write_text(json.dumps(summary))
    return plan, out


def test_both_modes_intervals_and_human_effort(two_mode, tmp_path):
    plan, out = two_mode
    results = tmp_path / "results"
    summary = build_report(plan, out, results)
    assert summary["headline"] == "mode"
    mode, sample = summary["modes"]["mode"], summary["modes"]["sample"]
    assert mode["unisteer"]["pick_spoon"]["overall"] == pytest.approx(43 / 60)
    assert sample["unisteer"]["pick_spoon"]["overall"] == pytest.approx(31 / 60)
    assert mode["initial"]["pick_spoon"]["overall"] == pytest.approx(4 / 20)
    assert sample["initial"]["pick_spoon"]["overall"] == pytest.approx(3 / 20)
    assert summary["unisteer"]["pick_spoon"]["overall"] == mode["unisteer"]["pick_spoon"]["overall"]
    # the interval pools the 3 x 20 trials of the seeds; the six runs' identical base evaluations
    # are one evaluation of 20 trials, not 120
    np.testing.assert_allclose(summary["intervals"]["unisteer"]["pick_spoon"]["overall"], wilson(43, 60))
    np.testing.assert_allclose(summary["intervals"]["initial"]["pick_spoon"]["overall"], wilson(4, 20))
    np.testing.assert_allclose(summary["intervals"]["unisteer"]["pick_spoon"]["ood"], wilson(2, 12))
    # human effort: totals over the two rounds of each run
    assert summary["human_effort"]["unisteer"]["pick_spoon"] == {
        "human_steps": 240.0,
        "human_chunks": 18.0,
        "interventions": 6.0,
    }
    assert summary["human_effort"]["dsrl"]["pick_spoon"]["human_steps"] == 0.0
    md = (results / "table1.md").read_text()
    lo, hi = wilson(43, 60)
    assert f"71.7 ± 17.6 (+51.7) [{100 * lo:.1f}, {100 * hi:.1f}]" in md
    assert "Headline mode: `mode`" in md and "headline mode: `mode`" in md
    assert "| pick_spoon | Overall | UniSteer | 71.7" in md  # the both-modes table
    lo_s, hi_s = wilson(31, 60)
    assert f"51.7 ± 7.6 (+36.7) [{100 * lo_s:.1f}, {100 * hi_s:.1f}]" in md  # sample vs initial sample
    assert "| pick_spoon | UniSteer | 71.7" in md and "| 240 ± 0 | 6.0 ± 0.0 | 18 ± 0 |" in md
    fig = json.loads((results / "figure3.json").read_text())
    curve = fig["success"]["env_steps"]["unisteer"]
    lo_end, hi_end = wilson(43, 60)
    assert curve["lo"][-1] == pytest.approx(lo_end) and curve["hi"][-1] == pytest.approx(hi_end)
    assert curve["lo"][0] == pytest.approx(wilson(12, 60)[0])  # the base policy's trials at step 0
    assert curve["human_per_run"] == {"human_steps": 240.0, "interventions": 6.0}
    assert fig["human_per_round"]["unisteer"] == {"human_steps": 120.0, "interventions": 3.0}


def test_old_single_mode_records_read_in_the_mode_they_were_made():
    base = {"eval/policy": "base", "eval/id": 0.25, "eval/ood": 0.0, "eval/overall": 0.2}
    adapted = {"eval/policy": "adapted", "eval/id": 0.75, "eval/ood": 0.5, "eval/overall": 0.7}
    assert eval_counts(base, "overall", mode="sample") == (4, 20)  # z ~ N(0, I)
    assert eval_counts(base, "overall", mode="mode") is None
    assert eval_counts(adapted, "id", mode="mode", method="unisteer") == (12, 16)  # the actor's mean
    assert eval_counts(adapted, "ood", mode="sample", method="dsrl") is None
    assert eval_counts(adapted, "overall", mode="sample", method="dagger") == (14, 20)  # DAgger sampled
    assert eval_counts(adapted, "overall") == (14, 20)  # the headline
    with pytest.raises(ValueError, match="mode"):
        eval_counts(adapted, "overall", mode="mean")


def test_human_effort_missing_keys_are_none(two_mode):
    plan, out = two_mode
    run = load_run(plan.runs[0].run_dir(out))
    assert human_effort(run)["human_steps"] is not None
    del run.rounds[0]["human/steps"]
    assert human_effort(run)["human_steps"] is None
