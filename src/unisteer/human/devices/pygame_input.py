"""Starting pygame for input only (the gamepad and the pygame keyboard share it).

Without a display (no ``DISPLAY`` / ``WAYLAND_DISPLAY``) SDL's dummy video driver is selected, so
a headless robot PC can read a gamepad; joystick events are accepted while another window has the
focus (``SDL_JOYSTICK_ALLOW_BACKGROUND_EVENTS``). The device that starts pygame owns its event
queue: it takes every pending event at each boundary (``pygame.event.get()``).
"""

from __future__ import annotations

import os
from typing import Any

from unisteer.errors import UserError


def start_pygame(*, joystick: bool) -> Any:
    """Import and initialise pygame (display, and the joystick subsystem if asked); returns the
    module. Raises :class:`UserError` if pygame is missing or SDL cannot start."""
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
    os.environ.setdefault("SDL_JOYSTICK_ALLOW_BACKGROUND_EVENTS", "1")
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    try:
        import pygame
    except ImportError:
        raise UserError("pygame is not installed (pip install 'unisteer[devices]')") from None
    try:
        pygame.display.init()
        if joystick:
            pygame.joystick.init()
    except pygame.error as err:
        raise UserError(f"pygame/SDL cannot start here: {err}") from None
    return pygame

