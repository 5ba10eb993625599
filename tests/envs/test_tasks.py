"""One test module over every registered task (MuJoCo Playground style)."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest

from unisteer.envs import GYM_IDS, ID, OOD, TASKS, execute_chunk, make
from unisteer.envs.experts import make_expert

TASK_NAMES = sorted(TASKS)


def run_expert(env, expert, placement) -> bool:
    env.reset(seed=0, options={"placement": placement})
    expert.reset(env)
    while True:
        _, _, terminated, truncated, _ = env.step(expert.act(env))
        if terminated or truncated:
            return terminated


@pytest.fixture(params=TASK_NAMES)
def task(request) -> str:
    return request.param


def test_create_reset_step_shapes(task):
    env = make(task, seed=0)
    obs, info = env.reset(seed=1)
    assert set(obs) == {"state"}
    assert obs["state"].shape == (env.state_dim,) and obs["state"].dtype == np.float32
    assert env.observation_space.contains(obs)
    assert env.action_space.shape == (7,)
    assert env.config.timestep <= 0.002
    action = np.concatenate([env.ee_pos, [0.0, 0.0, 0.3], [0.5]])
    obs, reward, terminated, truncated, info = env.step(action)
    assert np.all(np.isfinite(obs["state"]))
    assert reward == 0.0 and not terminated and not truncated
    assert {"success", "clipped", "n_clipped", "step"} <= set(info)


def test_image_mode(task):
    env = make(task, obs_mode="image", image_size=32, seed=0)
    obs = env.get_obs()
    assert obs["state"].shape == (7,) and obs["state"].dtype == np.float32
    for cam in ("side", "wrist"):
        assert obs[cam].shape == (32, 32, 3) and obs[cam].dtype == np.uint8
        assert obs[cam].std() > 1.0  # not a blank frame
    res = execute_chunk(env, np.tile(np.r_[env.ee_pos, 0, 0, 0, 1.0], (4, 1)))
    assert res.steps == 4 and res.obs["side"].shape == (32, 32, 3)
    env.close()


def test_same_seed_same_rollout(task):
    rollouts = []
    for _ in range(2):
        env = make(task)
        obs, _ = env.reset(seed=123)
        rng = np.random.default_rng(0)
        states = [obs["state"]]
        for _ in range(10):
            a = np.concatenate(
                [env.ee_pos + rng.normal(0, 0.02, 3), [0, 0, rng.normal(0, 0.3)], [rng.uniform()]]
            )
            states.append(env.step(a)[0]["state"])
        rollouts.append(np.stack(states))
    np.testing.assert_array_equal(rollouts[0], rollouts[1])


def test_bad_actions(task):
    env = make(task, seed=0)
    for bad in (np.full(7, np.nan), np.r_[0, 0, np.inf, 0, 0, 0, 1]):
        with pytest.raises(ValueError):
            env.step(bad)
    with pytest.raises(ValueError):
        env.step(np.zeros(6))
    with pytest.raises(ValueError):
        execute_chunk(env, np.r_[np.zeros((2, 7)), np.full((1, 7), np.nan)])
    assert env.step_count == 0  # nothing ran
    _, _, _, _, info = env.step(np.array([5.0, 0.0, -3.0, 0.0, 0.0, 0.0, 2.0]))
    assert info["clipped"] and info["n_clipped"] == 1
    _, _, _, _, info = env.step(np.concatenate([env.ee_pos, [0, 0, 0, 1]]))
    assert not info["clipped"] and info["n_clipped"] == 1
    # the target moved with the velocity limit, no teleport
    assert np.linalg.norm(env.target_pos - env.config.home_pos) <= 2 * env.config.max_lin_speed / 30 + 1e-9


def test_time_limit_truncates(task):
    env = make(task, episode_seconds=0.2, seed=0)
    hold = np.concatenate([env.ee_pos, [0, 0, 0, 1]])
    res = execute_chunk(env, np.tile(hold, (20, 1)))
    assert res.truncated and not res.terminated and res.steps == env.config.max_steps == 6


def test_regions_and_protocol(task):
    cls = TASKS[task]
    placements = cls.eval_placements()
    trials = cls.eval_trials(seed=0)
    assert len(trials) == 20
    for split, p in placements:
        assert cls.region(split).contains(p)
        other = cls.region(OOD if split == ID else ID)
        assert not other.contains(p), "ID and OOD regions must be disjoint"
    assert placements == cls.eval_placements()  # fixed
    assert len({t.seed for t in trials}) == 20
    assert gymnasium.spec(GYM_IDS[task]) is not None


@pytest.mark.parametrize("split", [ID, OOD])
def test_expert_succeeds(task, split):
    cls = TASKS[task]
    env = make(task)  # deployment shift on
    placement = cls.region(split).sample(np.random.default_rng(7))
    assert run_expert(env, make_expert(task), placement)


def test_expert_plan_chunk_is_side_effect_free(task):
    env = make(task, seed=3)
    expert = make_expert(task, action_noise=0.002, reaction_delay=2, seed=0)
    for _ in range(5):
        env.step(expert.act(env))
    before = env.state_vector().copy(), env.step_count
    plan = expert.plan_chunk(env, horizon=16)
    assert plan.shape == (16, 7) and np.all(np.isfinite(plan))
    np.testing.assert_array_equal(env.state_vector(), before[0])
    assert env.step_count == before[1]


def test_gymnasium_make(task):
    env = gymnasium.make(GYM_IDS[task])
    obs, _ = env.reset(seed=0)
    assert obs["state"].shape == (env.unwrapped.state_dim,)


def test_expert_takes_over_mid_episode(task):
    """A 'failing policy' wanders above the scene for a while, then the expert takes over."""
    env = make(task, seed=11)
    rng = np.random.default_rng(0)
    for _ in range(20):
        env.step(
            np.r_[rng.uniform(-0.15, 0.15, 2), rng.uniform(0.1, 0.2), 0, 0, rng.uniform(-1, 1), rng.uniform()]
        )
    expert = make_expert(task)
    while True:
        _, _, terminated, truncated, _ = env.step(expert.act(env))
        if terminated or truncated:
            break
    assert terminated
