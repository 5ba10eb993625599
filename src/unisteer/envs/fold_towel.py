"""fold_towel: fold a cloth in half by carrying its hemmed near edge over its far edge.

Placement parameters: ``x``, ``y`` (m, towel centre) and ``yaw`` (rad). Evaluated with the
consecutive protocol: 20 trials, each from a fresh ID placement, reported as Overall only.
Success (held 0.5 s, gripper open): every near-edge vertex lies within ``fold_tol`` (horizontal
distance) of the far-edge vertex it should cover, on average within ``mean_tol``.
Object features (21): hem-rod pose (pos 3 + rot6d 6), then the four corner vertex positions
(near-left, near-right, far-left, far-right; 3 each).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from unisteer.envs.base import GripperTaskEnv, TaskConfig
from unisteer.envs.geometry import quat_from_yaw, quat_to_mat, rot6d_from_quat
from unisteer.envs.layouts import CONSECUTIVE_PROTOCOL, Placement, Region
from unisteer.envs.shift import ShiftSpec, deployment_shift

GRID = 7  # vertices per side; vertex index = ix * GRID + iy, iy = 0 is the near (hemmed) edge


@dataclass(frozen=True)
class FoldTowelConfig(TaskConfig):
    """fold_towel settings.

    Attributes:
        fold_tol: largest allowed near-to-far vertex distance (m, horizontal).
        mean_tol: allowed mean near-to-far vertex distance (m, horizontal).
    """

    episode_seconds: float = 12.0
    n_substeps: int = 17  # 510 Hz: the cloth is the costliest scene
    fold_tol: float = 0.045
    mean_tol: float = 0.03
    # the hem rod not resized, 2 x its mass; perceived object poses off by (2, 2, 1.5) cm at the
    # default shift_scale 0.1
    shift: ShiftSpec = field(
        default_factory=lambda: deployment_shift(
            (0.02, 0.02, 0.015), at_scale=0.1, object_scale=1.0, mass_scale=2.0
        )
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 0 < self.mean_tol <= self.fold_tol:
            raise ValueError("need 0 < mean_tol <= fold_tol")


class FoldTowel(GripperTaskEnv):
    """Fold the towel in half; see the module docstring."""

    name = "fold_towel"
    xml_file = "fold_towel.xml"
    id_region = Region(bounds={"x": (-0.05, 0.05), "y": (-0.06, 0.0), "yaw": (-0.3, 0.3)})
    ood_region = Region(bounds={"x": (-0.05, 0.05), "y": (-0.06, 0.0), "yaw": (0.45, 0.75)})
    protocol = CONSECUTIVE_PROTOCOL
    shift_bodies = ("rod",)
    feature_bodies = ("rod",)
    config: FoldTowelConfig

    @classmethod
    def default_config(cls) -> FoldTowelConfig:
        # Shift magnitude calibrated so that the 30-demo base policy starts at 10-35 % Overall with
        # 0 % OOD (docs/envs.md, "Calibration"; docs/results/shift_calibration.md).
        return FoldTowelConfig(shift_scale=0.1)

    def _bind_ids(self) -> None:
        super()._bind_ids()
        m = self.model
        self._vert_bodies = np.array([m.body(f"towel_{i}").id for i in range(GRID * GRID)])
        self._vert_qadr = np.array([m.jnt_qposadr[m.body_jntadr[b]] for b in self._vert_bodies])
        self._near = np.arange(GRID) * GRID  # iy = 0
        self._far = np.arange(GRID) * GRID + GRID - 1  # iy = GRID - 1
        self._corners = np.array([0, (GRID - 1) * GRID, GRID - 1, GRID * GRID - 1])

    def vertices(self) -> np.ndarray:
        """Cloth vertex positions ``(49, 3)`` m, world frame."""
        return self.data.xpos[self._vert_bodies].copy()

    def near_edge(self) -> np.ndarray:
        """The hemmed edge's vertex positions ``(7, 3)``."""
        return self.data.xpos[self._vert_bodies[self._near]].copy()

    def far_edge(self) -> np.ndarray:
        """The opposite edge's vertex positions ``(7, 3)``."""
        return self.data.xpos[self._vert_bodies[self._far]].copy()

    def _apply_placement(self, placement: Placement) -> None:
        m = self.model
        rot = quat_to_mat(quat_from_yaw(placement["yaw"]))
        centre = np.array([placement["x"], placement["y"], 0.0])
        rest = m.body_pos[self._vert_bodies]  # grid positions in the towel frame (z = radius)
        lift = self.table_top
        world = centre + rest @ rot.T + np.array([0.0, 0.0, lift])
        for k, adr in enumerate(self._vert_qadr):
            self.data.qpos[adr : adr + 3] = world[k] - rest[k]
        rod_local = m.body_pos[m.body("rod").id].copy()
        quat = quat_from_yaw(placement["yaw"])
        self.set_free_body("rod", centre + rot @ rod_local + np.array([0.0, 0.0, lift]), quat)

    def fold_errors(self) -> np.ndarray:
        """Horizontal distance (m) between each near-edge vertex and the far-edge vertex it covers."""
        return np.linalg.norm(self.near_edge()[:, :2] - self.far_edge()[:, :2], axis=1)

    def folded(self) -> bool:
        """The near edge lies over the far edge within tolerance (gripper state not considered)."""
        err = self.fold_errors()
        return bool(err.max() < self.config.fold_tol and err.mean() < self.config.mean_tol)

    def _success_now(self) -> bool:
        return self.folded() and self.gripper_openness > 0.6

    def _object_features(self) -> np.ndarray:
        rod = self.model.body("rod").id
        corners = (
            self.data.xpos[self._vert_bodies[self._corners]].ravel() if hasattr(self, "_corners") else []
        )
        return np.concatenate(
            [
                self.perceived_pos(self.data.xpos[rod]),
                rot6d_from_quat(self.perceived_quat(self.data.xquat[rod])),
                self.perceived_pos(np.reshape(corners, (-1, 3))).ravel(),
            ]
        )
