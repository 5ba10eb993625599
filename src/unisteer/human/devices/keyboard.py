"""Keyboard (``pynput``, or pygame's event queue): one key map, two backends.

Intervention = **a movement key held** (LeRobot's keyboard), or the toggle key (space) latched on
(the human keeps control, holding the pose, without a key held); the gripper keys engage for the
boundary at which they were pressed. Keys (world frame turned by ``TeleopConfig.operator_yaw``):

====================  ==================================
w / s, up / down      +x / -x
a / d, left / right   +y / -y
r / f                 +z / -z
j / l                 +roll / -roll (about x)
i / k                 +pitch / -pitch (about y)
q / e                 +yaw / -yaw (about z)
c / o                 close / open the gripper
space                 toggle: keep control with no key held
====================  ==================================

Opposite keys held together cancel. Key names are pynput's (``KeyCode.char`` for characters,
``Key.name`` for the others: ``"up"``, ``"space"``, ...); pygame's ``pygame.key.name`` gives the
same names for these keys.

* :class:`Keyboard` (``pynput``) reads the keyboard of the X session system-wide (no window needed,
  but an X display: without one ``import pynput`` fails, and opening raises a one-line
  :class:`~unisteer.errors.UserError`).
* :class:`PygameKeyboard` reads KEYDOWN/KEYUP from pygame's event queue; it opens a small window
  that must have the keyboard focus (under the dummy video driver no real key arrives).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from unisteer.errors import UserError, one_line
from unisteer.human.devices.command import Command
from unisteer.human.devices.pygame_input import start_pygame

DEFAULT_MOVES: dict[str, tuple[int, float]] = {
    "w": (0, 1.0), "s": (0, -1.0), "up": (0, 1.0), "down": (0, -1.0),
    "a": (1, 1.0), "d": (1, -1.0), "left": (1, 1.0), "right": (1, -1.0),
    "r": (2, 1.0), "f": (2, -1.0),
    "j": (3, 1.0), "l": (3, -1.0),
    "i": (4, 1.0), "k": (4, -1.0),
    "q": (5, 1.0), "e": (5, -1.0),
}


@dataclass(frozen=True)
class KeyMap:
    """Key name -> command: ``moves[name] = (velocity index 0..5, sign)``."""

    moves: dict[str, tuple[int, float]] = field(default_factory=lambda: dict(DEFAULT_MOVES))
    close_key: str = "c"
    open_key: str = "o"
    toggle_key: str = "space"

    def __post_init__(self) -> None:
        bad = {k: v for k, v in self.moves.items() if not (0 <= v[0] < 6 and v[1] in (-1.0, 1.0))}
        if bad:
            raise ValueError(f"KeyMap.moves: index must be 0..5 and sign +-1, got {bad}")


def keymap_legend(km: KeyMap) -> list[str]:
    """The operator's key legend of ``km``, one line per command: how to take over and hand back,
    then each axis's keys (``"w / up: +x, s / down: -x"``), the gripper's and the toggle's."""
    axes = ("x", "y", "z", "roll", "pitch", "yaw")
    lines = ["take over: hold a movement key (or press the toggle); hand back: release every key "
             "(toggle off)"]
    for i, axis in enumerate(axes):
        plus = " / ".join(k for k, (j, sign) in km.moves.items() if j == i and sign > 0)
        minus = " / ".join(k for k, (j, sign) in km.moves.items() if j == i and sign < 0)
        if plus or minus:
            lines.append(f"{plus or '-'}: +{axis}, {minus or '-'}: -{axis}")
    lines.append(f"{km.close_key}: close the gripper, {km.open_key}: open it")
    lines.append(f"{km.toggle_key}: toggle control (keep it with no key held)")
    return lines


class KeyState:
    """Pressed keys fed by a backend's callbacks (any thread) -> a :class:`Command` per boundary."""

    def __init__(self, keymap: KeyMap | None = None) -> None:
        self.keymap = keymap or KeyMap()
        self.held: set[str] = set()
        self.latched = False
        self._gripper: float | None = None  # pressed since the last boundary
        self._lock = threading.Lock()

    def press(self, name: str | None) -> None:
        if name is None:
            return
        km = self.keymap
        with self._lock:
            if name == km.toggle_key and name not in self.held:
                self.latched = not self.latched
            if name == km.close_key:
                self._gripper = 0.0
            elif name == km.open_key:
                self._gripper = 1.0
            self.held.add(name)

    def release(self, name: str | None) -> None:
        with self._lock:
            self.held.discard(name)

    def command(self) -> Command:
        with self._lock:
            velocity = np.zeros(6)
            for name in self.held:
                if name in self.keymap.moves:
                    index, sign = self.keymap.moves[name]
                    velocity[index] += sign
            gripper, self._gripper = self._gripper, None
            engaged = self.latched or gripper is not None
        return Command(engaged=engaged, velocity=velocity, gripper=gripper, motion_engages=True)


def pynput_key_name(key: Any) -> str | None:
    """pynput key -> name: ``KeyCode.char`` (lower case) or ``Key.name``; None if it has neither."""
    char = getattr(key, "char", None)
    if char:
        return char.lower()
    return getattr(key, "name", None)


@dataclass(frozen=True)
class KeyboardConfig:
    """The key map (both backends)."""

    keymap: KeyMap = field(default_factory=KeyMap)

    def __post_init__(self) -> None:
        if isinstance(self.keymap, dict):
            object.__setattr__(self, "keymap", KeyMap(**self.keymap))


class Keyboard:
    """:class:`~unisteer.human.devices.command.InputDevice` on ``pynput`` (module docstring)."""

    name: ClassVar[str] = "keyboard"

    def __init__(self, config: KeyboardConfig | None = None) -> None:
        self.config = config or KeyboardConfig()
        self.keys = KeyState(self.config.keymap)
        self._listener: Any = None

    def legend(self) -> list[str]:
        """The key legend (:func:`keymap_legend`)."""
        return keymap_legend(self.config.keymap)

    def open(self) -> None:
        try:
            from pynput import keyboard
        except ImportError as err:  # pynput raises ImportError when it cannot reach an X display
            raise UserError(
                f"keyboard: pynput is unavailable ({one_line(err)}); it needs an X display (DISPLAY), "
                "or use the pygame_keyboard device"
            ) from None
        self._listener = keyboard.Listener(
            on_press=lambda key: self.keys.press(pynput_key_name(key)),
            on_release=lambda key: self.keys.release(pynput_key_name(key)),
        )
        self._listener.start()

    def read(self) -> Command:
        if self._listener is None:
            raise RuntimeError("Keyboard.read before open")
        return self.keys.command()

    def close(self) -> None:
        if self._listener is not None:
            self._listener.stop()
            self._listener = None


class PygameKeyboard:
    """:class:`~unisteer.human.devices.command.InputDevice` on pygame's KEYDOWN/KEYUP events."""

    name: ClassVar[str] = "pygame_keyboard"

    def __init__(self, config: KeyboardConfig | None = None) -> None:
        self.config = config or KeyboardConfig()
        self.keys = KeyState(self.config.keymap)
        self._pg: Any = None

    def legend(self) -> list[str]:
        """The key legend (:func:`keymap_legend`), typed into the pygame window."""
        return ["keys go to the 'unisteer takeover keyboard' window: keep it focused",
                *keymap_legend(self.config.keymap)]

    def open(self) -> None:
        pg = start_pygame(joystick=False)
        pg.display.set_mode((320, 120))
        pg.display.set_caption("unisteer takeover keyboard (keep this window focused)")
        self._pg = pg

    def read(self) -> Command:
        if self._pg is None:
            raise RuntimeError("PygameKeyboard.read before open")
        pg = self._pg
        for ev in pg.event.get():
            if ev.type == pg.KEYDOWN:
                self.keys.press(pg.key.name(ev.key))
            elif ev.type == pg.KEYUP:
                self.keys.release(pg.key.name(ev.key))
        return self.keys.command()

    def close(self) -> None:
        if self._pg is not None:
            self._pg.display.quit()
            self._pg = None
