"""The deployment shift's perception bias: what the state observation reports, and nothing else."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from unisteer.envs import TASKS, make
from unisteer.envs.base import PROPRIO_DIM
from unisteer.envs.geometry import quat_from_yaw, quat_mul, rot6d_from_quat
from unisteer.envs.registry import task_class
from unisteer.envs.shift import ShiftSpec

TASK_NAMES = sorted(TASKS)


def _env_with_bias(task: str, bias: tuple[float, float, float, float]):
    cls = task_class(task)
    config = cls.default_config()
    config = dataclasses.replace(config, shift=dataclasses.replace(config.shift, pose_bias=bias))
    return cls(config, shift=True)


@pytest.mark.parametrize("task", TASK_NAMES)
def test_every_task_declares_a_perception_bias(task):
    env = make(task)
    assert np.abs(env.shift.pose_bias[:3]).max() > 0.005  # at least 5 mm somewhere
    assert make(task, shift=False).shift.pose_bias == (0.0, 0.0, 0.0, 0.0)


@pytest.mark.parametrize("task", TASK_NAMES)
def test_bias_offsets_perceived_positions_only(task):
    scale = task_class(task).default_config().shift_scale
    bias = (0.03 / scale, -0.02 / scale, 0.01 / scale, 0.0)  # (3, -2, 1) cm at the task's magnitude
    biased, exact = _env_with_bias(task, bias), _env_with_bias(task, (0.0, 0.0, 0.0, 0.0))
    placement = task_class(task).eval_placements()[0][1]
    ob, _ = biased.reset(seed=3, options={"placement": placement})
    oe, _ = exact.reset(seed=3, options={"placement": placement})
    np.testing.assert_allclose(biased.data.qpos, exact.data.qpos)  # the physics is the same
    np.testing.assert_allclose(ob["state"][:PROPRIO_DIM], oe["state"][:PROPRIO_DIM])  # proprio exact
    delta = (ob["state"] - oe["state"])[PROPRIO_DIM:]
    n_bodies = len(biased.feature_bodies)
    for k in range(n_bodies):  # pos (3) + rot6d (6) per feature body: positions shift, rotations not
        np.testing.assert_allclose(delta[9 * k : 9 * k + 3], [0.03, -0.02, 0.01], atol=1e-6)
        np.testing.assert_allclose(delta[9 * k + 3 : 9 * k + 9], 0.0, atol=1e-6)
    rest = delta[9 * n_bodies :]  # fold_towel's corner positions: shifted like every position
    if rest.size:
        np.testing.assert_allclose(
            rest.reshape(-1, 3), np.tile([0.03, -0.02, 0.01], (rest.size // 3, 1)), atol=1e-6
        )
    # the same action moves both the same way (the bias is in the observation, not the dynamics)
    action = np.concatenate([exact.ee_pos + [0.0, 0.0, 0.02], [0.0, 0.0, 0.0, 1.0]])
    for env in (biased, exact):
        env.step(action)
    np.testing.assert_allclose(biased.data.qpos, exact.data.qpos, atol=1e-9)


def test_yaw_bias_turns_perceived_orientation():
    scale = task_class("pick_spoon").default_config().shift_scale
    env = _env_with_bias("pick_spoon", (0.0, 0.0, 0.0, 0.3 / scale))
    obs, _ = env.reset(seed=0)
    spoon = env.model.body("spoon").id
    expected = rot6d_from_quat(quat_mul(quat_from_yaw(0.3), env.data.xquat[spoon]))
    np.testing.assert_allclose(obs["state"][PROPRIO_DIM + 3 : PROPRIO_DIM + 9], expected, atol=1e-6)


def test_image_observations_carry_no_object_state():
    env = make("pick_spoon", obs_mode="image", image_size=16)
    obs, _ = env.reset(seed=0)
    assert obs["state"].shape == (PROPRIO_DIM,)
    np.testing.assert_allclose(obs["state"], env.proprio(), atol=1e-6)


def test_bias_scales_with_magnitude_and_is_validated():
    spec = ShiftSpec(pose_bias=(0.01, -0.02, 0.004, 0.1))
    assert spec.at(0.5).pose_bias == pytest.approx((0.005, -0.01, 0.002, 0.05))
    assert spec.at(0.0).pose_bias == (0.0, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="pose_bias must have 4 entries"):
        ShiftSpec(pose_bias=(0.01, 0.0, 0.0))  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("task", "error_m"),
    [
        ("pick_spoon", (0.02, 0.02, 0.015)),
        ("stack_blocks", (0.02, 0.02, 0.015)),
        ("insert_square", (0.007, 0.0, 0.0)),
        ("fold_towel", (0.02, 0.02, 0.015)),
    ],
)
def test_the_declared_pose_error_is_reached_at_the_default_scale(task, error_m):
    # deployment_shift's at_scale must be the task's default shift_scale, or the deployed pose
    # error is not the one the task declares.
    cfg = task_class(task).default_config()
    assert cfg.shift.at(cfg.shift_scale).pose_bias == pytest.approx((*error_m, 0.0), abs=1e-12)
