"""Episodes on a real scene (``SceneEnv``): the operator resets it and labels success. The Piper
runs through piper_sdk and python-can against the simulated Piper on a virtual bus; the console
operator reads a real pipe through ``select``."""

from __future__ import annotations

import io
import os
import threading

import numpy as np
import pytest

pytest.importorskip("piper_sdk")
pytest.importorskip("can")

from unisteer.envs import execute_chunk, make  # noqa: E402
from unisteer.robots import (  # noqa: E402
    ConsoleOperator,
    EmergencyStopError,
    SafeRobot,
    SafetyConfig,
    SceneEnv,
    ScriptedOperator,
    SimRobot,
)
from unisteer.robots.piper import PiperConfig, PiperRobot  # noqa: E402
from unisteer.robots.virtual_piper import VirtualPiper  # noqa: E402

pytestmark = pytest.mark.filterwarnings("ignore:The 'bustype' argument is deprecated:DeprecationWarning")


def _chunk(pose: np.ndarray, n: int = 16) -> np.ndarray:
    """``(n, 7)`` targets rising 1 mm per step from ``pose``."""
    chunk = np.tile(pose, (n, 1))
    chunk[:, 2] += 0.001 * np.arange(1, n + 1)
    return chunk


def test_operator_success_ends_the_episode_and_the_time_limit_truncates_it_on_the_piper():
    with VirtualPiper("piper-scene") as arm:
        robot = PiperRobot(PiperConfig(can_name="piper-scene", interface="virtual"))
        safe = SafeRobot(robot, SafetyConfig())
        safe.connect()
        operator = ScriptedOperator([5, None])
        env = SceneEnv(safe, operator, max_steps=20)
        try:
            obs, info = env.reset(options={"layout": "ID 3"})
            assert operator.resets == [(0, "ID 3")] and info == {"episode": 0, "layout": "ID 3"}
            assert obs["state"].shape == (7,)
            res = execute_chunk(env, _chunk(env.proprio()))
            assert res.terminated and not res.truncated and res.steps == 5 and res.reward == 1.0
            assert res.info == {"success": True, "labelled_by": "operator", "steps": 5}
            with pytest.raises(RuntimeError, match="reset"):
                env.step_physics(env.proprio())

            env.reset()
            first = execute_chunk(env, _chunk(env.proprio()))
            second = execute_chunk(env, _chunk(env.proprio()))
            assert not first.terminated and not first.truncated and first.steps == 16
            assert second.truncated and not second.terminated and second.steps == 4 and second.reward == 0.0
            counts = env.counters()
            assert counts["scene/episodes"] == 2 and counts["scene/successes"] == 1
            assert counts["scene/timeouts"] == 1 and counts["safety/steps"] == 25
            with arm.lock:  # every executed target reached the arm as an end-pose command
                assert sum(1 for i, _ in arm.frames if i == 0x152) >= 25
        finally:
            env.close()


def _pipe_operator() -> tuple[ConsoleOperator, int, io.StringIO]:
    read_fd, write_fd = os.pipe()
    out = io.StringIO()
    return ConsoleOperator(os.fdopen(read_fd, "r"), out), write_fd, out


def _type_later(fd: int, data: bytes, delay: float = 0.2) -> None:
    """The operator types ``data`` ``delay`` s from now (after the prompt)."""
    threading.Timer(delay, os.write, (fd, data)).start()


def test_console_operator_reads_enter_success_and_stop_from_a_pipe():
    op, w, out = _pipe_operator()
    try:
        os.write(w, b"s\n\n")  # typed before the prompt: neither the "s" nor the Enter count
        _type_later(w, b"\n")
        op.wait_reset(0, "OOD 1")  # returns on the Enter typed after the prompt
        assert "episode 0: reset the scene (objects at layout OOD 1)" in out.getvalue()
        _type_later(w, b"\n")
        op.wait_reset(1, {"x": -0.0406, "y": 0.015, "tilt": 1})  # the task's placement, as the loop gives it
        assert "episode 1: reset the scene (objects at x=-0.041, y=0.015, tilt=1)" in out.getvalue()
        assert op.poll_success() is False  # nothing typed since
        os.write(w, b"x\ns\n")
        assert op.poll_success() is True
        assert op.poll_success() is False  # each success is reported once
        os.write(w, b"q\n")
        op.poll_success()
        assert op.stop_requested
        op.stop_requested = False
        os.write(w, b"q\n")  # a stop typed between episodes is not dropped with the other lines
        _type_later(w, b"\n")
        op.wait_reset(2, None)
        assert op.stop_requested
        os.close(w)
        with pytest.raises(EOFError):
            op.wait_reset(3, None)
    finally:
        op.stdin.close()


def test_the_operators_stop_request_emergency_stops_the_arm():
    env_sim = make("pick_spoon")
    env_sim.reset(seed=0)
    safe = SafeRobot(SimRobot(env_sim), SafetyConfig())
    safe.connect()
    op, w, _ = _pipe_operator()
    env = SceneEnv(safe, op, max_steps=100)
    try:
        _type_later(w, b"\n")
        env.reset()
        os.write(w, b"q\n")
        env.step_physics(env.proprio())
        assert env.counters()["scene/operator_stops"] == 1 and safe.estopped
        with pytest.raises(EmergencyStopError):
            env.step_physics(env.proprio())
        safe.release()  # the operator checked the arm: one request was one stop
        env.step_physics(env.proprio())
        assert env.counters()["scene/operator_stops"] == 1 and not safe.estopped
    finally:
        os.close(w)
        env.close()


def test_scene_env_rejects_a_zero_time_limit():
    with pytest.raises(ValueError, match="max_steps"):
        SceneEnv(None, ScriptedOperator([]), max_steps=0)
