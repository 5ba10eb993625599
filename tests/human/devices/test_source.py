"""The shared input -> chunk mapping and :class:`TeleopHuman`'s deadman rules, on a scripted device
(a recorded command stream), and one takeover driving a real task through ``execute_chunk``."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from unisteer.envs.geometry import quat_from_rotvec, quat_mul, rotvec_from_quat
from unisteer.errors import UserError
from unisteer.human.devices import (
    DEVICES,
    Command,
    TeleopConfig,
    TeleopHuman,
    make_device,
    make_source,
    track_chunk,
    velocity_chunk,
)
from unisteer.human.devices.command import apply_deadzone

POSE = np.array([0.4, 0.0, 0.3, 0.0, 0.0, 0.0, 0.8])


class Recorded:
    """An input device replaying a list of commands, one per boundary."""

    name = "recorded"

    def __init__(self, commands: list[Command]) -> None:
        self.commands = list(commands)
        self.opened = self.closed = 0

    def open(self) -> None:
        self.opened += 1

    def read(self) -> Command:
        return self.commands.pop(0)

    def close(self) -> None:
        self.closed += 1


def v(*entries: float) -> np.ndarray:
    return np.array(entries + (0.0,) * (6 - len(entries)))


def test_velocity_chunk_units_frame_and_limits():
    config = TeleopConfig(max_lin_speed=0.2, max_ang_speed=1.5, deadzone=0.0, operator_yaw=math.pi / 2)
    chunk, clamped = velocity_chunk(POSE, v(1.0), 0.8, 6, config)
    # the operator faces world +y: their "forward" (+x) is world +y; 0.2 m/s for 6 steps at 30 Hz
    travel = np.outer(np.arange(1, 7) / 30, [0, 0.2, 0])
    np.testing.assert_allclose(chunk[:, :3] - POSE[:3], travel, atol=1e-12)
    assert not clamped and chunk.shape == (6, 7) and np.all(chunk[:, 6] == 0.8)
    chunk, clamped = velocity_chunk(POSE, v(0, 0, 3.0, 0, 0, -1.0), 2.0, 6, config)  # out of range
    assert clamped and chunk[-1, 2] - 0.3 == pytest.approx(0.2 * 6 / 30) and np.all(chunk[:, 6] == 1.0)
    np.testing.assert_allclose(chunk[-1, 3:6], [0, 0, -1.5 * 6 / 30], atol=1e-12)
    # rotation composes on the left (world frame) with the current orientation
    tilted = np.concatenate([POSE[:3], [0.3, 0.0, 0.0], [1.0]])
    chunk, _ = velocity_chunk(tilted, v(0, 0, 0, 0, 0, 1.0), 1.0, 3, TeleopConfig(deadzone=0.0))
    expect = rotvec_from_quat(quat_mul(quat_from_rotvec([0, 0, 0.1]), quat_from_rotvec([0.3, 0, 0])))
    np.testing.assert_allclose(chunk[-1, 3:6], expect, atol=1e-12)
    with pytest.raises(ValueError, match="finite"):
        velocity_chunk(POSE, np.array([np.nan] * 6), 1.0, 4, config)


def test_deadzone_is_continuous_and_reaches_one():
    out = apply_deadzone(np.array([0.04, -0.05, 0.0525, -1.0, 1.0, 0.5]), 0.05)
    np.testing.assert_allclose(out, [0, 0, 0.0025 / 0.95, -1.0, 1.0, 0.45 / 0.95], atol=1e-12)


def test_track_chunk_reaches_near_targets_and_limits_far_ones():
    config = TeleopConfig(max_lin_speed=0.15, max_ang_speed=1.0)
    near = POSE[:6] + np.array([0.01, 0, 0, 0, 0, 0])
    chunk, limited = track_chunk(POSE, near, 0.8, 16, config)
    assert not limited and np.allclose(chunk[-1, :6], near)
    far = POSE[:6] + np.array([0.0, 0.3, 0.0, 0.0, 0.0, 1.2])
    chunk, limited = track_chunk(POSE, far, 0.8, 16, config)
    assert limited
    steps = np.linalg.norm(np.diff(chunk[:, :3], axis=0), axis=1)
    np.testing.assert_allclose(steps, 0.15 / 30, atol=1e-12)  # at the speed limit, no faster
    assert chunk[-1, 5] == pytest.approx(16 / 30)


def test_deadman_takeover_continue_handback_and_gripper():
    up = v(0, 0, 1.0)
    stream = [
        Command(engaged=False, velocity=up),  # deflected but the deadman is not held
        Command(engaged=True, velocity=up),
        Command(engaged=True, velocity=up, gripper=0.0),
        Command(engaged=False),
        Command(engaged=False, velocity=up * 0.5, motion_engages=True),  # a motion device
        Command(engaged=False, velocity=up * 0.01, motion_engages=True),  # inside the deadzone
    ]
    human = TeleopHuman(Recorded(stream), TeleopConfig(), horizon=4)
    human.begin_round(0)
    human.begin_episode(None)
    obs, proposed = {"state": POSE}, np.tile(POSE, (4, 1))
    decisions = [human.intervene(None, obs, proposed) for _ in stream]
    assert [d.reason for d in decisions] == ["", "takeover", "continue", "handback", "takeover", "handback"]
    assert decisions[0].chunk is None and decisions[3].chunk is None and decisions[5].chunk is None
    assert np.all(decisions[1].chunk[:, 6] == 0.8) and np.all(decisions[2].chunk[:, 6] == 0.0)
    assert decisions[4].chunk[-1, 2] > POSE[2]
    assert human.round_counts == {"policy": 1, "takeover": 2, "continue": 1, "handback": 2}
    assert human.counters["takeovers"] == 2 and human.counters["chunks"] == 3


def test_pure_episode_is_the_humans_and_a_released_deadman_holds_the_pose():
    state = np.concatenate([POSE[:6], [0.3]])
    stream = [Command(engaged=False), Command(engaged=True, velocity=v(1.0)), Command(engaged=False)]
    human = TeleopHuman(Recorded(stream), TeleopConfig(), horizon=4)
    human.begin_episode(None, pure=True)
    ds = [human.intervene(None, {"state": state}, np.zeros((0,))) for _ in stream]
    assert [d.reason for d in ds] == ["pure"] * 3
    np.testing.assert_allclose(ds[0].chunk[:, :6], np.tile(state[:6], (4, 1)), atol=1e-12)
    assert np.all(ds[0].chunk[:, 6] == 0.3)  # from the measured openness
    assert ds[1].chunk[-1, 0] > state[0]
    np.testing.assert_allclose(ds[2].chunk[:, :6], np.tile(state[:6], (4, 1)), atol=1e-12)


def test_state_dict_round_trip_and_device_mismatch():
    human = TeleopHuman(Recorded([Command(engaged=True)]), horizon=4)
    human.begin_episode(None)
    human.intervene(None, {"state": POSE}, np.tile(POSE, (4, 1)))
    state = human.state_dict()
    other = TeleopHuman(Recorded([]), horizon=4)
    other.load_state_dict(state)
    assert other.counters == human.counters
    with pytest.raises(ValueError, match="'gamepad' device"):
        make_source("gamepad").load_state_dict(state)
    with pytest.raises(RuntimeError, match="before begin_episode"):
        TeleopHuman(Recorded([]), horizon=4).intervene(None, {"state": POSE}, POSE[None])


def test_registry_errors_are_one_line_user_errors():
    assert set(DEVICES) == {"leader_arm", "spacemouse", "gamepad", "keyboard", "pygame_keyboard"}
    with pytest.raises(UserError, match="unknown takeover device 'joystick'"):
        make_device("joystick")
    with pytest.raises(UserError, match=r"gamepad: unknown options \['deadman'\]"):
        make_device("gamepad", deadman=4)
    with pytest.raises(UserError, match="leader_arm: LeaderArmConfig.scale must be > 0"):
        make_device("leader_arm", scale=0.0)
    with pytest.raises(UserError, match="teleop settings: TeleopConfig.deadzone"):
        make_source("keyboard", teleop={"deadzone": 1.0})
    source = make_source("leader_arm", horizon=8, teleop={"max_lin_speed": 0.1}, channel="can3")
    assert source.horizon == 8 and source.device.config.channel == "can3" and not source.opened
    keyboard = make_device("keyboard", keymap={"moves": {"u": (2, 1.0)}, "toggle_key": "t"})
    keyboard.keys.press("u")
    assert keyboard.keys.command().velocity.tolist() == [0, 0, 1, 0, 0, 0]
    with pytest.raises(UserError, match="keyboard: KeyMap.moves"):
        make_device("keyboard", keymap={"moves": {"u": (7, 1.0)}})


def test_importing_the_devices_imports_no_device_library():
    code = (
        "import sys, unisteer.human, unisteer.human.devices as d; d.make_source('gamepad');"
        "print(sorted(m for m in ('pygame','pynput','pyspacemouse','easyhid','piper_sdk','can')"
        " if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_a_takeover_moves_the_task_tcp_as_commanded():
    from unisteer.envs import execute_chunk, make

    env = make("pick_spoon")
    obs, _ = env.reset(seed=0)
    start = obs["state"][:3].astype(np.float64).copy()
    stream = [Command(engaged=True, velocity=v(0, 0, 1.0), gripper=0.0)] * 3 + [Command(engaged=False)]
    human = TeleopHuman(Recorded(stream), TeleopConfig(max_lin_speed=0.1), horizon=16)
    human.begin_episode(env)
    for _ in range(3):
        d = human.intervene(env, obs, np.tile(obs["state"][:7], (16, 1)))
        obs = execute_chunk(env, d.chunk).obs
    moved = obs["state"][:3] - start
    commanded = 3 * 0.1 * 16 / 30  # m: 3 chunks up at 0.1 m/s
    assert abs(moved[0]) < 1e-3 and abs(moved[1]) < 1e-3
    assert 0.9 * commanded < moved[2] <= commanded + 1e-6  # each chunk starts at the measured TCP
    assert obs["state"][6] < 0.5  # the gripper closed
    assert human.intervene(env, obs, np.tile(obs["state"][:7], (16, 1))).reason == "handback"
    env.close()


@pytest.mark.parametrize("name", sorted(DEVICES))
def test_every_device_tells_the_operator_how_to_take_over_and_hand_back(name):
    lines = TeleopHuman(make_device(name)).legend()
    assert lines[0] == f"takeover device {name}:"
    text = " ".join(lines).lower()
    assert "take over" in text and "hand back" in text and "gripper" in text


def test_the_keyboard_legend_follows_its_key_map():
    from unisteer.human.devices.keyboard import KeyMap, keymap_legend

    remapped = KeyMap(moves={"t": (2, 1.0), "g": (2, -1.0)}, close_key="n", open_key="m", toggle_key="b")
    lines = keymap_legend(remapped)
    assert "t: +z, g: -z" in lines and "n: close the gripper, m: open it" in lines
    assert not any("+x" in line for line in lines)  # an axis without keys is left out
    assert lines[-1].startswith("b: toggle")


def test_the_legend_is_printed_once_when_the_device_opens(capsys):
    human = TeleopHuman(Recorded([]), horizon=4)
    human.begin_episode(None)
    human.begin_episode(None)
    out = capsys.readouterr().out
    assert out.count("takeover device recorded:") == 1 and "(this device has no legend)" in out
