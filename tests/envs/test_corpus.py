"""The generalist's corpus: placements over the workspace, the evaluation's OOD placements held out."""

from __future__ import annotations

import numpy as np
import pytest

from unisteer.envs import TASKS, task_class
from unisteer.envs.corpus import (
    CORPUS_REGIONS,
    NEUTRAL,
    CorpusConfig,
    draw_placement,
    generate_task_corpus,
    held_out,
    holdout_region,
    ood_bands,
    variant_ranges,
)
from unisteer.envs.layouts import OOD


@pytest.mark.parametrize("task", list(TASKS))
def test_every_evaluation_ood_trial_is_held_out(task):
    """The protocol's OOD cells and their jittered trials (several seeds, more trials) all lie in
    the held-out set, so a corpus that avoids the set never holds them."""
    cls = task_class(task)
    ood = [t for seed in (0, 1, 7) for t in cls.eval_trials(seed=seed, n_trials=40) if t.split == OOD]
    ood += [cls.ood_region.sample(np.random.default_rng(i)) for i in range(200)]
    assert ood
    for trial in ood:
        placement = getattr(trial, "placement", trial)
        assert held_out(cls, placement), (task, placement)


@pytest.mark.parametrize("task", list(TASKS))
def test_corpus_placements_avoid_the_held_out_set_and_cover_more_than_id(task):
    """5,000 corpus draws: none held out, the objects apart, and the draws reach well beyond the
    ID region (a corpus that only repeated the demonstrations would not be a broad prior)."""
    cls, spec = task_class(task), CORPUS_REGIONS[task]
    rng = np.random.default_rng(0)
    draws = [draw_placement(task, rng) for _ in range(5000)]
    assert not any(held_out(cls, p) for p in draws)
    assert all(spec.valid(p) for p in draws)
    outside_id = np.mean([not cls.id_region.contains(p) for p in draws])
    assert outside_id > 0.5, outside_id
    # the held-out band is not empty of neighbours: corpus draws come within 5 cm / 0.3 rad of it
    grown = holdout_region(cls)
    near = [
        p for p in draws
        if all(lo - (0.3 if n.endswith("yaw") else 0.05) <= p[n] <= hi + (0.3 if n.endswith("yaw") else 0.05)
               for n, (lo, hi) in grown.bounds.items())
    ]
    assert near


def test_a_held_out_placement_is_rejected():
    cls = task_class("pick_spoon")
    inside = {"x": 0.0, "y": -0.12, "yaw": 1.3, "tilt": 0.0}
    assert held_out(cls, inside)
    assert held_out(cls, {**inside, "yaw": 1.65})  # within the 0.1 rad margin
    assert not held_out(cls, {**inside, "yaw": 0.3})  # the yaw alone is not held out


@pytest.mark.parametrize("task", ["pick_spoon", "stack_blocks"])
def test_generated_episodes_are_varied_successes_outside_the_held_out_set(task):
    corpus = generate_task_corpus(task, CorpusConfig(episodes_per_task=4, seed=3), progress=False)
    cls = task_class(task)
    assert len(corpus.episodes) == 4 and corpus.attempts >= 4
    for ep in corpus.episodes:
        assert ep.meta["success"] and not held_out(cls, ep.meta["placement"])
        assert ep.states.shape[1] == cls(shift=False).state_dim and len(ep.actions) == len(ep.states)
    speeds = {round(ep.meta["style"]["speed"], 6) for ep in corpus.episodes}
    scales = {round(ep.meta["variant"]["object_scale"], 6) for ep in corpus.episodes}
    assert len(speeds) == 4 and len(scales) == 4


def test_corpus_config_is_validated():
    with pytest.raises(ValueError, match="perturb_prob"):
        CorpusConfig(perturb_prob=1.5)
    with pytest.raises(ValueError, match="perturb_steps"):
        CorpusConfig(perturb_steps=(5, 2))


@pytest.mark.parametrize("task", list(TASKS))
def test_the_strict_corpus_holds_out_the_ood_bands_and_the_deployment_conditions(task):
    """Strict: no draw has an OOD-defining parameter in its OOD band (not even the marginals), the
    protocol's OOD trials are held out, and the variants avoid the deployment shift's side."""
    cls = task_class(task)
    bands = ood_bands(cls)
    assert bands  # every task's OOD split is defined by at least one parameter
    rng = np.random.default_rng(1)
    for _ in range(2000):
        p = draw_placement(task, rng, strict=True)
        assert not any(lo <= p[n] <= hi for n, (lo, hi) in bands.items()), p
    for trial in cls.eval_trials(seed=0, n_trials=40):
        if trial.split == OOD:
            assert held_out(cls, trial.placement, strict=True)
    cfg = cls.default_config()
    deploy = cfg.shift.at(cfg.shift_scale)
    for name, (lo, hi) in variant_ranges(cls, away=True).items():
        d, n = getattr(deploy, name), NEUTRAL[name]
        assert lo <= n <= hi
        assert not (lo < d < hi and d != n), (name, d, lo, hi)  # the deployment value is outside
