"""The gamepad on a real SDL joystick: SDL's virtual joystick driver (attached through the SDL
library pygame itself loaded) -> SDL's event pump -> pygame's event queue -> :class:`Gamepad`,
under the dummy video driver. Nothing in pygame is faked."""

from __future__ import annotations

import ctypes
import os

import numpy as np
import pytest

from unisteer.errors import UserError
from unisteer.human.devices import TeleopConfig, TeleopHuman, make_source
from unisteer.human.devices.gamepad import Gamepad

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
pygame = pytest.importorskip("pygame")

AXIS_MAX = 32767


def _loaded_sdl() -> ctypes.CDLL:
    """The libSDL2 this process's pygame runs on (dlopen of the loaded path shares its state)."""
    with open("/proc/self/maps") as maps:
        paths = {line.split()[-1] for line in maps if "libSDL2-2" in line or "libSDL2.so" in line}
    paths = [p for p in paths if "image" not in p and "mixer" not in p and "ttf" not in p]
    if not paths:
        pytest.skip("cannot find the SDL library pygame loaded")
    sdl = ctypes.CDLL(sorted(paths)[0])
    sdl.SDL_JoystickFromInstanceID.restype = ctypes.c_void_p
    for name, value in (("Axis", ctypes.c_int16), ("Button", ctypes.c_uint8), ("Hat", ctypes.c_uint8)):
        getattr(sdl, f"SDL_JoystickSetVirtual{name}").argtypes = [ctypes.c_void_p, ctypes.c_int, value]
    return sdl


class VirtualPad:
    """An SDL virtual joystick with an Xbox pad's 6 axes, 11 buttons and a hat."""

    HAT = {(0, 0): 0x00, (0, 1): 0x01, (1, 0): 0x02, (0, -1): 0x04, (-1, 0): 0x08}

    def __init__(self) -> None:
        pygame.display.init()
        pygame.joystick.init()
        self.sdl = _loaded_sdl()
        self.index = self.sdl.SDL_JoystickAttachVirtual(0, 6, 11, 1)  # SDL_JOYSTICK_TYPE_UNKNOWN
        assert self.index >= 0, "SDL_JoystickAttachVirtual failed"
        pygame.event.pump()
        self.joy = pygame.joystick.Joystick(self.index)
        self.joy.init()
        self.ptr = self.sdl.SDL_JoystickFromInstanceID(self.joy.get_instance_id())

    def axis(self, axis: int, value: float) -> None:
        self.sdl.SDL_JoystickSetVirtualAxis(self.ptr, axis, int(round(value * AXIS_MAX)))

    def button(self, button: int, down: bool) -> None:
        self.sdl.SDL_JoystickSetVirtualButton(self.ptr, button, int(down))

    def hat(self, value: tuple[int, int]) -> None:
        self.sdl.SDL_JoystickSetVirtualHat(self.ptr, 0, self.HAT[value])

    def unplug(self) -> None:
        if self.index >= 0:
            self.sdl.SDL_JoystickDetachVirtual(self.index)
            self.index = -1


@pytest.fixture
def pad():
    vpad = VirtualPad()
    yield vpad
    vpad.unplug()
    pygame.quit()


def test_rb_is_a_deadman_and_the_sticks_drive_the_tcp(pad):
    config = TeleopConfig(max_lin_speed=0.15, max_ang_speed=1.0, deadzone=0.05)
    human = TeleopHuman(Gamepad(), config, horizon=16)
    human.begin_episode(None)  # opens the pad through pygame
    pose = np.array([0.4, 0.0, 0.3, 0.0, 0.0, 0.0, 1.0])
    obs, proposed = {"state": pose}, np.tile(pose, (16, 1))

    pad.axis(1, -1.0)  # left stick pushed away, RB not held: the policy keeps control
    assert human.intervene(None, obs, proposed).chunk is None

    pad.button(5, True)  # RB held: the human acts, the stick moves the target +x at full speed
    d = human.intervene(None, obs, proposed)
    assert d.reason == "takeover"
    np.testing.assert_allclose(d.chunk[:, 0] - 0.4, 0.15 * np.arange(1, 17) / 30.0, atol=1e-6)
    np.testing.assert_allclose(d.chunk[:, 1:3], np.tile([0.0, 0.3], (16, 1)), atol=1e-9)
    assert np.all(d.chunk[:, 6] == 1.0)  # the gripper stays as the policy had it

    pad.axis(1, 0.0)
    pad.axis(4, -0.5)  # right stick half up: +z, half speed after the deadzone rescale
    pad.hat((0, 1))  # D-pad up: +pitch
    pad.button(0, True)  # A: close
    d = human.intervene(None, obs, proposed)
    assert d.reason == "continue"
    half = (0.5 - 0.05) / 0.95
    assert d.chunk[-1, 2] - 0.3 == pytest.approx(0.15 * half * 16 / 30, abs=1e-4)  # 16-bit axis
    assert d.chunk[-1, 0] == pytest.approx(0.4, abs=1e-9)
    assert d.chunk[-1, 4] == pytest.approx(1.0 * 16 / 30)  # pitch about y at full speed
    assert np.all(d.chunk[:, 6] == 0.0)

    pad.button(5, False)  # RB released: handed back
    assert human.intervene(None, obs, proposed).reason == "handback"
    assert human.intervene(None, obs, proposed).chunk is None


def test_an_unplugged_pad_is_a_user_error(pad):
    gp = Gamepad()
    gp.open()
    gp.read()
    pad.unplug()
    with pytest.raises(UserError, match="disconnected"):
        gp.read()


def test_no_pad_is_a_user_error(pad):
    with pytest.raises(UserError, match="no joystick 3"):
        make_source("gamepad", index=3).begin_episode(None)
