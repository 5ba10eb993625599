"""The keyboard: pynput faked at its import boundary (it cannot import without an X display) with
a recorded key stream; pygame's real KEYDOWN/KEYUP queue under the dummy video driver."""

from __future__ import annotations

import os
import sys
import types

import numpy as np
import pytest

from unisteer.errors import UserError
from unisteer.human.devices import TeleopConfig, TeleopHuman
from unisteer.human.devices.keyboard import Keyboard, KeyMap, KeyState, PygameKeyboard

POSE = np.array([0.4, 0.0, 0.3, 0.0, 0.0, 0.0, 1.0])
OBS, PROPOSED = {"state": POSE}, np.tile(POSE, (8, 1))
STEP = 0.15 * 8 / 30  # m travelled in one 8-step chunk at full speed


class FakeKeyCode:  # pynput.keyboard.KeyCode: a character key
    def __init__(self, char: str) -> None:
        self.char = char


class FakeKey:  # a member of pynput.keyboard.Key: a named key
    def __init__(self, name: str) -> None:
        self.name = name


def fake_pynput(recording: list[list[tuple[str, object]]]) -> types.ModuleType:
    """A ``pynput`` whose ``keyboard.Listener`` replays ``recording[k]`` (("press"|"release",
    key) events) when the k-th boundary is about to be read (one batch per ``start``/``read``)."""
    listeners = []

    class Listener:
        def __init__(self, on_press, on_release) -> None:
            self.on_press, self.on_release = on_press, on_release
            self.running = False
            listeners.append(self)

        def start(self) -> None:
            self.running = True

        def stop(self) -> None:
            self.running = False

        def replay(self) -> None:
            for kind, key in recording.pop(0):
                (self.on_press if kind == "press" else self.on_release)(key)

    keyboard = types.ModuleType("pynput.keyboard")
    keyboard.Listener = Listener
    pynput = types.ModuleType("pynput")
    pynput.keyboard = keyboard
    pynput.listeners = listeners
    return pynput


def test_pynput_key_stream_drives_takeover_toggle_and_gripper(monkeypatch):
    recording = [
        [],  # nothing held: the policy acts
        [("press", FakeKeyCode("W")), ("press", FakeKey("left"))],  # +x and +y (shift held: "W")
        [("release", FakeKeyCode("w")), ("press", FakeKeyCode("s")), ("press", FakeKeyCode("w"))],  # cancel
        [("release", FakeKeyCode("s")), ("release", FakeKeyCode("w")), ("release", FakeKey("left"))],
        [("press", FakeKey("space")), ("release", FakeKey("space"))],  # toggle on: hold the pose
        [("press", FakeKeyCode("c")), ("release", FakeKeyCode("c"))],  # close while latched
        [("press", FakeKey("space")), ("release", FakeKey("space"))],  # toggle off: hand back
    ]
    fake = fake_pynput(recording)
    monkeypatch.setitem(sys.modules, "pynput", fake)
    monkeypatch.setitem(sys.modules, "pynput.keyboard", fake.keyboard)
    human = TeleopHuman(Keyboard(), TeleopConfig(), horizon=8)
    human.begin_episode(None)
    (listener,) = fake.listeners
    assert listener.running

    def boundary():
        listener.replay()
        return human.intervene(None, OBS, PROPOSED)

    assert boundary().chunk is None
    d = boundary()
    assert d.reason == "takeover"
    # both keys at full deflection, limited on the norm: 0.15 m/s along the diagonal
    diagonal = STEP / np.sqrt(2)
    np.testing.assert_allclose(d.chunk[-1, :3] - POSE[:3], [diagonal, diagonal, 0], atol=1e-9)
    d = boundary()  # w and s cancel, left still held
    np.testing.assert_allclose(d.chunk[-1, :3] - POSE[:3], [0, STEP, 0], atol=1e-9)
    assert boundary().reason == "handback"  # all released
    d = boundary()  # latched: the human holds the pose
    assert d.reason == "takeover"
    np.testing.assert_allclose(d.chunk[:, :6], np.tile(POSE[:6], (8, 1)), atol=1e-12)
    d = boundary()
    assert d.reason == "continue" and np.all(d.chunk[:, 6] == 0.0)
    assert boundary().reason == "handback"
    human.close()
    assert not listener.running


def test_pynput_without_a_display_is_a_one_line_user_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "pynput", None)  # what `import pynput` does here: ImportError
    with pytest.raises(UserError, match="pynput is unavailable") as err:
        Keyboard().open()
    assert "\n" not in str(err.value)


def test_gripper_key_engages_for_its_boundary_only():
    keys = KeyState(KeyMap())
    keys.press("o")
    keys.release("o")
    cmd = keys.command()
    assert cmd.engaged and cmd.gripper == 1.0
    cmd = keys.command()
    assert not cmd.engaged and cmd.gripper is None and not np.any(cmd.velocity)


def test_keymap_rejects_a_bad_entry():
    with pytest.raises(ValueError, match="index must be 0..5"):
        KeyMap(moves={"x": (6, 1.0)})


def test_pygame_keyboard_reads_the_real_event_queue():
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
    pygame = pytest.importorskip("pygame")
    kb = PygameKeyboard()
    human = TeleopHuman(kb, TeleopConfig(), horizon=8)
    try:
        human.begin_episode(None)  # opens a (dummy) window through pygame
        pygame.event.post(pygame.event.Event(pygame.KEYDOWN, key=pygame.K_r, mod=0, unicode="r", scancode=0))
        d = human.intervene(None, OBS, PROPOSED)
        assert d.reason == "takeover"
        np.testing.assert_allclose(d.chunk[-1, :3] - POSE[:3], [0, 0, STEP], atol=1e-9)  # r: +z
        pygame.event.post(pygame.event.Event(pygame.KEYUP, key=pygame.K_r, mod=0, unicode="r", scancode=0))
        pygame.event.post(pygame.event.Event(pygame.KEYDOWN, key=pygame.K_q, mod=0, unicode="q", scancode=0))
        d = human.intervene(None, OBS, PROPOSED)
        np.testing.assert_allclose(d.chunk[-1, :3], POSE[:3], atol=1e-12)  # r released
        assert d.chunk[-1, 5] == pytest.approx(8 / 30)  # q: +yaw at 1 rad/s
        pygame.event.post(pygame.event.Event(pygame.KEYUP, key=pygame.K_q, mod=0, unicode="q", scancode=0))
        assert human.intervene(None, OBS, PROPOSED).reason == "handback"
    finally:
        human.close()
        pygame.quit()
