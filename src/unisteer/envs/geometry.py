"""Small rotation helpers (numpy, float64).

Conventions used everywhere in :mod:`unisteer.envs`:

* quaternions are MuJoCo's ``(w, x, y, z)``, unit norm;
* an orientation in an action or observation is a **rotation vector** (axis * angle, radians,
  world frame) of the gripper frame; the zero vector is the home orientation with the fingers
  pointing straight down and closing along the world x axis;
* ``rot6d`` is the first two columns of the rotation matrix, flattened column-major ``(6,)``
  (continuous, unlike quaternions or Euler angles).
"""

from __future__ import annotations

import numpy as np


def quat_from_rotvec(rotvec: np.ndarray) -> np.ndarray:
    """Rotation vector ``(3,)`` radians -> unit quaternion ``(4,)`` (w, x, y, z)."""
    rotvec = np.asarray(rotvec, dtype=np.float64)
    angle = float(np.linalg.norm(rotvec))
    if angle < 1e-12:
        return np.array([1.0, 0.0, 0.0, 0.0])
    axis = rotvec / angle
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis])


def rotvec_from_quat(quat: np.ndarray) -> np.ndarray:
    """Unit quaternion ``(4,)`` (w, x, y, z) -> rotation vector ``(3,)`` radians, angle in [0, pi]."""
    q = np.asarray(quat, dtype=np.float64)
    q = q / np.linalg.norm(q)
    if q[0] < 0:
        q = -q
    s = float(np.linalg.norm(q[1:]))
    if s < 1e-12:
        return np.zeros(3)
    angle = 2.0 * np.arctan2(s, q[0])
    return q[1:] / s * angle


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` of quaternions ``(4,)``, or of rows ``(n, 4)`` (a ``(4,)``
    operand broadcast against them): ``(4,)`` or ``(n, 4)``."""
    w1, x1, y1, z1 = np.asarray(a).T
    w2, x2, y2, z2 = np.asarray(b).T
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    ).T


def quat_conj(q: np.ndarray) -> np.ndarray:
    """Conjugate (inverse of a unit quaternion) ``(4,)``."""
    return np.array([q[0], -q[1], -q[2], -q[3]])


def quat_from_yaw(yaw: float) -> np.ndarray:
    """Rotation about world z by ``yaw`` radians, as a quaternion ``(4,)``."""
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def quat_to_mat(quat: np.ndarray) -> np.ndarray:
    """Unit quaternion ``(4,)`` -> rotation matrix ``(3, 3)``."""
    w, x, y, z = np.asarray(quat, dtype=np.float64) / np.linalg.norm(quat)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def rot6d_from_quat(quat: np.ndarray) -> np.ndarray:
    """Unit quaternion ``(4,)`` -> first two rotation-matrix columns ``(6,)``."""
    mat = quat_to_mat(quat)
    return np.concatenate([mat[:, 0], mat[:, 1]])


def slerp_steps(q0: np.ndarray, q1: np.ndarray, max_angle: float, n: int) -> np.ndarray:
    """Move from ``q0`` toward ``q1`` by at most ``max_angle`` radians, in ``n`` equal sub-steps.

    Returns ``(n, 4)`` quaternions; the last row is the orientation reached at the end.
    """
    delta = rotvec_from_quat(quat_mul(q1, quat_conj(q0)))  # world-frame rotation q0 -> q1
    angle = float(np.linalg.norm(delta))
    if angle < 1e-9:
        return np.tile(q0, (n, 1))
    step = min(angle, max_angle)
    axis = delta / angle
    half = step * np.arange(1, n + 1) / n / 2
    rot = np.concatenate([np.cos(half)[:, None], np.sin(half)[:, None] * axis], axis=1)  # (n, 4)
    return np.ascontiguousarray(quat_mul(rot, q0))


def wrap_angle(angle: float) -> float:
    """Wrap an angle (radians) to ``[-pi, pi)``."""
    return float((angle + np.pi) % (2 * np.pi) - np.pi)


def yaw_of_quat(quat: np.ndarray) -> float:
    """Heading (radians) of a frame's x axis projected on the world xy plane."""
    mat = quat_to_mat(quat)
    return float(np.arctan2(mat[1, 0], mat[0, 0]))


def nearest_symmetric_yaw(target: float, current: float, period: float) -> float:
    """The angle ``target + k * period`` closest to ``current`` (for symmetric grasps)."""
    k = np.round((current - target) / period)
    return float(target + k * period)
