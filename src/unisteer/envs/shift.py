"""Deployment shift: how test conditions differ from the demonstration conditions.

Each task declares one :class:`ShiftSpec` describing the shift **at magnitude 1**; the
environment applies ``magnitude = config.shift_scale`` (a single knob per task, 0 = demonstration
conditions) by linear interpolation: additive fields are multiplied by the magnitude and
multiplicative factors become ``1 + (factor - 1) * magnitude``. ``make(task, shift=False)`` uses
magnitude 0. The shift is applied to the compiled model once, when the environment is built.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from unisteer.envs.geometry import quat_mul


@dataclass(frozen=True)
class ShiftSpec:
    """A deployment shift at magnitude 1.

    Attributes:
        table_dz: table-top height change (m); objects are placed on the shifted table.
        object_scale: uniform size factor of the task's shifted bodies (geometry, mass ~ s^3).
        mass_scale: extra mass factor of the shifted bodies (after size scaling).
        friction_scale: sliding-friction factor of the shifted bodies' geoms (they have contact
            priority, so their friction is the one used against the fingers and the table).
        camera_dpos: side-camera position offset (m), world frame.
        camera_dpitch: side-camera rotation about its own x axis (rad).
        pose_bias: ``(dx, dy, dz, dyaw)`` (m, m, m, rad): the error of the object poses the
            **state** observation reports, world frame: every perceived object position is offset
            by ``(dx, dy, dz)`` and its orientation turned by ``dyaw`` about the vertical. It is the
            state-mode counterpart of the camera shift (a miscalibrated camera-to-robot extrinsic
            makes every perceived pose wrong by the same rigid error). Physics, the experts and the
            simulated human are untouched (they see the scene itself); image observations carry
            the camera shift instead, and proprio is exact.
    """

    table_dz: float = 0.0
    object_scale: float = 1.0
    mass_scale: float = 1.0
    friction_scale: float = 1.0
    camera_dpos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    camera_dpitch: float = 0.0
    pose_bias: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ("object_scale", "mass_scale", "friction_scale"):
            if not getattr(self, name) > 0:
                raise ValueError(f"ShiftSpec.{name} must be > 0, got {getattr(self, name)}")
        if len(self.camera_dpos) != 3:
            raise ValueError("ShiftSpec.camera_dpos must have 3 entries")
        if len(self.pose_bias) != 4:
            raise ValueError("ShiftSpec.pose_bias must have 4 entries (dx, dy, dz, dyaw)")

    def at(self, magnitude: float) -> ShiftSpec:
        """This shift at ``magnitude`` (0 = none, 1 = as declared, linear in between/beyond)."""
        if magnitude < 0:
            raise ValueError(f"shift magnitude must be >= 0, got {magnitude}")

        def mul(f: float) -> float:
            return max(1e-3, 1.0 + (f - 1.0) * magnitude)

        return ShiftSpec(
            table_dz=self.table_dz * magnitude,
            object_scale=mul(self.object_scale),
            mass_scale=mul(self.mass_scale),
            friction_scale=mul(self.friction_scale),
            camera_dpos=tuple(float(v) * magnitude for v in self.camera_dpos),  # type: ignore[arg-type]
            camera_dpitch=self.camera_dpitch * magnitude,
            pose_bias=tuple(float(v) * magnitude for v in self.pose_bias),  # type: ignore[arg-type]
        )


def deployment_shift(pose_error: tuple[float, float, float], at_scale: float, **fields: float) -> ShiftSpec:
    """The tasks' deployment shift at magnitude 1 (each task's ``TaskConfig.shift``): the table
    1.5 cm higher, the shifted bodies at 0.85 x the size, 1.5 x the mass and 0.6 x the friction, the
    side camera moved by (3, 3, -2) cm and pitched by 0.05 rad, and the perceived object positions
    off by ``pose_error`` (m, world frame) at magnitude ``at_scale`` (the task's default
    ``shift_scale``). ``fields`` replace any of these :class:`ShiftSpec` fields for one task."""
    dx, dy, dz = pose_error
    spec = dict(
        table_dz=0.015,
        object_scale=0.85,
        mass_scale=1.5,
        friction_scale=0.6,
        camera_dpos=(0.03, 0.03, -0.02),
        camera_dpitch=0.05,
        pose_bias=(dx / at_scale, dy / at_scale, dz / at_scale, 0.0),
    )
    return ShiftSpec(**{**spec, **fields})  # type: ignore[arg-type]


def scale_body(model: mujoco.MjModel, body_id: int, scale: float, mass_scale: float) -> None:
    """Scale a body's geoms and sites uniformly about its frame origin (in place)."""
    geoms = np.flatnonzero(model.geom_bodyid == body_id)
    model.geom_size[geoms] *= scale
    model.geom_pos[geoms] *= scale
    model.geom_rbound[geoms] *= scale
    model.geom_aabb[geoms] *= scale
    sites = np.flatnonzero(model.site_bodyid == body_id)
    model.site_pos[sites] *= scale
    model.body_ipos[body_id] *= scale
    model.body_mass[body_id] *= scale**3 * mass_scale
    model.body_inertia[body_id] *= scale**5 * mass_scale


def apply_shift(
    model: mujoco.MjModel, spec: ShiftSpec, *, bodies: Sequence[str], camera: str = "side"
) -> None:
    """Apply ``spec`` (already at its magnitude) to ``model`` in place.

    Args:
        model: the compiled model (one per environment, so nothing is shared).
        spec: the shift to apply.
        bodies: names of the bodies whose size, mass and friction shift.
        camera: the camera whose pose shifts.
    """
    model.body_pos[model.body("table").id, 2] += spec.table_dz
    for name in bodies:
        bid = model.body(name).id
        scale_body(model, bid, spec.object_scale, spec.mass_scale)
        model.geom_friction[model.geom_bodyid == bid, 0] *= spec.friction_scale
    cam = model.camera(camera).id
    model.cam_pos[cam] += np.asarray(spec.camera_dpos)
    half = spec.camera_dpitch / 2
    model.cam_quat[cam] = quat_mul(model.cam_quat[cam], np.array([np.cos(half), np.sin(half), 0.0, 0.0]))
