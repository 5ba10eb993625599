"""The Piper leader arm, read through piper_sdk on a python-can virtual bus.

A fake leader streams the frames a real one sends (0x155-0x157 joint control, 0x159 gripper
control: big-endian int32 in 0.001 deg / 0.001 mm, packed here with ``struct``, not with the SDK),
so the SDK's reader thread, its parser and its forward kinematics all run for real.
"""

from __future__ import annotations

import itertools
import math
import struct
import threading
import time

import numpy as np
import pytest

from unisteer.errors import UserError
from unisteer.human.devices import TeleopConfig, TeleopHuman
from unisteer.human.devices.leader_arm import LeaderArm, LeaderArmConfig, quat_from_rpy

can = pytest.importorskip("can")
pytest.importorskip("piper_sdk")

_CHANNELS = itertools.count()


class FakeLeader:
    """A leader Piper on a virtual bus: sends its joint/gripper control frames at ``hz``."""

    def __init__(self, channel: str, hz: float = 200.0) -> None:
        self.bus = can.Bus(channel=channel, interface="virtual")
        self.joints_deg = np.zeros(6)
        self.stroke_m = 0.0
        self.hz = hz
        self.sending = True
        self.reader: LeaderArm | None = None  # the arm under test (move() waits for it)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def frames(self) -> list:
        mdeg = [round(v * 1000) for v in self.joints_deg]
        out = [
            can.Message(arbitration_id=0x155 + k, data=struct.pack(">ii", mdeg[2 * k], mdeg[2 * k + 1]),
                        is_extended_id=False)
            for k in range(3)
        ]
        grip = struct.pack(">iHBB", round(self.stroke_m * 1e6), 1000, 0x01, 0x00)
        out.append(can.Message(arbitration_id=0x159, data=grip, is_extended_id=False))
        return out

    def _run(self) -> None:
        while not self._stop.is_set():
            if self.sending:
                for msg in self.frames():
                    self.bus.send(msg)
            self._stop.wait(1.0 / self.hz)

    def move(self, joints_deg=None, stroke_m=None) -> None:
        """Set the leader's joints (deg) / gripper stroke (m); once an arm reads this bus, wait
        (up to 60 s, reached only on failure) until what it reads through the SDK is the new pose."""
        if joints_deg is not None:
            self.joints_deg = np.asarray(joints_deg, dtype=np.float64)
        if stroke_m is not None:
            self.stroke_m = float(stroke_m)
        arm = self.reader
        if arm is None or arm._iface is None:
            return
        expect, _ = arm.tool_pose(np.radians(self.joints_deg))
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline:
            pose = arm.pose()
            if np.allclose(pose.pos, expect, atol=1e-9) and pose.openness == pytest.approx(
                min(self.stroke_m / 0.07, 1.0)
            ):
                return
            time.sleep(0.002)
        raise AssertionError("the leader's frames did not reach the SDK within 60 s")

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self.bus.shutdown()


@pytest.fixture
def leader():
    """``(fake leader, make_arm(**config))`` on a fresh virtual channel (piper_sdk keeps one
    interface per channel name)."""
    channel = f"unisteer_leader_{next(_CHANNELS)}_{time.monotonic_ns()}"
    fake = FakeLeader(channel)
    arms = []

    def make_arm(**options) -> LeaderArm:
        config = dict(channel=channel, interface="virtual", frame_timeout=0.3, release_chunks=2)
        arms.append(LeaderArm(LeaderArmConfig(**{**config, **options})))
        fake.reader = arms[-1]
        return arms[-1]

    yield fake, make_arm
    for arm in arms:
        arm.close()
    fake.stop()


def test_frames_reach_the_sdk_fk_and_units(leader):
    fake, make_arm = leader
    arm = make_arm()
    fake.move([0, 0, 0, 0, 0, 0], 0.035)
    arm.open()
    pose = arm.pose()
    # piper_sdk's documented home of the flange (firmware with the 2 deg j2/j3 offset)
    np.testing.assert_allclose(pose.pos, [0.056128, 0.0, 0.213266], atol=2e-6)
    np.testing.assert_allclose(pose.quat, quat_from_rpy(0.0, math.radians(85.0), 0.0), atol=1e-9)
    assert pose.openness == pytest.approx(0.5)  # 35 mm of the 70 mm stroke
    # joint 1 turns the arm about the base's vertical: the flange's xy turns by the same angle
    fake.move([30, 0, 0, 0, 0, 0])
    turned = arm.pose()
    c, s = math.cos(math.radians(30)), math.sin(math.radians(30))
    np.testing.assert_allclose(turned.pos, [c * 0.056128, s * 0.056128, 0.213266], atol=2e-6)
    # a negative angle survives the signed int32 layout
    fake.move([-30, 0, 0, 0, 0, 0])
    assert arm.pose().pos[1] == pytest.approx(-s * 0.056128, abs=2e-6)


def test_tcp_offset_is_along_the_flange_z():
    flange, _ = LeaderArm().tool_pose([0.0] * 6)
    tool, _ = LeaderArm(LeaderArmConfig(tcp_offset=0.1)).tool_pose([0.0] * 6)
    # at home the flange's z axis is tilted 85 deg from vertical towards +x: (sin 85, 0, cos 85)
    z_axis = np.array([math.sin(math.radians(85)), 0.0, math.cos(math.radians(85))])
    np.testing.assert_allclose(tool - flange, 0.1 * z_axis, atol=1e-9)


def test_moving_the_leader_takes_over_and_holding_still_hands_back(leader):
    fake, make_arm = leader
    arm = make_arm()
    fake.move([0, 20, -40, 0, 30, 0], 0.07)
    human = TeleopHuman(arm, TeleopConfig(max_lin_speed=10.0, max_ang_speed=100.0), horizon=4)
    human.begin_episode(None)  # opens the leader
    follower = np.array([0.4, -0.1, 0.3, 0.0, 0.0, 0.0, 1.0])  # TCP pose + openness
    proposed = np.tile(follower, (4, 1))
    obs = {"state": follower}
    assert human.intervene(None, obs, proposed).chunk is None  # resting: the policy acts
    rest = arm.pose()
    fake.move([5, 20, -40, 0, 30, 0], 0.0)  # base turned by 5 deg, gripper shut
    d = human.intervene(None, obs, proposed)
    assert d.reason == "takeover" and d.chunk is not None
    moved = arm.pose()
    # the follower target is its own pose plus the leader's motion (fast limits: reached in-chunk)
    np.testing.assert_allclose(d.chunk[-1, :3], follower[:3] + (moved.pos - rest.pos), atol=1e-9)
    assert d.chunk[-1, 6] == 0.0  # the leader's closed gripper
    yaw = d.chunk[-1, 3:6]
    np.testing.assert_allclose(yaw, [0, 0, math.radians(5)], atol=1e-6)  # the turn about z, 1:1
    assert human.intervene(None, obs, proposed).reason == "continue"  # still 1 boundary
    assert human.intervene(None, obs, proposed).reason == "handback"  # still 2 = release_chunks
    assert human.intervene(None, obs, proposed).chunk is None


def test_base_yaw_and_scale_map_the_leader_motion_into_the_world(leader):
    fake, make_arm = leader
    arm = make_arm(base_yaw=math.pi / 2, scale=0.5)  # base x = world y, base y = world -x
    fake.move([0, 20, -40, 0, 30, 0])
    arm.open()
    assert not arm.read().engaged
    before = arm.pose().pos
    fake.move([0, 30, -40, 0, 30, 0])  # shoulder forward: the flange moves mostly along base x
    cmd = arm.read()
    delta = arm.pose().pos - before
    assert cmd.engaged and abs(delta[0]) > 0.02
    np.testing.assert_allclose(cmd.offset[:3], 0.5 * np.array([-delta[1], delta[0], delta[2]]), atol=1e-9)


def test_a_silent_leader_is_a_user_error(leader):
    fake, make_arm = leader
    arm = make_arm()
    fake.sending = False
    time.sleep(0.02)
    with pytest.raises(UserError, match="no joint control frames"):
        arm.open()


def test_a_leader_that_stops_sending_is_lost(leader):
    fake, make_arm = leader
    arm = make_arm()
    arm.open()
    arm.read()
    fake.sending = False
    time.sleep(0.4)
    with pytest.raises(UserError, match="leader lost"):
        arm.read()


def test_missing_can_interface_is_a_user_error():
    arm = LeaderArm(LeaderArmConfig(channel="unisteer_no_such_can", interface="no_such_interface"))
    with pytest.raises(UserError, match="cannot open CAN interface"):
        arm.open()
