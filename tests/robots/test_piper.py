"""The Piper driver through the real piper_sdk and python-can, against a simulated Piper on a
python-can virtual bus (it decodes the frames itself, with struct, and answers with feedback frames
the SDK parses). Each test uses its own channel: the SDK keeps one interface per port name."""

from __future__ import annotations

import math
import struct
import threading
import time

import numpy as np
import pytest

pytest.importorskip("piper_sdk")
pytest.importorskip("can")

from unisteer.robots import EmergencyStopError, RobotError, SafeRobot, SafetyConfig  # noqa: E402
from unisteer.robots.cameras import FakeCamera  # noqa: E402
from unisteer.robots.frames import angle_between  # noqa: E402
from unisteer.robots.piper import PiperCalibration, PiperConfig, PiperRobot  # noqa: E402
from unisteer.robots.virtual_piper import VirtualPiper  # noqa: E402

# piper_sdk 0.6 opens its bus with python-can's old `bustype=` keyword (python-can 4.2+ warns)
pytestmark = pytest.mark.filterwarnings("ignore:The 'bustype' argument is deprecated:DeprecationWarning")


def _config(channel: str, **kw) -> PiperConfig:
    return PiperConfig(can_name=channel, interface="virtual", **kw)


def _frames(arm: VirtualPiper, can_id: int) -> list[bytes]:
    with arm.lock:
        return [d for i, d in arm.frames if i == can_id]


def _wait(pred, timeout=3.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.005)
    return pred()


def test_connect_enables_and_the_end_pose_frames_carry_the_target_in_sdk_units():
    cal = PiperCalibration(base_from_task_pos=(0.25, 0.0, 0.0))
    with VirtualPiper("piper-bytes") as arm:
        robot = PiperRobot(_config("piper-bytes", calibration=cal, speed_percent=40))
        assert not any(arm.enabled)
        robot.connect()
        try:
            assert all(arm.enabled) and _frames(arm, 0x471)[0][:2] == bytes([0x07, 0x02])  # EnableArm(7)
            # one target: task (0.1, -0.05, 0.2) m -> base (0.35, -0.05, 0.2); 85 deg about y; half open
            robot.step(np.array([0.1, -0.05, 0.2, 0.0, math.radians(85.0), 0.0, 0.5]))
            robot.step(np.array([0.1, -0.05, 0.2, 0.0, 0.0, 0.3, 1.0]))
            rz = round(0.3 * 180_000 / math.pi)
            assert _wait(lambda: arm.pose == [350_000, -50_000, 200_000, 0, 0, rz])
            xy, zrx, ryrz = (_frames(arm, i) for i in (0x152, 0x153, 0x154))
            assert struct.unpack(">ii", xy[0]) == (350_000, -50_000)  # 0.001 mm
            assert struct.unpack(">ii", zrx[0]) == (200_000, 0)
            assert struct.unpack(">ii", ryrz[0]) == (85_000, 0)  # 0.001 deg
            assert struct.unpack(">ii", ryrz[1]) == (0, 17_189)
            grip = [struct.unpack(">iHBB", d) for d in _frames(arm, 0x159)]
            assert grip[-2:] == [(35_000, 1000, 0x01, 0), (70_000, 1000, 0x01, 0)]  # 0.07 m stroke
            mode = _frames(arm, 0x151)[-1]
            assert mode[:4] == bytes([0x01, 0x00, 40, 0x00])  # CAN control, MOVE P, 40 %, pos-vel
            assert _wait(lambda: arm.gripper == 70_000)
        finally:
            robot.disconnect()


def test_feedback_comes_back_in_the_task_frame_through_a_rotated_calibration():
    cal = PiperCalibration(base_from_task_pos=(0.3, -0.02, 0.05),
                           base_from_task_rotvec=(0.0, 0.0, math.pi / 2),
                           tcp_to_flange_rotvec=(0.1, -0.2, 0.05), tcp_offset=(0.0, 0.0, 0.02))
    with VirtualPiper("piper-feedback") as arm:
        cams = {"side": FakeCamera(16), "wrist": FakeCamera(16)}
        robot = PiperRobot(_config("piper-feedback", calibration=cal), cameras=cams)
        robot.connect()
        try:
            target = np.array([0.05, 0.08, 0.18, 2.9, -0.4, 0.3, 0.25])
            robot.step(target)
            with arm.lock:
                arm.joints_mdeg = [10_000, -20_000, 30_500, 0, 45_000, -90_000]
            assert _wait(lambda: np.abs(robot.pose()[:3] - target[:3]).max() < 2e-6)
            pose = robot.pose()
            assert angle_between(pose[3:6], target[3:6]) < 5e-5  # 0.001 deg quantisation
            assert abs(pose[6] - 0.25) < 1e-6
            assert _wait(lambda: robot.joints()[5] != 0.0)
            np.testing.assert_allclose(robot.joints(), np.radians([10, -20, 30.5, 0, 45, -90]), atol=1e-12)
            obs = robot.observe()
            assert obs["state"].shape == (7,) and obs["state"].dtype == np.float32  # image mode's layout
            assert obs["side"].shape == obs["wrist"].shape == (16, 16, 3) and cams["side"].frames == 1
        finally:
            robot.disconnect()


def test_stale_feedback_is_never_acted_on_and_the_safety_layer_stops_the_arm():
    with VirtualPiper("piper-stale") as arm:
        safe = SafeRobot(PiperRobot(_config("piper-stale", feedback_timeout_s=0.1)),
                         SafetyConfig(watchdog_s=None))
        safe.connect()
        try:
            here = safe.pose()
            arm.silent = True  # a cable pulled: no more feedback
            time.sleep(0.2)
            with pytest.raises(RobotError, match="stale"):
                safe.robot.pose()
            n_targets = len(_frames(arm, 0x154))
            with pytest.raises(RobotError, match="driver failed"):
                safe.send_chunk(np.tile(here, (5, 1)))
            assert safe.estopped and safe.counters()["safety/driver_errors"] == 1
            assert len(_frames(arm, 0x154)) == n_targets  # nothing was commanded on a stale pose
            assert _wait(lambda: arm.estopped)  # the quick stop (0x150, 0x01) went out
            assert _frames(arm, 0x150)[-1][0] == 0x01
        finally:
            safe.disconnect()


def test_emergency_stop_from_another_thread_mid_chunk_then_release():
    with VirtualPiper("piper-estop") as arm:
        safe = SafeRobot(PiperRobot(_config("piper-estop")), SafetyConfig(watchdog_s=None))
        safe.connect()
        try:
            start = safe.pose()
            chunk = np.tile(start, (90, 1))  # 3 s at 30 Hz
            chunk[:, 0] += np.linspace(0.0, 0.03, 90)
            timer = threading.Timer(0.15, safe.emergency_stop)
            timer.start()
            t0 = time.monotonic()
            report = safe.send_chunk(chunk)
            assert report.stopped == "estop" and 0 < report.steps < 90 and time.monotonic() - t0 < 2.9
            assert _wait(lambda: arm.estopped)
            with arm.lock:  # after the stop frame, no motion frame reached the arm
                ids = [i for i, _ in arm.frames]
            assert 0x154 not in ids[len(ids) - ids[::-1].index(0x150):]
            with pytest.raises(EmergencyStopError):
                safe.send_chunk(chunk[:1])
            frozen = list(arm.pose)
            time.sleep(0.05)
            assert arm.pose == frozen
            safe.release()  # resume (0x150, 0x02), re-enable, end-pose mode
            assert _wait(lambda: not arm.estopped)
            here = safe.pose()
            safe.send_chunk(here[None] + np.array([[0.005, 0, 0, 0, 0, 0, 0]]))
            assert _wait(lambda: abs(arm.pose[0] - round((here[0] + 0.005 + 0.25) * 1e6)) <= 1)
        finally:
            safe.disconnect()


def test_the_watchdog_holds_the_measured_pose_on_the_bus_when_commands_stop():
    with VirtualPiper("piper-watchdog") as arm:
        safe = SafeRobot(PiperRobot(_config("piper-watchdog")), SafetyConfig(watchdog_s=0.1))
        safe.connect()
        try:
            # connect sends no end-pose target (mode, gripper, enable only): every 0x154 is a hold
            assert _wait(lambda: safe.counters()["safety/watchdog_holds"] == 1, timeout=3.0)
            time.sleep(0.15)  # more than the watchdog's deadline again: still one hold
            with arm.lock:
                pose = list(arm.pose)
            xy, ryrz = _frames(arm, 0x152)[-1], _frames(arm, 0x154)[-1]
            assert len(_frames(arm, 0x154)) == 1  # one hold, not a stream
            assert struct.unpack(">ii", xy) == tuple(pose[:2])
            assert struct.unpack(">ii", ryrz) == tuple(pose[4:])
        finally:
            safe.disconnect()


def test_no_arm_or_no_port_is_one_line_robot_error():
    robot = PiperRobot(_config("piper-nobody", connect_timeout_s=0.2))
    with pytest.raises(RobotError, match="no end-pose feedback") as err:
        robot.connect()
    assert "\n" not in str(err.value)
    with pytest.raises(RobotError, match="cannot open the CAN port.*docs/real_robot.md") as err:
        PiperRobot(PiperConfig(can_name="unisteer-no-such-can")).connect()  # socketcan, checked
    assert "\n" not in str(err.value)


def test_reconnecting_on_the_same_port_reuses_the_sdk_interface():
    with VirtualPiper("piper-again") as arm:
        robot = PiperRobot(_config("piper-again"))
        robot.connect()
        robot.disconnect()
        with arm.lock:
            arm.enabled = [False] * 6  # power-cycled in between
        robot.connect()
        try:
            assert all(arm.enabled) and np.isfinite(robot.pose()).all()
        finally:
            robot.disconnect()


def test_first_contact_check_reads_and_nudges_the_arm_up_and_back(capsys):
    from unisteer.robots.piper import main

    with VirtualPiper("piper-check") as arm:
        with arm.lock:
            start = list(arm.pose)
            arm.joints_mdeg = [0, 90_000, -45_000, 0, 0, 0]
        assert main(["--can", "piper-check", "--interface", "virtual", "--nudge-mm", "10",
                     "--nudge-s", "0.2"]) == 0
        with arm.lock:
            end = list(arm.pose)
    out = __import__("json").loads(capsys.readouterr().out)
    assert out["end_pose"] == start and out["joints_deg"][1:3] == [90.0, -45.0]
    assert abs(out["moved_m"] - 0.01) < 1e-5  # up 10 mm, measured through the feedback
    assert end == start  # and back


def test_disconnect_with_stale_feedback_commands_nothing_and_still_closes():
    with VirtualPiper("piper-stale-close") as arm:
        robot = PiperRobot(_config("piper-stale-close", feedback_timeout_s=0.05))
        robot.connect()
        arm.silent = True
        time.sleep(0.1)
        n = len(_frames(arm, 0x154))
        robot.disconnect()  # no hold on a stale pose, no exception
        assert not robot.connected and len(_frames(arm, 0x154)) == n
