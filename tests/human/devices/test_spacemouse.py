"""The SpaceMouse through the real pyspacemouse, faked at its HID boundary (``easyhid``, which needs
the system hidapi library): a recorded stream of raw HID reports of a SpaceNavigator."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from unisteer.errors import UserError
from unisteer.human.devices import TeleopConfig, TeleopHuman, make_device
from unisteer.human.devices import spacemouse as sm

spacemouse_api = pytest.importorskip("pyspacemouse.api")

NAVIGATOR = (0x46D, 0xC626)  # SpaceNavigator's vendor and product ids
FULL = 350  # raw count at full deflection (pyspacemouse's axis_scale for it)


def translation(x: int = 0, y: int = 0, z: int = 0) -> bytes:
    """HID report 1: translation, raw HID axes (x right, y toward the user, z down), int16 LE."""
    return struct.pack("<Bhhh", 1, x, y, z)


def rotation(rx: int = 0, ry: int = 0, rz: int = 0) -> bytes:
    """HID report 2: rotation about the raw HID axes (rz > 0: clockwise seen from above)."""
    return struct.pack("<Bhhh", 2, rx, ry, rz)


def buttons(left: bool = False, right: bool = False) -> bytes:
    return bytes([3, int(left) | int(right) << 1])


class FakeHID:
    """An ``easyhid.HIDDevice``: ``read`` returns the next recorded report, then nothing (as a
    non-blocking hidapi read with no report pending)."""

    vendor_id, product_id = NAVIGATOR
    product_string, manufacturer_string = "SpaceNavigator", "3Dconnexion"
    release_number, serial_number = 1, "x"

    def __init__(self) -> None:
        self.reports: list[bytes] = []
        self.is_open = False

    def open(self) -> None:
        self.is_open = True

    def close(self) -> None:
        self.is_open = False

    def set_nonblocking(self, flag: bool) -> None:
        assert flag, "the device must be read without blocking"

    def read(self, size: int = 64, timeout=None) -> bytearray:
        if not self.reports:
            return bytearray()
        report = self.reports.pop(0)
        return bytearray(report.ljust(size, b"\0"))


@pytest.fixture
def hid(monkeypatch):
    device = FakeHID()

    class Enumeration:
        def find(self, *args, **kwargs):
            return [device]

    monkeypatch.setattr(spacemouse_api, "Enumeration", Enumeration)
    monkeypatch.setattr(sm, "hidapi_available", lambda: True)
    return device


def test_report_stream_drives_the_tcp_in_the_z_up_frame(hid):
    config = TeleopConfig(max_lin_speed=0.1, max_ang_speed=1.0, deadzone=0.1)
    human = TeleopHuman(make_device("spacemouse"), config, horizon=15)
    human.begin_episode(None)
    pose = np.array([0.4, 0.0, 0.3, 0.0, 0.0, 0.0, 0.7])
    obs, proposed = {"state": pose}, np.tile(pose, (15, 1))
    step = 0.1 * 15 / 30  # m in a chunk at full speed

    assert human.intervene(None, obs, proposed).chunk is None  # no report: at rest
    hid.reports = [translation(x=20), rotation(rz=-15)]  # a resting hand: inside the deadzone
    assert human.intervene(None, obs, proposed).chunk is None

    # several reports since the last boundary: the latest one of each kind counts
    hid.reports = [translation(x=100), translation(x=FULL), rotation()]
    d = human.intervene(None, obs, proposed)
    assert d.reason == "takeover"
    np.testing.assert_allclose(d.chunk[-1, :3] - pose[:3], [step, 0, 0], atol=1e-9)  # pushed right: +x
    assert np.all(d.chunk[:, 6] == 0.7)  # the policy's gripper target is kept

    hid.reports = [translation(y=FULL, z=FULL)]  # pulled toward the user and pressed down
    d = human.intervene(None, obs, proposed)
    np.testing.assert_allclose(d.chunk[-1, :3] - pose[:3], [0, -step, -step] / np.sqrt(2), atol=1e-9)

    hid.reports = [translation(), rotation(rz=FULL), buttons(left=True)]  # twist clockwise, close
    d = human.intervene(None, obs, proposed)
    np.testing.assert_allclose(d.chunk[-1, :3], pose[:3], atol=1e-12)
    np.testing.assert_allclose(d.chunk[-1, 3:6], [0, 0, -15 / 30], atol=1e-9)  # clockwise = -yaw
    assert np.all(d.chunk[:, 6] == 0.0)

    hid.reports = [rotation(), buttons()]  # let go: handed back
    assert human.intervene(None, obs, proposed).reason == "handback"
    human.close()
    assert not hid.is_open


def test_a_held_button_engages_without_motion(hid):
    mouse = make_device("spacemouse")
    mouse.open()
    hid.reports = [buttons(right=True)]
    cmd = mouse.read()
    assert cmd.engaged and cmd.gripper == 1.0
    hid.reports = [buttons(left=True, right=True)]  # both: no gripper change
    assert mouse.read().gripper is None
    mouse.close()


def test_missing_hidapi_names_the_system_package(monkeypatch):
    monkeypatch.setattr(sm, "hidapi_available", lambda: False)
    with pytest.raises(UserError, match="libhidapi-hidraw0"):
        make_device("spacemouse").open()


def test_no_spacemouse_plugged_in_is_a_user_error(monkeypatch):
    class Enumeration:
        def find(self, *args, **kwargs):
            return []

    monkeypatch.setattr(spacemouse_api, "Enumeration", Enumeration)
    monkeypatch.setattr(sm, "hidapi_available", lambda: True)
    with pytest.raises(UserError, match="spacemouse: No connected or supported devices"):
        make_device("spacemouse").open()
