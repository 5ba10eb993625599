"""Takeover devices as intervention sources: the Piper leader arm, SpaceMouse, gamepad, keyboard.

Each device (one file each) maps its input to a :class:`Command`; :class:`TeleopHuman` turns it
into a correction chunk ``(H, 7)`` through the one shared mapping (:mod:`.command`). Choose one by
name: ``make_source("gamepad")`` (``DEVICES`` lists them; docs/devices.md says which to use when).
No device library is imported until a device is opened.
"""

from unisteer.human.devices.command import Command, InputDevice, TeleopConfig, track_chunk, velocity_chunk
from unisteer.human.devices.registry import DEVICES, make_device, make_source
from unisteer.human.devices.source import TeleopHuman

__all__ = [
    "DEVICES", "Command", "InputDevice", "TeleopConfig", "TeleopHuman", "make_device", "make_source",
    "track_chunk", "velocity_chunk",
]
