"""The simulated human: deterministic under a seed, takes over on deviation, respects its budget."""

import numpy as np
import pytest

from unisteer.envs import execute_chunk, make
from unisteer.human import SimulatedHuman, SimulatedHumanConfig, chunk_deviation


def _rollout(seed: int, cfg: SimulatedHumanConfig, chunks: int = 12):
    env = make("pick_spoon", shift=True)
    obs, _ = env.reset(seed=seed)
    human = SimulatedHuman("pick_spoon", cfg)
    human.begin_round(0)
    human.begin_episode(env)
    rng = np.random.default_rng(seed)
    log = []
    for _ in range(chunks):
        # A poor "policy": the current pose plus a random drift.
        u = env.unwrapped
        proposed = np.tile(np.concatenate([u.ee_pos, [0, 0, 0], [1.0]]), (16, 1))
        proposed[:, :3] += rng.normal(0, 0.02, 3)
        d = human.intervene(env, obs, proposed)
        chunk = proposed if d.chunk is None else d.chunk
        log.append((d.reason, None if d.chunk is None else d.chunk.copy()))
        res = execute_chunk(env, chunk)
        obs = res.obs
        if res.terminated or res.truncated:
            break
    env.close()
    return log, human


def test_deterministic_under_a_seed():
    cfg = SimulatedHumanConfig(action_noise=0.002, seed=7)
    a, _ = _rollout(0, cfg)
    b, _ = _rollout(0, cfg)
    assert [r for r, _ in a] == [r for r, _ in b]
    for (_, x), (_, y) in zip(a, b, strict=True):
        assert (x is None and y is None) or np.array_equal(x, y)
    assert any(c is not None for _, c in a), "the human never took over from a drifting policy"


def test_reaction_delay_and_budget():
    log, human = _rollout(0, SimulatedHumanConfig(reaction_chunks=2, budget_chunks_per_round=3, seed=0))
    reasons = [r for r, _ in log]
    first = next(i for i, (_, c) in enumerate(log) if c is not None)
    assert reasons[first - 2 : first] == ["reacting", "reacting"]
    assert sum(c is not None for _, c in log) == 3 and human.budget_left == 0


def test_pure_trajectory_is_all_human():
    env = make("pick_spoon", shift=True)
    obs, _ = env.reset(seed=1)
    human = SimulatedHuman("pick_spoon")
    human.begin_episode(env, pure=True)
    steps = 0
    while True:
        d = human.intervene(env, obs, np.zeros((16, 7)))
        assert d.chunk is not None and d.reason == "pure"
        res = execute_chunk(env, d.chunk)
        obs, steps = res.obs, steps + res.steps
        if res.terminated or res.truncated:
            break
    assert res.terminated, "a pure expert trajectory should succeed"
    env.close()


def test_deviation_measure():
    a = np.zeros((16, 7))
    b = a.copy()
    b[:, 0] = 0.03
    b[:, 6] = 1.0
    assert chunk_deviation(a, b) == pytest.approx((0.03, 1.0))


@pytest.mark.parametrize(
    "bad",
    [
        dict(deviation_threshold=0),
        dict(min_chunks=0),
        dict(min_chunks=5, max_chunks=2),
        dict(budget_chunks_per_round=-1),
    ],
)
def test_bad_config_raises(bad):
    with pytest.raises(ValueError):
        SimulatedHumanConfig(**bad)
