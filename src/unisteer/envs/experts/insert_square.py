"""Expert for insert_square: grasp the peg near its top, align it over the hole, lower, release."""

from __future__ import annotations

import numpy as np

from unisteer.envs.base import GripperTaskEnv
from unisteer.envs.experts.base import Goal, PickPlaceExpert
from unisteer.envs.geometry import nearest_symmetric_yaw, yaw_of_quat

GRASP_BELOW_TOP = 0.015  # TCP this far below the peg's top face (m)
QUARTER = float(np.pi / 2)


class InsertSquareExpert(PickPlaceExpert):
    task = "insert_square"
    held_body = "peg"
    grasp_yaw_period = QUARTER

    def grasp_pose(self, env: GripperTaskEnv) -> tuple[np.ndarray, float]:
        bid = env.model.body("peg").id
        pos = env.data.xpos[bid] + np.array([0.0, 0.0, env.peg_half[2] - GRASP_BELOW_TOP])  # type: ignore[attr-defined]
        return pos, yaw_of_quat(env.data.xquat[bid])

    def carry(self, env: GripperTaskEnv) -> Goal:
        m, d = env.model, env.data
        peg = d.xpos[m.body("peg").id].copy()
        hole = d.xpos[m.body("fixture").id]
        half = env.peg_half[2]  # type: ignore[attr-defined]
        peg_yaw = yaw_of_quat(d.xquat[m.body("peg").id])
        yaw_err = (
            nearest_symmetric_yaw(yaw_of_quat(d.xquat[m.body("fixture").id]), peg_yaw, QUARTER) - peg_yaw
        )
        target = np.array([hole[0], hole[1], env.table_top + half + 0.001])
        clearance = env.fixture_top - env.table_top + 0.02  # type: ignore[attr-defined]
        return self.transport(
            env,
            peg,
            target,
            clearance=clearance,
            release_dz=0.004,
            yaw=self._current_yaw(env) + yaw_err,
            yaw_err=yaw_err,
            xy_tol=0.0012,
            yaw_tol=0.02,
        )
