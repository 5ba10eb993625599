"""The simulated human: takes over on failures it can see, not on small disagreements; seeded."""

import numpy as np
import pytest

from unisteer.envs import execute_chunk, make
from unisteer.envs.experts import make_expert
from unisteer.human import SimulatedHuman, SimulatedHumanConfig, chunk_deviation

EAGER = dict(reaction_chunks=0, action_noise=0.0, reaction_delay=0, speed_jitter=0.0)


def _hold(u, *, openness: float, dz: float = 0.0) -> np.ndarray:
    """A "policy" chunk that holds the current target (shifted up by ``dz`` m)."""
    pose = np.concatenate([u.target_pos + [0, 0, dz], [0, 0, 0], [openness]])
    return np.tile(pose, (16, 1))


def _drive(env, human, policy, chunks: int, obs=None):
    """Run ``chunks`` chunks, the human deciding on each ``policy(u)`` proposal; returns the log."""
    log = []
    for _ in range(chunks):
        u = env.unwrapped
        proposed = policy(u)
        d = human.intervene(env, obs, proposed)
        log.append((d.reason, None if d.chunk is None else d.chunk.copy(), u.grasping("spoon")))
        res = execute_chunk(env, proposed if d.chunk is None else d.chunk)
        obs = res.obs
        if res.terminated or res.truncated:
            break
    return log


def _setup(env_seed: int = 0, **cfg):
    env = make("pick_spoon", shift=True)
    env.reset(seed=env_seed)
    human = SimulatedHuman("pick_spoon", SimulatedHumanConfig(**{**EAGER, **cfg}))
    human.begin_round(0)
    human.begin_episode(env)
    return env, human


def test_small_disagreement_is_left_alone():
    """The expert's plan with a fresh ~2.5 cm (std per axis) offset every chunk
    (the old rule fired at 3 cm mean
    distance) makes progress: no takeover over the whole episode, and the task gets solved."""
    env, human = _setup(env_seed=3)
    expert = make_expert("pick_spoon")
    rng = np.random.default_rng(0)
    offsets = []

    def sloppy(u):
        chunk = expert.plan_chunk(u, 16)
        offsets.append(rng.normal(0, 0.025, 2))
        chunk[:, :2] += offsets[-1]
        return chunk

    log = _drive(env, human, sloppy, 19)
    assert all(c is None for _, c, _ in log), [r for r, _, _ in log]
    assert env.unwrapped._success_now()
    assert max(np.linalg.norm(o) for o in offsets) > 0.03  # the old 3 cm rule would have fired
    env.close()


def test_missed_grasp_is_taken_over_and_handed_back_once_held():
    env, human = _setup()
    # the "policy" shuts the gripper in free space at the start position
    log = _drive(env, human, lambda u: _hold(u, openness=0.0), 12)
    reasons = [r for r, _, _ in log]
    assert reasons[0] == "" and "missed_grasp" in reasons, reasons
    first = reasons.index("missed_grasp")
    assert "handback" in reasons[first:], reasons
    back = first + reasons[first:].index("handback")
    assert log[back][2], "the human handed back before the spoon was held again"
    assert back - first >= human.config.min_chunks
    env.close()


def test_drop_is_taken_over():
    env, human = _setup()
    expert = make_expert("pick_spoon")
    for _ in range(10):  # the expert's own plan, chunk by chunk, until the spoon is held
        ((reason, chunk, _),) = _drive(env, human, lambda u: expert.plan_chunk(u, 16), 1)
        assert chunk is None, f"the human took over an expert run ({reason})"
        if env.unwrapped.grasping("spoon"):
            break
    assert env.unwrapped.grasping("spoon")
    log = _drive(env, human, lambda u: _hold(u, openness=1.0, dz=0.02), 3)
    assert [r for r, _, _ in log][1] == "dropped"
    env.close()


def test_off_course_and_stall():
    env, human = _setup()
    log = _drive(env, human, lambda u: _hold(u, openness=1.0, dz=0.10), 2)
    assert [r for r, _, _ in log] == ["off_course", "continue"]  # its chunk heads 10 cm up, away
    env, human = _setup(stall_chunks=3)
    log = _drive(env, human, lambda u: _hold(u, openness=1.0), 5)
    assert [r for r, _, _ in log] == ["", "", "", "stall", "continue"]
    env.close()


def test_reaction_delay_and_budget():
    env, human = _setup(reaction_chunks=2, budget_chunks_per_round=2)
    log = _drive(env, human, lambda u: _hold(u, openness=0.0), 8)
    reasons = [r for r, _, _ in log]
    assert reasons[:5] == ["", "reacting", "reacting", "missed_grasp", "continue"], reasons
    assert sum(c is not None for _, c, _ in log) == 2 and human.budget_left == 0
    assert reasons[5:] == ["handback"] + ["budget"] * (len(reasons) - 6)


def _human_chunks(seed: int, **cfg):
    env, human = _setup(seed=seed, **cfg)
    log = _drive(env, human, lambda u: _hold(u, openness=0.0), 6)
    env.close()
    return [c for _, c, _ in log if c is not None]


def test_imperfections_are_seeded_and_on_by_default():
    d = SimulatedHumanConfig()
    assert d.reaction_chunks >= 1 and d.action_noise > 0 and d.speed_jitter > 0 and d.reaction_delay > 0
    noisy = dict(action_noise=0.004, speed_jitter=0.3, reaction_delay=2)
    a, b, c = _human_chunks(7, **noisy), _human_chunks(7, **noisy), _human_chunks(8, **noisy)
    clean = _human_chunks(7)
    assert len(a) == len(b) > 0
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not np.array_equal(a[0], c[0]) and not np.array_equal(a[0], clean[0])
    # fresh noise every chunk (not the same draw replayed)
    assert not np.allclose(np.diff(a[0][:, :3], axis=0)[:4], np.diff(a[1][:, :3], axis=0)[:4])


def test_pure_trajectory_is_all_human():
    env = make("pick_spoon", shift=True)
    obs, _ = env.reset(seed=1)
    human = SimulatedHuman("pick_spoon")
    human.begin_episode(env, pure=True)
    while True:
        d = human.intervene(env, obs, np.zeros((16, 7)))
        assert d.chunk is not None and d.reason == "pure"
        res = execute_chunk(env, d.chunk)
        obs = res.obs
        if res.terminated or res.truncated:
            break
    assert res.terminated, "a pure (imperfect) expert trajectory should succeed"
    env.close()


def test_state_dict_round_trip_reproduces_the_next_chunks():
    env, human = _setup(action_noise=0.004)
    _drive(env, human, lambda u: _hold(u, openness=0.0), 2)
    state = human.state_dict()
    first = human._plan(env.unwrapped)
    human.load_state_dict(state)
    assert np.array_equal(first, human._plan(env.unwrapped))


def test_deviation_measure():
    a = np.zeros((16, 7))
    b = a.copy()
    b[:, 0] = 0.03
    b[:, 6] = 1.0
    assert chunk_deviation(a, b) == pytest.approx((0.03, 1.0))


@pytest.mark.parametrize(
    "bad",
    [
        dict(off_course_distance=0),
        dict(min_chunks=0),
        dict(min_chunks=5, max_chunks=2),
        dict(budget_chunks_per_round=-1),
        dict(speed_jitter=1.0),
        dict(action_noise=-0.1),
    ],
)
def test_bad_config_raises(bad):
    with pytest.raises(ValueError, match="SimulatedHumanConfig"):
        SimulatedHumanConfig(**bad)
