"""Expert for stack_blocks: grasp A from above, carry it over B, lower it, release."""

from __future__ import annotations

import numpy as np

from unisteer.envs.base import GripperTaskEnv
from unisteer.envs.experts.base import Goal, PickPlaceExpert


class StackBlocksExpert(PickPlaceExpert):
    task = "stack_blocks"
    held_body = "block_a"
    grasp_yaw_period = float(np.pi / 2)  # a cube can be grasped across either pair of faces

    def grasp_pose(self, env: GripperTaskEnv) -> tuple[np.ndarray, float]:
        return self.top_grasp(env, 0.012)

    def carry(self, env: GripperTaskEnv) -> Goal:
        a = env.data.xpos[env.model.body("block_a").id].copy()
        b = env.data.xpos[env.model.body("block_b").id]
        target = np.array([b[0], b[1], b[2] + env.half_size("block_b") + env.half_size("block_a") + 0.002])  # type: ignore[attr-defined]
        return self.transport(env, a, target, clearance=0.03, release_dz=0.004)

    def placed(self, env: GripperTaskEnv) -> bool:
        return env.a_on_b()  # type: ignore[attr-defined]
