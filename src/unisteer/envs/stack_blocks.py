"""stack_blocks: put block A on block B, release it, and leave it resting there for 0.5 s.

Placement parameters: ``ax``, ``ay``, ``ayaw`` (block A) and ``bx``, ``by``, ``byaw`` (block B),
metres / radians on the table.
Success (held 0.5 s): A's centre within ``align_tol`` of B's centre horizontally, A resting on B's
top face (height error < ``height_tol``), A nearly still, gripper open (measured openness > 0.6).
Object features (18): pose (pos 3 + rot6d 6) of A, then of B.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from unisteer.envs.base import GripperTaskEnv, TaskConfig
from unisteer.envs.geometry import quat_from_yaw
from unisteer.envs.layouts import Placement, Region
from unisteer.envs.shift import ShiftSpec, deployment_shift


@dataclass(frozen=True)
class StackBlocksConfig(TaskConfig):
    """stack_blocks settings.

    Attributes:
        align_tol: horizontal centre-to-centre tolerance (m).
        height_tol: tolerance on A's height above B's top face (m).
        max_speed: A must move slower than this (m/s) to count as resting.
    """

    episode_seconds: float = 10.0
    align_tol: float = 0.015
    height_tol: float = 0.006
    max_speed: float = 0.05
    # perceived object poses off by (2, 2, 1.5) cm at the default shift_scale 0.3
    shift: ShiftSpec = field(default_factory=lambda: deployment_shift((0.02, 0.02, 0.015), at_scale=0.3))

    def __post_init__(self) -> None:
        super().__post_init__()
        if min(self.align_tol, self.height_tol, self.max_speed) <= 0:
            raise ValueError("align_tol, height_tol and max_speed must be > 0")


class StackBlocks(GripperTaskEnv):
    """Stack block A on block B; see the module docstring."""

    name = "stack_blocks"
    xml_file = "stack_blocks.xml"
    id_region = Region(
        bounds={
            "ax": (-0.12, -0.04),
            "ay": (-0.04, 0.08),
            "ayaw": (-0.6, 0.6),
            "bx": (0.04, 0.12),
            "by": (-0.04, 0.08),
            "byaw": (-0.6, 0.6),
        }
    )
    ood_region = Region(
        bounds={
            "ax": (-0.12, -0.04),
            "ay": (-0.15, -0.09),
            "ayaw": (-0.6, 0.6),
            "bx": (0.04, 0.12),
            "by": (-0.04, 0.08),
            "byaw": (-0.6, 0.6),
        }
    )
    shift_bodies = ("block_a", "block_b")
    feature_bodies = ("block_a", "block_b")
    config: StackBlocksConfig

    @classmethod
    def default_config(cls) -> StackBlocksConfig:
        # Shift magnitude calibrated so that the 30-demo base policy starts at 10-35 % Overall with
        # 0 % OOD (docs/envs.md, "Calibration"; docs/results/shift_calibration.md).
        return StackBlocksConfig(shift_scale=0.3)

    def half_size(self, block: str) -> float:
        """Half edge length (m) of ``block`` (``"block_a"`` or ``"block_b"``), shift included."""
        return float(self.model.geom_size[self.model.geom(block).id, 0])

    def _apply_placement(self, placement: Placement) -> None:
        top = self.table_top
        for block, prefix in (("block_a", "a"), ("block_b", "b")):
            pos = np.array([placement[prefix + "x"], placement[prefix + "y"], top + self.half_size(block)])
            self.set_free_body(block, pos, quat_from_yaw(placement[prefix + "yaw"]))

    def a_on_b(self) -> bool:
        """A rests on B's top face, centred within tolerance (gripper state not considered)."""
        cfg = self.config
        a = self.data.xpos[self.model.body("block_a").id]
        b = self.data.xpos[self.model.body("block_b").id]
        dz = a[2] - b[2] - self.half_size("block_a") - self.half_size("block_b")
        return bool(np.linalg.norm(a[:2] - b[:2]) < cfg.align_tol and abs(dz) < cfg.height_tol)

    def _success_now(self) -> bool:
        vadr = self.model.jnt_dofadr[self.model.joint("block_a_free").id]
        speed = float(np.linalg.norm(self.data.qvel[vadr : vadr + 3]))
        return self.a_on_b() and self.gripper_openness > 0.6 and speed < self.config.max_speed
