"""3Dconnexion SpaceMouse (``pyspacemouse``, on the system hidapi library through ``easyhid``).

Mapping (pyspacemouse's right-handed Z-up convention, ``AxisConvention.HID_Z_UP``: x right, y away
from the operator, z up; roll/pitch/yaw about x/y/z): ``(x, y, z, roll, pitch, yaw)`` in
``[-1, 1]`` is the velocity command as it is. Intervention = the cap is pushed beyond the
deadzone (``TeleopConfig.deadzone``), or a gripper button is held (as the keyboard's "a movement
key pressed"); letting go hands back. Left button (0) closes the gripper, right button (1) opens it.

The device sends a HID report whenever the cap moves; :meth:`SpaceMouse.read` drains the pending
reports (non-blocking) and keeps the latest state.
"""

from __future__ import annotations

import ctypes
import ctypes.util
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from unisteer.errors import UserError
from unisteer.human.devices.command import Command

HIDAPI_HINT = "apt install libhidapi-hidraw0"


@dataclass(frozen=True)
class SpaceMouseConfig:
    """Which SpaceMouse and which buttons drive the gripper."""

    device: str | None = None
    """pyspacemouse device name (e.g. ``"SpaceMouseCompact"``); None = the first one found."""
    device_index: int = 0
    """Which one, if several of that model are connected."""
    close_button: int = 0
    """Button index that closes the gripper (held)."""
    open_button: int = 1
    """Button index that opens the gripper (held)."""
    max_reads: int = 256
    """Reports drained per boundary at most (the device sends ~60-120 per second while moved)."""

    def __post_init__(self) -> None:
        if self.max_reads < 1 or self.device_index < 0:
            raise ValueError("SpaceMouseConfig: max_reads must be >= 1 and device_index >= 0")


def hidapi_available() -> bool:
    """Whether the system hidapi library that ``easyhid`` loads (``libhidapi-hidraw``) is there."""
    try:
        ctypes.CDLL("libhidapi-hidraw.so.0")
        return True
    except OSError:
        return ctypes.util.find_library("hidapi-hidraw") is not None


class SpaceMouse:
    """:class:`~unisteer.human.devices.command.InputDevice` for a SpaceMouse (module docstring)."""

    name: ClassVar[str] = "spacemouse"

    def __init__(self, config: SpaceMouseConfig | None = None) -> None:
        self.config = config or SpaceMouseConfig()
        self._dev: Any = None

    def legend(self) -> list[str]:
        """The operator's legend: push or twist the cap to take over, the gripper buttons."""
        c = self.config
        return ["take over: push or twist the cap (or hold a gripper button); hand back: let go",
                "the cap: x right, y away from you, z up; twist about them for roll, pitch, yaw",
                f"button {c.close_button}: close the gripper, button {c.open_button}: open it"]

    def open(self) -> None:
        if not hidapi_available():
            raise UserError(f"spacemouse: the system hidapi library is missing ({HIDAPI_HINT})")
        try:
            import pyspacemouse
        except ImportError:
            raise UserError("spacemouse: pyspacemouse is missing (pip install 'unisteer[devices]')") from None
        try:
            self._dev = pyspacemouse.open(
                device=self.config.device,
                device_index=self.config.device_index,
                axis_convention=pyspacemouse.AxisConvention.HID_Z_UP,
            )
        except (RuntimeError, ValueError) as err:
            raise UserError(
                f"spacemouse: {err} (is it plugged in, and readable: see docs/devices.md, udev rules)"
            ) from None

    def read(self) -> Command:
        if self._dev is None:
            raise RuntimeError("SpaceMouse.read before open")
        state = self._dev.read()
        for _ in range(self.config.max_reads - 1):  # drain: stop when a read brought no report
            stamp = state.t
            state = self._dev.read()
            if state.t == stamp:
                break
        c = self.config
        velocity = np.array([state.x, state.y, state.z, state.roll, state.pitch, state.yaw], dtype=np.float64)
        buttons = list(state.buttons)
        close = len(buttons) > c.close_button and bool(buttons[c.close_button])
        opening = len(buttons) > c.open_button and bool(buttons[c.open_button])
        gripper = None if close == opening else (0.0 if close else 1.0)
        return Command(engaged=close or opening, velocity=velocity, gripper=gripper, motion_engages=True)

    def close(self) -> None:
        if self._dev is not None:
            self._dev.close()
            self._dev = None
