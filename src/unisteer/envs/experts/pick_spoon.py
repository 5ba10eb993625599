"""Expert for pick_spoon: grasp the handle centre across its width, lift, hold."""

from __future__ import annotations

import numpy as np

from unisteer.envs.base import GripperTaskEnv
from unisteer.envs.experts.base import CLOSED, Goal, PickPlaceExpert

FINGERTIP_CLEARANCE = 0.011  # TCP height above the table that keeps the fingertips off it (m)


class PickSpoonExpert(PickPlaceExpert):
    task = "pick_spoon"
    held_body = "spoon"

    def grasp_pose(self, env: GripperTaskEnv) -> tuple[np.ndarray, float]:
        pos, heading = self.top_grasp(env, FINGERTIP_CLEARANCE)
        return pos, heading + np.pi / 2

    def carry(self, env: GripperTaskEnv) -> Goal:
        ee = env.ee_pos
        lift_z = env.lift_goal_z + 0.04  # type: ignore[attr-defined]
        return Goal(np.array([ee[0], ee[1], lift_z]), self._current_yaw(env), CLOSED, self.config.fast_speed)

    def placed(self, env: GripperTaskEnv) -> bool:
        return False  # success is "lifted and held": never let go
