"""The takeover-device registry: a name -> the device class and its config dataclass.

Importing this module imports no device library (pygame, pynput, pyspacemouse, piper_sdk): each
device imports its own inside ``open()``.
"""

from __future__ import annotations

from dataclasses import fields
from typing import Any

from unisteer.errors import UserError
from unisteer.human.devices.command import TeleopConfig
from unisteer.human.devices.gamepad import Gamepad, GamepadConfig
from unisteer.human.devices.keyboard import Keyboard, KeyboardConfig, PygameKeyboard
from unisteer.human.devices.leader_arm import LeaderArm, LeaderArmConfig
from unisteer.human.devices.source import TeleopHuman
from unisteer.human.devices.spacemouse import SpaceMouse, SpaceMouseConfig

DEVICES: dict[str, tuple[type, type]] = {
    cls.name: (cls, config)
    for cls, config in (
        (LeaderArm, LeaderArmConfig),
        (SpaceMouse, SpaceMouseConfig),
        (Gamepad, GamepadConfig),
        (Keyboard, KeyboardConfig),
        (PygameKeyboard, KeyboardConfig),
    )
}


def make_device(name: str, **options: Any):
    """The device ``name`` (see ``DEVICES``), configured by its config's fields, not yet opened.
    Raises :class:`UserError` on an unknown name or option."""
    if name not in DEVICES:
        raise UserError(f"unknown takeover device {name!r}; registered: {sorted(DEVICES)}")
    cls, config_cls = DEVICES[name]
    known = {f.name for f in fields(config_cls)}
    unknown = set(options) - known
    if unknown:
        raise UserError(f"{name}: unknown options {sorted(unknown)}; valid: {sorted(known)}")
    try:
        return cls(config_cls(**options))
    except (TypeError, ValueError) as err:
        raise UserError(f"{name}: {err}") from None


def make_source(
    name: str, *, horizon: int = 16, teleop: dict[str, Any] | None = None, **options: Any
) -> TeleopHuman:
    """A :class:`TeleopHuman` on the device ``name``; ``teleop`` = :class:`TeleopConfig` fields
    (speeds, deadzone, operator frame), ``options`` = the device config's fields. The device opens
    at the first episode."""
    try:
        config = TeleopConfig(**(teleop or {}))
    except (TypeError, ValueError) as err:
        raise UserError(f"teleop settings: {err}") from None
    return TeleopHuman(make_device(name, **options), config, horizon=horizon)
