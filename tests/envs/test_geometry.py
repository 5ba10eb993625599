"""Quaternion helpers: the batched product is the single product row by row."""

from __future__ import annotations

import numpy as np

from unisteer.envs.geometry import quat_conj, quat_mul, rotvec_from_quat, slerp_steps


def _unit(rng: np.random.Generator, *shape: int) -> np.ndarray:
    q = rng.normal(size=(*shape, 4))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def test_rows_multiply_as_single_quaternions():
    rng = np.random.default_rng(0)
    rows, q = _unit(rng, 5), _unit(rng)
    out = quat_mul(rows, q)
    assert out.shape == (5, 4)
    for i in range(5):
        np.testing.assert_array_equal(out[i], quat_mul(rows[i], q))
    # the Hamilton product, not another one: i * j = k
    np.testing.assert_array_equal(quat_mul(np.array([0.0, 1, 0, 0]), np.array([0.0, 0, 1, 0])), [0, 0, 0, 1])


def test_slerp_steps_turn_evenly_and_stop_at_the_limit():
    q0 = np.array([1.0, 0.0, 0.0, 0.0])
    q1 = np.array([np.cos(0.5), 0.0, 0.0, np.sin(0.5)])  # 1 rad about z
    near = slerp_steps(q0, q1, max_angle=2.0, n=4)  # within reach: ends at q1
    np.testing.assert_allclose(near[-1], q1, atol=1e-12)
    angles = [np.linalg.norm(rotvec_from_quat(quat_mul(q, quat_conj(q0)))) for q in near]
    np.testing.assert_allclose(angles, [0.25, 0.5, 0.75, 1.0], atol=1e-12)
    far = slerp_steps(q0, q1, max_angle=0.2, n=2)  # beyond reach: 0.2 rad, in two steps
    np.testing.assert_allclose(np.linalg.norm(rotvec_from_quat(far[-1])), 0.2, atol=1e-12)
    assert far.flags["C_CONTIGUOUS"]
