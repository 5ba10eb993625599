"""The safety layer, by commands that violate each limit, on a recording fake arm (no physics)."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from unisteer.robots import (
    EmergencyStopError,
    RobotBase,
    RobotError,
    SafeRobot,
    SafetyConfig,
    SafetyViolationError,
)
from unisteer.robots.frames import angle_between, matrix_from_rotvec, rotvec_from_matrix

HOME = np.array([0.0, -0.05, 0.22, np.pi, 0.0, 0.0, 1.0])


class FakeArm(RobotBase):
    """Goes exactly where it is told; records every command; its clock is set by the test."""

    def __init__(self, step_s: float = 0.0) -> None:
        self.measured = HOME.copy()
        self.sent: list[np.ndarray] = []
        self.holds = 0
        self.stops = 0
        self.clock = 0.0
        self.step_s = step_s
        self.fail_step = self.fail_stop = False

    def connect(self) -> None:
        pass

    def disconnect(self) -> None:
        pass

    def observe(self):
        return {"state": self.measured.astype(np.float32)}

    def pose(self) -> np.ndarray:
        return self.measured.copy()

    def step(self, target):
        if self.fail_step:
            raise OSError("bus off")
        if self.step_s:
            time.sleep(self.step_s)
        self.sent.append(np.array(target))
        self.measured = np.array(target)
        self.clock += 1 / 30
        return {"n": len(self.sent)}

    def hold(self) -> None:
        self.holds += 1

    def emergency_stop(self) -> None:
        self.stops += 1
        if self.fail_stop:
            raise OSError("bus off")

    def now(self) -> float:
        return self.clock


def _safe(arm=None, **kw) -> SafeRobot:
    return SafeRobot(arm or FakeArm(), SafetyConfig(watchdog_s=kw.pop("watchdog_s", None), **kw))


def test_a_target_inside_every_limit_is_sent_untouched():
    safe = _safe()
    target = HOME + np.array([0.01, -0.02, 0.03, 0.0, 0.0, 0.0, -0.5])
    report = safe.send_chunk(target[None])
    assert np.array_equal(safe.robot.sent[0], target) and report.steps == 1
    assert all(v == 0 for k, v in safe.counters().items() if "clamped" in k or "refused" in k)


def test_workspace_box_clips_the_position():
    safe = _safe(workspace_low=(-0.1, -0.1, 0.05), workspace_high=(0.1, 0.1, 0.3), max_step_translation=1.0)
    safe.send_chunk(np.array([[0.5, -0.5, 0.0, np.pi, 0, 0, 1.0]]))
    assert np.allclose(safe.robot.sent[0][:3], [0.1, -0.1, 0.05])
    assert safe.counters()["safety/clamped_workspace"] == 1


def test_per_step_translation_is_relative_to_the_measured_pose():
    safe = _safe(max_step_translation=0.01)
    far = HOME.copy()
    far[:3] += [0.03, 0.04, 0.0]  # 5 cm away
    safe.send_chunk(np.tile(far, (3, 1)))
    steps = np.array([s[:3] for s in safe.robot.sent])
    d = np.linalg.norm(np.diff(np.vstack([HOME[:3], steps]), axis=0), axis=1)
    np.testing.assert_allclose(d, 0.01, atol=1e-12)  # exactly the limit, each step
    direction = (steps[-1] - HOME[:3]) / np.linalg.norm(steps[-1] - HOME[:3])
    np.testing.assert_allclose(direction, [0.6, 0.8, 0.0], atol=1e-12)  # along the line to the target
    assert safe.counters()["safety/clamped_translation"] == 3


def test_per_step_rotation_is_brought_to_the_limit_along_the_shortest_rotation():
    safe = _safe(max_step_rotation=0.2)
    axis = np.array([0.0, 0.6, 0.8])
    turned = HOME.copy()
    turned[3:6] = rotvec_from_matrix(matrix_from_rotvec(HOME[3:6]) @ matrix_from_rotvec(axis * 1.0))
    safe.send_chunk(turned[None])
    sent = safe.robot.sent[0]
    assert abs(angle_between(HOME[3:6], sent[3:6]) - 0.2) < 1e-9
    rel = rotvec_from_matrix(matrix_from_rotvec(HOME[3:6]).T @ matrix_from_rotvec(sent[3:6]))
    np.testing.assert_allclose(rel, axis * 0.2, atol=1e-9)
    assert safe.counters()["safety/clamped_rotation"] == 1


@pytest.mark.parametrize("value,expected", [(1.7, 0.9), (-0.4, 0.1)])
def test_gripper_range(value, expected):
    safe = _safe(gripper_low=0.1, gripper_high=0.9)
    target = HOME.copy()
    target[6] = value
    safe.send_chunk(target[None])
    assert safe.robot.sent[0][6] == expected and safe.counters()["safety/clamped_gripper"] == 1


def test_refuse_mode_refuses_the_whole_chunk_before_anything_moves_holds_and_goes_on():
    safe = _safe(on_violation="refuse", max_step_translation=0.01)
    chunk = np.tile(HOME, (4, 1))
    chunk[:, 0] += [0.005, 0.01, 0.03, 0.035]  # target 2 jumps 2 cm from target 1
    report = safe.send_chunk(chunk)  # no exception: the run goes on
    assert report.stopped == "refused" and report.steps == 0 and report.sent.shape == (0, 7)
    assert "target 2 violates the translation" in report.info["refused"]
    assert safe.robot.sent == [] and safe.robot.holds == 1  # nothing moved; the arm was told to hold
    assert safe.counters()["safety/refused_chunks"] == 1 and safe.counts["refused_translation"] == 1
    assert safe.stopped is None  # a refusal is not a stop: the next chunk runs
    assert safe.send_chunk(chunk[:2]).steps == 2


def test_a_target_the_arm_refuses_mid_chunk_is_held_and_the_rest_skipped():
    from unisteer.robots import TargetRefusedError

    arm = FakeArm()
    inner = arm.step

    def step(target):
        if len(arm.sent) == 2:
            arm.step = inner  # once
            raise TargetRefusedError("no IK solution")
        return inner(target)

    arm.step = step
    safe = _safe(arm)
    report = safe.send_chunk(np.tile(HOME, (5, 1)))
    assert report.stopped == "refused" and report.steps == 2 and "no IK solution" in report.info["refused"]
    assert arm.holds == 1 and safe.counters()["safety/arm_refused"] == 1 and safe.stopped is None
    assert safe.send_chunk(np.tile(HOME, (3, 1))).steps == 3


def test_a_driver_stop_latches_without_the_hardware_stop_and_release_recovers():
    from unisteer.robots import FeedbackLostError, RobotStoppedError

    class Arm(FakeArm):
        recovered = 0
        lost = True

        def pose(self):
            if self.lost:
                raise FeedbackLostError("feedback stale")
            return super().pose()

        def recover(self):
            self.recovered += 1

    arm = Arm()
    safe = _safe(arm)
    with pytest.raises(FeedbackLostError, match="stale") as err:
        safe.send_chunk(np.tile(HOME, (3, 1)))
    assert isinstance(err.value, RobotStoppedError) and err.value.kind == "feedback"
    assert not err.value.resets and "no reset" in err.value.recovery
    assert arm.stops == 0 and not safe.estopped and isinstance(safe.stopped, FeedbackLostError)
    assert safe.counters()["safety/stops_feedback"] == 1 and safe.counters()["safety/driver_errors"] == 0
    with pytest.raises(FeedbackLostError):  # latched: nothing leaves the layer
        safe.send_chunk(HOME[None])
    assert arm.sent == [] and not safe.check_watchdog()
    arm.lost = False
    safe.release()  # the driver's recover(), not its resume()
    assert arm.recovered == 1 and safe.stopped is None and safe.send_chunk(HOME[None]).steps == 1


def test_the_operators_stop_holds_and_latches():
    from unisteer.robots import OperatorStopError

    arm = FakeArm()
    safe = _safe(arm)
    safe.stop()
    assert arm.holds == 1 and arm.stops == 0 and isinstance(safe.stopped, OperatorStopError)
    with pytest.raises(OperatorStopError):
        safe.send_chunk(HOME[None])
    safe.release()
    assert safe.send_chunk(HOME[None]).steps == 1 and safe.counters()["safety/releases"] == 1


@pytest.mark.parametrize("bad", [np.full((2, 7), np.nan), np.zeros((2, 6)), np.zeros((0, 7))])
def test_malformed_chunks_are_refused(bad):
    safe = _safe()
    with pytest.raises(SafetyViolationError):
        safe.send_chunk(bad)
    assert safe.robot.sent == []


def test_watchdog_holds_once_when_commands_stop_and_rearms_on_the_next_chunk():
    arm = FakeArm()
    safe = SafeRobot(arm, SafetyConfig(watchdog_s=0.5, watchdog_poll_s=10.0))  # thread idle: checks by hand
    safe.connect()
    try:
        safe.send_chunk(HOME[None])
        arm.clock += 0.4
        assert not safe.check_watchdog() and arm.holds == 0
        arm.clock += 0.2
        assert safe.check_watchdog() and arm.holds == 1
        arm.clock += 5.0
        assert not safe.check_watchdog() and arm.holds == 1  # holding: not a stream of holds
        safe.send_chunk(HOME[None])
        arm.clock += 0.6
        assert safe.check_watchdog() and arm.holds == 2
        assert safe.counters()["safety/watchdog_holds"] == 2
    finally:
        safe.disconnect()


def test_watchdog_thread_fires_on_its_own():
    arm = FakeArm()
    arm.now = time.monotonic  # wall clock
    safe = SafeRobot(arm, SafetyConfig(watchdog_s=0.05, watchdog_poll_s=0.01))
    safe.connect()
    try:
        end = time.monotonic() + 60.0  # reached only on failure
        while arm.holds == 0 and time.monotonic() < end:
            time.sleep(0.01)
        assert arm.holds == 1
    finally:
        safe.disconnect()


def test_emergency_stop_from_another_thread_stops_a_chunk_at_once_and_latches():
    arm = FakeArm(step_s=0.01)
    safe = _safe(arm)
    stopped_at: list[float] = []

    def stop():
        t = time.monotonic()
        safe.emergency_stop()  # never waits for the running chunk's lock
        stopped_at.append(time.monotonic() - t)

    threading.Timer(0.05, stop).start()
    report = safe.send_chunk(np.tile(HOME, (200, 1)))  # 2 s if not stopped
    assert report.stopped == "estop" and report.steps < 200 and arm.stops == 1
    assert stopped_at[0] < 0.5  # did not wait for the chunk (2 s) holding the layer's lock
    n = len(arm.sent)
    with pytest.raises(EmergencyStopError):
        safe.send_chunk(HOME[None])
    safe.hold()  # ignored while stopped
    assert len(arm.sent) == n and arm.holds == 0 and safe.counters()["safety/emergency_stops"] == 1
    safe.release()
    assert safe.send_chunk(HOME[None]).steps == 1


def test_emergency_stop_latches_even_when_the_driver_raises():
    arm = FakeArm()
    arm.fail_stop = True
    safe = _safe(arm)
    safe.emergency_stop()  # does not raise
    assert safe.estopped and safe.counters()["safety/estop_driver_errors"] == 1
    assert "bus off" in safe.last_error
    with pytest.raises(EmergencyStopError):
        safe.send_chunk(HOME[None])


def test_a_driver_error_mid_chunk_emergency_stops():
    from unisteer.robots import DriverFailedError

    arm = FakeArm()
    safe = _safe(arm)
    safe.send_chunk(HOME[None])
    arm.fail_step = True
    with pytest.raises(DriverFailedError, match="driver failed.*bus off") as err:
        safe.send_chunk(np.tile(HOME, (3, 1)))
    assert isinstance(err.value, RobotError) and err.value.kind == "driver"
    assert safe.estopped and arm.stops == 1 and safe.counters()["safety/driver_errors"] == 1
    with pytest.raises(DriverFailedError):  # latched (an emergency stop, described as the failure)
        safe.send_chunk(HOME[None])
    arm.fail_step = False
    safe.release()
    assert safe.send_chunk(HOME[None]).steps == 1


def test_config_is_checked():
    with pytest.raises(ValueError, match="workspace_low"):
        SafetyConfig(workspace_low=(0, 0, 0), workspace_high=(0.1, -0.1, 0.1))
    with pytest.raises(ValueError, match="max_step_translation"):
        SafetyConfig(max_step_translation=0.0)
    with pytest.raises(ValueError, match="gripper"):
        SafetyConfig(gripper_low=0.5, gripper_high=0.2)


def test_a_stop_that_lands_inside_the_drivers_step_is_a_stop_not_a_driver_error():
    """The latch is checked before each target; a stop arriving after that check is refused by the
    driver itself (as the Piper driver does): the chunk ends as stopped, not as a failure."""
    arm = FakeArm()
    safe = _safe(arm)
    inner = arm.step

    def step(target):
        if len(arm.sent) == 2:
            safe.emergency_stop()  # "another thread", at the worst moment
            raise EmergencyStopError("driver: stopped")
        return inner(target)

    arm.step = step
    report = safe.send_chunk(np.tile(HOME, (5, 1)))
    assert report.stopped == "estop" and report.steps == 2
    assert safe.counters()["safety/driver_errors"] == 0 and safe.estopped


def test_an_arm_that_reports_its_own_emergency_stop_is_latched_as_one():
    arm = FakeArm()
    safe = _safe(arm)

    def step(target):
        raise EmergencyStopError("driver: the arm reports an emergency stop")

    arm.step = step
    with pytest.raises(EmergencyStopError, match="the arm reports an emergency stop"):
        safe.send_chunk(HOME[None])
    assert safe.estopped and arm.stops == 1 and safe.counters()["safety/driver_errors"] == 0
    assert safe.counters()["safety/emergency_stops"] == 1


def test_late_control_periods_are_counted():
    arm = FakeArm()
    inner = arm.step
    arm.step = lambda target: {**inner(target), "late": len(arm.sent) % 2 == 0}
    safe = _safe(arm)
    assert safe.send_chunk(np.tile(HOME, (5, 1))).late_steps == 2
    assert safe.counters()["safety/late_steps"] == 2


def test_the_real_piper_gets_conservative_limits_by_default_and_the_simulator_its_own():
    """``--robot piper`` defaults to PIPER_SAFETY (docs/real_robot.md says where each number comes
    from); ``--robot sim-piper`` keeps the simulator's generous limits."""
    from dataclasses import asdict

    from unisteer.envs import make
    from unisteer.robots.piper import PIPER_SAFETY
    from unisteer.robots.scene import _configs, scene_options
    from unisteer.robots.sim import ROBOTS

    assert scene_options("piper")["safety"] == asdict(PIPER_SAFETY)
    _, piper_config, safety, _ = _configs({"calibration": "builtin"})
    assert safety == PIPER_SAFETY and piper_config.speed_percent == 20
    sim = SafetyConfig()
    assert PIPER_SAFETY.max_step_translation == 0.005 < sim.max_step_translation  # 0.15 against 1.5 m/s
    assert PIPER_SAFETY.max_step_rotation == 0.05 < sim.max_step_rotation
    assert PIPER_SAFETY.max_step_rotation * 30 <= 3.0 / 2  # half the SDK's 3 rad/s per joint
    assert PIPER_SAFETY.watchdog_s == 0.3 < sim.watchdog_s
    env = make("pick_spoon")
    try:
        sim_limits = ROBOTS["sim-piper"](env)
        assert sim_limits.max_step_translation == sim.max_step_translation  # the simulator's, unchanged
    finally:
        env.close()


def test_the_real_arms_box_holds_every_tasks_scene_and_lies_within_the_pipers_reach():
    from itertools import product

    from unisteer.envs.registry import task_class
    from unisteer.robots.piper import PIPER_SAFETY, PiperCalibration

    lo, hi = np.array(PIPER_SAFETY.workspace_low), np.array(PIPER_SAFETY.workspace_high)
    for name in ("pick_spoon", "stack_blocks", "insert_square", "fold_towel"):
        cls = task_class(name)
        home = np.array(cls.default_config().home_pos)
        assert np.all(lo <= home) and np.all(home <= hi), name
        for region in (cls.id_region, cls.ood_region):  # every object placement's x, y
            for key, (a, b) in region.bounds.items():
                if key.endswith("x"):
                    assert lo[0] <= a and b <= hi[0], (name, key)
                elif key.endswith("y"):
                    assert lo[1] <= a and b <= hi[1], (name, key)
    fk = pytest.importorskip("piper_sdk.kinematics").C_PiperForwardKinematics()
    shoulder = fk._d[0] / 1000  # the SDK's DH parameters, m
    reach = (fk._a[2] + np.hypot(fk._a[3], fk._d[3])) / 1000  # upper arm + forearm to the wrist
    flange = fk._d[5] / 1000
    base = np.array(PiperCalibration().base_from_task_pos)
    for corner in product(*zip(lo, hi, strict=True)):  # pointing down: the wrist above the TCP
        wrist = base + np.array(corner) + np.array([0.0, 0.0, flange])
        assert np.linalg.norm(wrist - np.array([0.0, 0.0, shoulder])) < reach - 0.01, corner
