"""pick_spoon: lift an elongated spoon >= 5 cm and hold it there for 0.5 s.

Placement parameters: ``x``, ``y`` (m, handle centre on the table), ``yaw`` (rad, handle
direction), ``tilt`` (0 = flat on the table; 1 = the handle end rests on a support block so
the spoon is pitched by ``config.tilt_deg``).
Object features (9): spoon pose = handle-centre position (3) + rot6d (6).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from unisteer.envs.base import GripperTaskEnv, TaskConfig
from unisteer.envs.geometry import quat_from_yaw, quat_mul, quat_to_mat
from unisteer.envs.layouts import Placement, Region
from unisteer.envs.shift import ShiftSpec, deployment_shift


@dataclass(frozen=True)
class PickSpoonConfig(TaskConfig):
    """pick_spoon settings.

    Attributes:
        tilt_deg: pitch of a tilted spoon (deg), set by the support block's height.
        lift_height: success needs the spoon this far above its initial height (m).
    """

    episode_seconds: float = 8.0
    tilt_deg: float = 10.0
    lift_height: float = 0.05
    # perceived object poses off by (2, 2, 1.5) cm at the default shift_scale 2.0
    shift: ShiftSpec = field(default_factory=lambda: deployment_shift((0.02, 0.02, 0.015), at_scale=2.0))

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 0 <= self.tilt_deg <= 25:
            raise ValueError("tilt_deg must be in [0, 25]")
        if self.lift_height <= 0:
            raise ValueError("lift_height must be > 0")


class PickSpoon(GripperTaskEnv):
    """Pick up a spoon; see the module docstring."""

    name = "pick_spoon"
    xml_file = "pick_spoon.xml"
    id_region = Region(
        bounds={"x": (-0.08, 0.08), "y": (-0.02, 0.10), "yaw": (-0.5, 0.5)}, choices={"tilt": (0.0, 1.0)}
    )
    # OOD: nearer the side camera *and* turned 63-92 deg beyond the demonstrated yaw range. A
    # y-only OOD band (yaw as in ID) was within the base policy's reach (33 % at shift 0, 17 % at
    # shift 1, 3 seeds; docs/results/shift_calibration.md); the rotated handle is not.
    ood_region = Region(
        bounds={"x": (-0.08, 0.08), "y": (-0.16, -0.08), "yaw": (1.1, 1.6)}, choices={"tilt": (0.0, 1.0)}
    )
    shift_bodies = ("spoon",)
    feature_bodies = ("spoon",)
    config: PickSpoonConfig

    @classmethod
    def default_config(cls) -> PickSpoonConfig:
        # Shift magnitude calibrated so that the 30-demo base policy starts at 10-35 % Overall with
        # 0 % OOD (docs/envs.md, "Calibration"; docs/results/shift_calibration.md).
        return PickSpoonConfig(shift_scale=2.0)

    def _apply_placement(self, placement: Placement) -> None:
        m = self.model
        handle = m.geom("spoon_handle").id
        bowl = m.geom("spoon_bowl").id
        pitch = np.deg2rad(self.config.tilt_deg) * placement["tilt"]
        quat = quat_mul(
            quat_from_yaw(placement["yaw"]), np.array([np.cos(pitch / 2), 0, np.sin(pitch / 2), 0])
        )
        rot = quat_to_mat(quat)
        bowl_bottom = np.array([m.geom_pos[bowl, 0], 0.0, -m.geom_size[bowl, 2]])
        tip_bottom = np.array([-m.geom_size[handle, 0], 0.0, -m.geom_size[handle, 2]])
        top = self.table_top
        pos = np.array([placement["x"], placement["y"], top - (rot @ bowl_bottom)[2] + 1e-4])
        self.set_free_body("spoon", pos, quat)
        support = m.body("support").id
        if placement["tilt"] > 0.5:
            tip = pos + rot @ (tip_bottom + np.array([0.012, 0.0, 0.0]))
            half_h = m.geom_size[m.geom("support").id, 2]
            m.body_pos[support] = (tip[0], tip[1], tip[2] - half_h)
            m.body_quat[support] = quat_from_yaw(placement["yaw"])
        else:
            m.body_pos[support] = (0.0, 0.0, -0.3)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        obs, info = super().reset(seed=seed, options=options)
        self._spoon_z0 = float(self.data.xpos[self.model.body("spoon").id, 2])
        return obs, info

    @property
    def lift_goal_z(self) -> float:
        """World height (m) the spoon origin must exceed for success."""
        return self._spoon_z0 + self.config.lift_height

    def _success_now(self) -> bool:
        return bool(self.data.xpos[self.model.body("spoon").id, 2] >= self.lift_goal_z)
