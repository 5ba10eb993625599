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


def _wait(pred, timeout=60.0) -> bool:
    """Poll ``pred`` until it holds (the virtual bus's threads deliver), up to ``timeout`` s: a limit
    reached only on failure, so a loaded host does not fail the test."""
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


def _silence(arm: VirtualPiper, seconds: float, after: float = 0.0) -> threading.Timer:
    """No feedback from the arm for ``seconds``, ``after`` s from now (a reader starved, a cable
    loose): every feedback frame of that time is lost."""

    def go():
        arm.silent = True
        time.sleep(seconds)
        arm.silent = False

    timer = threading.Timer(after, go)
    timer.start()
    return timer


def test_a_late_reading_is_waited_out_commanding_nothing_and_the_chunk_goes_on():
    """The documented dry run died on one reading 0.390 s old (> 0.25 s): now the driver waits for a
    fresh one (the arm keeps its last target) and the chunk carries on."""
    with VirtualPiper("piper-late") as arm:
        safe = SafeRobot(PiperRobot(_config("piper-late")), SafetyConfig(watchdog_s=None))
        safe.connect()
        try:
            here = safe.pose()
            chunk = np.tile(here, (30, 1))
            chunk[:, 0] += np.linspace(0.0, 0.01, 31)[1:]
            timer = _silence(arm, 0.4, after=0.2)  # the 0.39 s reading, and a bit more
            report = safe.send_chunk(chunk)
            timer.join()
            assert report.steps == 30 and report.stopped == "" and safe.stopped is None
            assert not safe.estopped and all(f[0] != 0x01 for f in _frames(arm, 0x150))
            counts = safe.counters()
            assert counts["piper/stale_readings"] >= 1 and counts["piper/stale_recovered"] >= 1
            assert counts.get("piper/feedback_lost", 0) == 0 and counts["safety/driver_errors"] == 0
            assert 100 <= counts["piper/stale_wait_max_ms"] <= 1000
            assert _wait(lambda: abs(arm.pose[0] - round((chunk[-1, 0] + 0.25) * 1e6)) <= 1)
        finally:
            safe.disconnect()


def test_feedback_lost_beyond_the_bound_pauses_without_the_estop_and_then_recovers():
    from unisteer.robots import FeedbackLostError

    with VirtualPiper("piper-stale") as arm:
        safe = SafeRobot(PiperRobot(_config("piper-stale", feedback_timeout_s=0.1, stale_wait_s=0.2)),
                         SafetyConfig(watchdog_s=None))
        safe.connect()
        try:
            here = safe.pose()
            arm.silent = True  # a cable pulled: no more feedback
            time.sleep(0.15)
            with pytest.raises(FeedbackLostError, match="stale"):
                safe.robot.pose()
            n_targets = len(_frames(arm, 0x154))
            with pytest.raises(FeedbackLostError, match="stayed stale for 0.2 s") as err:
                safe.send_chunk(np.tile(here, (5, 1)))
            assert err.value.kind == "feedback" and not err.value.resets
            assert len(_frames(arm, 0x154)) == n_targets  # nothing was commanded on a stale pose
            assert not safe.estopped and not arm.estopped and _frames(arm, 0x150)[-1][0] != 0x01
            assert isinstance(safe.stopped, FeedbackLostError)
            counts = safe.counters()
            assert counts["safety/stops_feedback"] == 1 and counts["safety/driver_errors"] == 0
            with pytest.raises(FeedbackLostError):
                safe.release()  # still no feedback: stays latched
            arm.silent = False
            safe.release()  # fresh feedback: no reset, the arm holds where it is
            assert safe.stopped is None and arm.resets == 1  # only the connect's reset
            report = safe.send_chunk(here[None] + np.array([[0.004, 0, 0, 0, 0, 0, 0]]))
            assert report.steps == 1
            assert _wait(lambda: abs(arm.pose[0] - round((here[0] + 0.004 + 0.25) * 1e6)) <= 1)
        finally:
            safe.disconnect()


def test_emergency_stop_mid_chunk_lets_the_arm_sink_and_release_is_a_reset_then_two_enables():
    """As on the hardware (piper_sdk issue 66): after the stop the arm sinks slowly with damping;
    the release cuts power at once (the arm drops unless supported), needs two enables, and the
    driver waits until every motor reports enabled."""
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
            with pytest.raises(EmergencyStopError) as err:
                safe.send_chunk(chunk[:1])
            assert err.value.resets and "support it" in err.value.recovery
            with arm.lock:
                before = list(arm.pose)
            time.sleep(0.3)
            with arm.lock:
                after = list(arm.pose)
            assert before[2] - after[2] >= 3_000  # sinking (15 mm/s here), not holding
            assert after[:2] == before[:2] and after[3:] == before[3:]
            n_enable = len(_frames(arm, 0x471))
            safe.release()  # unsupported: the reset drops it; returns once every motor is enabled
            assert all(arm.enabled) and not arm.estopped and arm.resets == 2  # connect's + this one
            assert _frames(arm, 0x150)[-1][0] == 0x02 and len(_frames(arm, 0x471)) - n_enable >= 2
            assert arm.counts["ignored_enables"] >= 2  # the first enable after each reset
            assert safe.robot.status()["arm_status"] == 0
            dropped = safe.pose()
            assert dropped[2] < after[2] / 1e6 - 0.05  # it fell when the power was cut
            # the next chunk starts from where it fell: the step limit keeps it from jumping back
            report = safe.send_chunk(np.tile(start, (3, 1)))
            assert report.steps == 3 and safe.counters()["safety/clamped_translation"] >= 1
            assert abs(np.linalg.norm(report.sent[0][:3] - dropped[:3]) - 0.05) < 1e-9  # the limit: 5 cm
        finally:
            safe.disconnect()


def test_one_enable_after_the_reset_leaves_the_simulated_arm_disabled():
    """What the old release did (resume, one enable, end-pose mode) leaves the arm unpowered and
    deaf to targets: the simulator must not be kinder than the arm."""
    with VirtualPiper("piper-once") as arm:
        robot = PiperRobot(_config("piper-once"))
        robot.connect()
        try:
            arm.supported = True
            sdk = robot._sdk
            sdk.EmergencyStop(0x01)
            assert _wait(lambda: arm.estopped)
            sdk.EmergencyStop(0x02)
            sdk.EnableArm(7)
            sdk.MotionCtrl_2(0x01, 0x00, 20, 0x00)
            time.sleep(0.3)
            assert not any(arm.enabled) and not any(sdk.GetArmEnableStatus())
            ignored = arm.counts["ignored"]
            sdk.EndPoseCtrl(*arm.pose)
            assert _wait(lambda: arm.counts["ignored"] == ignored + 1)
            sdk.EnableArm(7)  # the second enable
            assert _wait(lambda: all(sdk.GetArmEnableStatus()))
        finally:
            robot.disconnect()


def test_the_arm_reporting_its_own_emergency_stop_latches_the_layer():
    with VirtualPiper("piper-own-stop") as arm:
        safe = SafeRobot(PiperRobot(_config("piper-own-stop")), SafetyConfig(watchdog_s=None))
        safe.connect()
        try:
            here = safe.pose()
            with arm.lock:
                arm.estopped = True  # the teach pendant's stop, another process's 0x150
            time.sleep(0.05)
            with pytest.raises(EmergencyStopError, match="arm reports emergency stop"):
                safe.send_chunk(np.tile(here, (3, 1)))
            assert safe.estopped and safe.counters()["piper/arm_estops"] == 1
            arm.supported = True
            safe.release()
            assert safe.send_chunk(here[None]).steps == 1
        finally:
            safe.disconnect()


@pytest.mark.parametrize("fault,err_code,words", [(0x07, 0, "a collision"),
                                                  (0x00, 1 << 9, "joint 2 angle limit"),
                                                  (0x05, 1 << 2, "joint 3 communication")])
def test_an_arm_fault_pauses_the_layer_and_the_release_resets_it(fault, err_code, words):
    from unisteer.robots import ArmFaultError

    channel = f"piper-fault-{fault}-{err_code}"
    with VirtualPiper(channel) as arm:
        safe = SafeRobot(PiperRobot(_config(channel)), SafetyConfig(watchdog_s=None))
        safe.connect()
        try:
            here = safe.pose()
            chunk = np.tile(here, (20, 1))
            chunk[:, 1] += np.linspace(0.0, 0.004, 20)
            def inject():
                with arm.lock:
                    arm.fault, arm.err_code = fault, err_code

            timer = threading.Timer(0.2, inject)
            timer.start()
            with pytest.raises(ArmFaultError, match=words) as err:
                safe.send_chunk(chunk)
            timer.join()
            assert err.value.resets and not safe.estopped and not arm.estopped
            n = len(_frames(arm, 0x154))
            with pytest.raises(ArmFaultError):
                safe.send_chunk(here[None])
            assert len(_frames(arm, 0x154)) == n  # nothing more was commanded
            counts = safe.counters()
            assert counts["piper/arm_faults"] == 1 and counts["safety/stops_arm_fault"] == 1
            arm.supported = True
            safe.release()  # a reset clears the fault; enabled twice
            assert arm.fault == 0 and arm.err_code == 0 and all(arm.enabled) and arm.resets == 2
            assert safe.send_chunk(safe.pose()[None]).steps == 1
        finally:
            safe.disconnect()


def test_a_target_the_arm_refuses_is_held_and_the_rest_of_the_chunk_skipped():
    with VirtualPiper("piper-refuse") as arm:
        safe = SafeRobot(PiperRobot(_config("piper-refuse")), SafetyConfig(watchdog_s=None))
        safe.connect()
        try:
            here = safe.pose()
            chunk = np.tile(here, (30, 1))
            chunk[:, 1] += np.linspace(0.0, 0.006, 30)
            timer = threading.Timer(0.25, lambda: setattr(arm, "fault", 0x04))  # beyond a joint limit
            timer.start()
            report = safe.send_chunk(chunk)
            timer.join()
            assert report.stopped == "refused" and 0 < report.steps < 30
            assert "joint limit" in report.info["refused"] and safe.stopped is None
            assert safe.counters()["safety/arm_refused"] == 1 and safe.counters()["safety/holds"] == 1
            assert _wait(lambda: arm.fault == 0)  # the hold was a target the arm took
            again = safe.send_chunk(chunk[report.steps:report.steps + 5])
            assert again.steps == 5 and again.stopped == ""
        finally:
            safe.disconnect()


def test_a_dropped_can_frame_does_not_stop_the_chunk_or_the_release():
    with VirtualPiper("piper-drop") as arm:
        safe = SafeRobot(PiperRobot(_config("piper-drop")), SafetyConfig(watchdog_s=None))
        safe.connect()
        try:
            here = safe.pose()
            chunk = np.tile(here, (20, 1))
            chunk[:, 0] += np.linspace(0.0, 0.004, 21)[1:]
            threading.Timer(0.2, arm.drop, (0x154,)).start()  # one target frame lost on the bus
            threading.Timer(0.3, arm.drop, (0x152,)).start()  # and half of another
            report = safe.send_chunk(chunk)
            assert report.steps == 20 and report.stopped == "" and arm.counts["dropped"] == 2
            assert _wait(lambda: abs(arm.pose[0] - round((chunk[-1, 0] + 0.25) * 1e6)) <= 1)
            safe.emergency_stop()
            arm.supported = True
            arm.drop(0x471, 2)  # enable frames lost during the release: it sends more
            safe.release()
            assert all(arm.enabled) and safe.stopped is None and arm.counts["dropped"] == 4
        finally:
            safe.disconnect()


def test_a_follower_left_in_master_slave_mode_is_reset_on_connect():
    with VirtualPiper("piper-ms", master_slave=True) as arm:
        robot = PiperRobot(_config("piper-ms", reset_on_connect=False))
        robot.connect()
        try:  # not reset: it keeps its master-slave mode and ignores the PC's targets
            ignored = arm.counts["ignored"]
            robot.step(robot.pose() + np.array([0.003, 0, 0, 0, 0, 0, 0]))
            assert _wait(lambda: arm.counts["ignored"] == ignored + 1) and arm.master_slave
        finally:
            robot.disconnect()
        with arm.lock:
            arm.enabled = [False] * 6  # resting again (power-cycled)
        robot = PiperRobot(_config("piper-ms"))
        robot.connect()  # resting: reset (nothing to drop), then enabled twice
        try:
            assert not arm.master_slave and arm.resets == 1 and all(arm.enabled)
            here = robot.pose()
            robot.step(here + np.array([0.003, 0, 0, 0, 0, 0, 0]))
            assert _wait(lambda: abs(arm.pose[0] - round((here[0] + 0.003 + 0.25) * 1e6)) <= 1)
        finally:
            robot.disconnect()


def test_an_enabled_arm_is_not_reset_on_connect():
    with VirtualPiper("piper-up") as arm:
        robot = PiperRobot(_config("piper-up"))
        robot.connect()
        robot.disconnect()  # holds; the motors stay enabled (disable_on_disconnect=False)
        robot.connect()
        try:
            assert arm.resets == 1 and not arm.limp  # only the first connect's (resting) reset
        finally:
            robot.disconnect()


def test_an_unconfigured_gripper_is_not_closed_on_connect():
    with VirtualPiper("piper-grip", gripper_zeroed=False) as arm:
        with arm.lock:
            arm.gripper = arm.gripper_target = 40_000  # open, but never zeroed
        robot = PiperRobot(_config("piper-grip"))
        robot.connect()
        try:
            robot.step(robot.pose())
            time.sleep(0.05)
            assert _frames(arm, 0x159) == [] and arm.gripper == 40_000
            assert robot.counters()["piper/gripper_unconfigured"] == 1 and not robot.gripper_ok
        finally:
            robot.disconnect()
    with VirtualPiper("piper-grip-ok") as arm:
        with arm.lock:
            arm.gripper = arm.gripper_target = 40_000
        robot = PiperRobot(_config("piper-grip-ok"))
        robot.connect()  # zeroed: enabled at its measured width, not at 0
        try:
            assert _wait(lambda: len(_frames(arm, 0x159)) == 1)
            assert struct.unpack(">iHBB", _frames(arm, 0x159)[0])[:3] == (40_000, 1000, 0x01)
            time.sleep(0.05)
            assert arm.gripper == 40_000
        finally:
            robot.disconnect()


def test_the_watchdog_holds_the_measured_pose_on_the_bus_when_commands_stop():
    with VirtualPiper("piper-watchdog") as arm:
        safe = SafeRobot(PiperRobot(_config("piper-watchdog")), SafetyConfig(watchdog_s=0.1))
        safe.connect()
        try:
            # connect sends no end-pose target (mode, gripper, enable only): every 0x154 is a hold
            assert _wait(lambda: safe.counters()["safety/watchdog_holds"] == 1)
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
