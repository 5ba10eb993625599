"""Gamepad (``pygame`` joystick; Xbox layout as Linux's xpad driver numbers it, as LeRobot reads it).

Deadman: **RB held** (button 5) = intervention, released = hand back (LeRobot's gamepad). While it
is held: left stick up/down -> x, left stick left/right -> y, right stick up/down -> z, right stick
left/right -> yaw, D-pad up/down -> pitch, left/right -> roll; A (0) closes the gripper, B (1)
opens it. Every index and sign is a :class:`GamepadConfig` field (other pads number differently:
``python -m pygame.examples.joystick`` shows yours).

The state is kept from pygame's event queue (``JOYAXISMOTION``, ``JOYBUTTONDOWN/UP``,
``JOYHATMOTION`` of this pad's instance id), drained at each boundary; a removed pad is a
:class:`~unisteer.errors.UserError`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from unisteer.errors import UserError
from unisteer.human.devices.command import Command
from unisteer.human.devices.pygame_input import start_pygame

Axis = tuple[int, float]  # (joystick axis index, sign)


@dataclass(frozen=True)
class GamepadConfig:
    """Which pad and which of its axes/buttons drive which command."""

    index: int = 0
    """pygame joystick index."""
    deadman_button: int = 5
    """Held = the human acts (RB on an Xbox pad under xpad)."""
    close_button: int = 0
    """Pressed = close the gripper (A)."""
    open_button: int = 1
    """Pressed = open the gripper (B)."""
    x_axis: Axis = (1, -1.0)
    """Left stick vertical (pushed away = negative raw = +x)."""
    y_axis: Axis = (0, -1.0)
    """Left stick horizontal (left = +y)."""
    z_axis: Axis = (4, -1.0)
    """Right stick vertical (up = +z)."""
    yaw_axis: Axis = (3, -1.0)
    """Right stick horizontal (left = +yaw, counter-clockwise from above)."""
    hat: int = 0
    """D-pad: its y drives pitch, its x roll (a hat's values are -1, 0, 1)."""

    def __post_init__(self) -> None:
        if self.index < 0:
            raise ValueError(f"GamepadConfig.index must be >= 0, got {self.index}")


class Gamepad:
    """:class:`~unisteer.human.devices.command.InputDevice` for a gamepad (module docstring)."""

    name: ClassVar[str] = "gamepad"

    def __init__(self, config: GamepadConfig | None = None) -> None:
        self.config = config or GamepadConfig()
        self._pg: Any = None
        self._joy: Any = None
        self.axes: dict[int, float] = {}
        self.buttons: set[int] = set()
        self.hat_value: tuple[int, int] = (0, 0)

    def legend(self) -> list[str]:
        """The operator's legend: the deadman, the sticks and hat, the gripper buttons (pygame's
        indices, as configured)."""
        c = self.config
        return [f"take over: hold button {c.deadman_button} (the deadman, RB on an Xbox pad); "
                "hand back: release it",
                f"left stick: x (axis {c.x_axis[0]}) and y (axis {c.y_axis[0]}); right stick: z (axis "
                f"{c.z_axis[0]}) and yaw (axis {c.yaw_axis[0]}); d-pad {c.hat}: pitch and roll",
                f"button {c.close_button}: close the gripper, button {c.open_button}: open it"]

    def open(self) -> None:
        pg = start_pygame(joystick=True)
        count = pg.joystick.get_count()
        if self.config.index >= count:
            raise UserError(
                f"gamepad: no joystick {self.config.index} (pygame sees {count}); is it plugged in?"
            )
        joy = pg.joystick.Joystick(self.config.index)
        joy.init()
        self._pg, self._joy = pg, joy
        self.axes = {i: float(joy.get_axis(i)) for i in range(joy.get_numaxes())}
        self.buttons = {i for i in range(joy.get_numbuttons()) if joy.get_button(i)}
        has_hat = joy.get_numhats() > self.config.hat
        self.hat_value = tuple(joy.get_hat(self.config.hat)) if has_hat else (0, 0)

    def _consume(self) -> None:
        pg, me = self._pg, self._joy.get_instance_id()
        for ev in pg.event.get():
            if getattr(ev, "instance_id", None) != me:
                continue
            if ev.type == pg.JOYAXISMOTION:
                self.axes[ev.axis] = float(ev.value)
            elif ev.type == pg.JOYBUTTONDOWN:
                self.buttons.add(ev.button)
            elif ev.type == pg.JOYBUTTONUP:
                self.buttons.discard(ev.button)
            elif ev.type == pg.JOYHATMOTION and ev.hat == self.config.hat:
                self.hat_value = tuple(ev.value)
            elif ev.type == pg.JOYDEVICEREMOVED:
                raise UserError(f"gamepad: joystick {self.config.index} was disconnected")

    def _axis(self, spec: Axis) -> float:
        index, sign = spec
        return sign * self.axes.get(index, 0.0)

    def read(self) -> Command:
        if self._joy is None:
            raise RuntimeError("Gamepad.read before open")
        self._consume()
        c = self.config
        hx, hy = self.hat_value
        velocity = np.array(
            [self._axis(c.x_axis), self._axis(c.y_axis), self._axis(c.z_axis), float(hx), float(hy),
             self._axis(c.yaw_axis)],
            dtype=np.float64,
        )
        close, opening = c.close_button in self.buttons, c.open_button in self.buttons
        gripper = None if close == opening else (0.0 if close else 1.0)
        return Command(engaged=c.deadman_button in self.buttons, velocity=velocity, gripper=gripper)

    def close(self) -> None:
        if self._joy is not None:
            self._joy.quit()
            self._joy = None
