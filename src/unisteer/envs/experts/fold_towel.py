"""Expert for fold_towel: grasp the hem rod, lift it over the towel onto the far edge, release."""

from __future__ import annotations

import numpy as np

from unisteer.envs.base import GripperTaskEnv
from unisteer.envs.experts.base import Goal, PickPlaceExpert

FOLD_LIFT = 0.08  # how high the hem travels above the far edge (m)


class FoldTowelExpert(PickPlaceExpert):
    task = "fold_towel"
    held_body = "rod"

    def grasp_pose(self, env: GripperTaskEnv) -> tuple[np.ndarray, float]:
        pos, heading = self.top_grasp(env, 0.011)
        return pos, heading + np.pi / 2

    def carry(self, env: GripperTaskEnv) -> Goal:
        rod = env.data.xpos[env.model.body("rod").id].copy()
        near, far = env.near_edge(), env.far_edge()  # type: ignore[attr-defined]
        target = rod + (far.mean(axis=0) - near.mean(axis=0))
        target[2] = env.table_top + 0.012
        return self.transport(env, rod, target, clearance=FOLD_LIFT, release_dz=0.006, xy_tol=0.006)

    def placed(self, env: GripperTaskEnv) -> bool:
        return env.folded()  # type: ignore[attr-defined]
