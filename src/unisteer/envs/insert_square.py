"""insert_square: insert a square peg into a square hole with 2.5 mm clearance per side.

Placement parameters: ``px``, ``py``, ``pyaw`` (peg, standing upright) and ``hx``, ``hy`` (hole
centre), metres / radians on the table. Success: the peg's bottom face is at least
``insert_depth`` below the fixture's top and its centre is inside the hole opening.
Object features (18): peg pose (pos 3 + rot6d 6), then fixture pose (pos 3 + rot6d 6).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from unisteer.envs.base import GripperTaskEnv, TaskConfig
from unisteer.envs.geometry import quat_from_yaw
from unisteer.envs.layouts import Placement, Region
from unisteer.envs.shift import ShiftSpec, deployment_shift


@dataclass(frozen=True)
class InsertSquareConfig(TaskConfig):
    """insert_square settings.

    Attributes:
        insert_depth: how far (m) the peg's bottom must go below the fixture's top.
    """

    episode_seconds: float = 10.0
    success_hold_s: float = 0.0
    insert_depth: float = 0.025
    # the peg larger, not smaller; perceived object poses off by (7, 0, 0) mm at the default
    # shift_scale 0.3
    shift: ShiftSpec = field(
        default_factory=lambda: deployment_shift((0.007, 0.0, 0.0), at_scale=0.3, object_scale=1.04)
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 0 < self.insert_depth <= 0.04:
            raise ValueError("insert_depth must be in (0, 0.04] (the hole is 4 cm deep)")


class InsertSquare(GripperTaskEnv):
    """Insert the square peg; see the module docstring."""

    name = "insert_square"
    xml_file = "insert_square.xml"
    id_region = Region(
        bounds={
            "px": (-0.12, -0.04),
            "py": (-0.04, 0.08),
            "pyaw": (-0.6, 0.6),
            "hx": (0.05, 0.12),
            "hy": (-0.03, 0.06),
        }
    )
    ood_region = Region(
        bounds={
            "px": (-0.12, -0.04),
            "py": (-0.15, -0.09),
            "pyaw": (-0.6, 0.6),
            "hx": (0.05, 0.12),
            "hy": (-0.03, 0.06),
        }
    )
    shift_bodies = ("peg",)
    feature_bodies = ("peg", "fixture")
    config: InsertSquareConfig

    @classmethod
    def default_config(cls) -> InsertSquareConfig:
        # Shift magnitude calibrated so that the 30-demo base policy starts at 10-35 % Overall with
        # 0 % OOD (docs/envs.md, "Calibration"; docs/results/shift_calibration.md).
        return InsertSquareConfig(shift_scale=0.3)

    @property
    def peg_half(self) -> np.ndarray:
        """Peg half sizes (3,) m, shift included."""
        return self.model.geom_size[self.model.geom("peg").id].copy()

    @property
    def fixture_top(self) -> float:
        """World height (m) of the fixture's top face."""
        m = self.model
        wall = m.geom("wall_px").id
        return float(m.body_pos[m.body("fixture").id, 2] + m.geom_pos[wall, 2] + m.geom_size[wall, 2])

    @property
    def hole_half_width(self) -> float:
        """Half width (m) of the square opening."""
        m = self.model
        wall = m.geom("wall_px").id
        return float(m.geom_pos[wall, 0] - m.geom_size[wall, 0])

    def _apply_placement(self, placement: Placement) -> None:
        top = self.table_top
        self.model.body_pos[self.model.body("fixture").id] = (placement["hx"], placement["hy"], top)
        pos = np.array([placement["px"], placement["py"], top + self.peg_half[2]])
        self.set_free_body("peg", pos, quat_from_yaw(placement["pyaw"]))

    def _success_now(self) -> bool:
        peg = self.data.xpos[self.model.body("peg").id]
        hole = self.data.xpos[self.model.body("fixture").id]
        bottom = peg[2] - self.peg_half[2]
        inside = bool(np.all(np.abs(peg[:2] - hole[:2]) < self.hole_half_width))
        return inside and bottom <= self.fixture_top - self.config.insert_depth
