"""The robot protocol: what a driver (simulated or real) offers the adaptation loop.

A target is the tasks' action, in the same units and layout (``GripperTaskEnv``'s action)::

    target: float (7,) = TCP position (3, m, task frame) + TCP rotation vector (3, rad, task frame)
                         + gripper openness (1, 0 closed .. 1 open)

A chunk ``(n, 7)`` of targets is executed step by step, one target per control period (30 Hz):
:class:`RobotBase` implements ``send_chunk`` once, over the driver's one-step primitive ``step``,
with a :class:`Pacer` for the wall-clock rate (real drivers) or none (the simulator's time only
advances with its steps). Observations are the tasks' observation dict (``{"state": (D,)}`` in state
mode, ``{"state": (7,) proprio, "side": (S, S, 3) uint8, "wrist": (S, S, 3) uint8}`` in image mode).

This package imports nothing from the rest of ``unisteer`` (it sits on the bottom floor beside
``envs``): the simulator driver receives a ready environment, duck-typed.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

TARGET_DIM = 7
"""Length of one target: position (3, m) + rotation vector (3, rad) + gripper openness (1)."""
CONTROL_HZ = 30.0
"""The tasks' control rate (Hz); one target per period."""


class RobotError(RuntimeError):
    """A driver failed (lost connection, a frame not sent, a refused command)."""


class EmergencyStopError(RobotError):
    """The robot is emergency-stopped: nothing is sent until :meth:`SafeRobot.release` is called."""


@dataclass
class ChunkReport:
    """What :meth:`Robot.send_chunk` executed.

    Attributes:
        steps: targets executed (``< len(targets)`` when stopped early).
        sent: ``(steps, 7)`` float64, the targets actually commanded (after the safety layer).
        stopped: why execution ended before the chunk's end: ``""`` (it did not), ``"requested"``
            (``should_stop`` said so: the episode ended, a human took over), ``"estop"``.
        late_steps: control periods that started late by more than one period (real drivers).
        info: the last step's driver info (the simulator: reward, terminated, truncated, info).
    """

    steps: int
    sent: np.ndarray
    stopped: str = ""
    late_steps: int = 0
    info: dict[str, Any] = field(default_factory=dict)


@runtime_checkable
class Robot(Protocol):
    """An arm with a gripper commanded by end-effector targets (see the module docstring)."""

    control_hz: float

    def connect(self) -> None:
        """Open the connection and make the arm ready to move (enabled, in end-pose mode)."""

    def observe(self) -> dict[str, np.ndarray]:
        """The current observation, in the tasks' observation layout."""

    def pose(self) -> np.ndarray:
        """The measured pose ``(7,)`` float64 in target units (position, rotation vector, openness)."""

    def step(self, target: np.ndarray) -> dict[str, Any]:
        """Command one target ``(7,)`` and return when its control period is over."""

    def send_chunk(
        self, targets: np.ndarray, *, should_stop: Callable[[dict[str, Any]], bool] | None = None
    ) -> ChunkReport:
        """Execute ``targets: (n, 7)`` step by step at ``control_hz``; ``should_stop(info)`` is asked
        after every step (``True`` ends the chunk there)."""

    def hold(self) -> None:
        """Command the measured pose: the arm stops where it is (the watchdog's action)."""

    def emergency_stop(self) -> None:
        """Stop the arm now, by the driver's strongest means (may be called from any thread)."""

    def disconnect(self) -> None:
        """Leave the arm safe (holding or disabled, per driver) and close the connection."""

    def now(self) -> float:
        """The robot's clock (s): wall time for a real arm, simulated time for the simulator."""


def check_targets(targets: np.ndarray) -> np.ndarray:
    """``targets`` as float64 ``(n, 7)``; ``ValueError`` on another shape, an empty chunk or NaN/inf."""
    a = np.array(targets, dtype=np.float64)  # a copy: the caller's array is never changed
    if a.ndim == 1:
        a = a[None]
    if a.ndim != 2 or a.shape[1] != TARGET_DIM or a.shape[0] == 0:
        raise ValueError(f"targets must have shape (n >= 1, {TARGET_DIM}), got {np.shape(targets)}")
    if not np.all(np.isfinite(a)):
        raise ValueError("targets contain NaN or inf")
    return a


class Pacer:
    """Keeps a loop at ``hz``: :meth:`wait` returns at the next period boundary.

    A call that comes more than one period late starts a new schedule from now (no burst of
    catch-up steps) and is counted in ``late``. ``clock`` and ``sleep`` are injectable for tests.
    """

    def __init__(self, hz: float, *, clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        if not hz > 0:
            raise ValueError(f"hz must be > 0, got {hz}")
        self.period = 1.0 / hz
        self.clock, self.sleep = clock, sleep
        self.next: float | None = None
        self.late = 0

    def wait(self) -> bool:
        """Sleep until the end of the current period; returns whether this period started late."""
        now = self.clock()
        if self.next is None:
            self.next = now + self.period
        late = now > self.next + self.period
        if late:
            self.late += 1
            self.next = now + self.period
        if self.next > now:
            self.sleep(self.next - now)
        self.next += self.period
        return late

    def restart(self) -> None:
        """Forget the schedule (after a pause: the next :meth:`wait` starts a new one)."""
        self.next = None


class RobotBase:
    """``send_chunk`` over ``step`` for every driver; a driver implements the rest of :class:`Robot`."""

    control_hz: float = CONTROL_HZ

    def step(self, target: np.ndarray) -> dict[str, Any]:
        raise NotImplementedError

    def send_chunk(
        self, targets: np.ndarray, *, should_stop: Callable[[dict[str, Any]], bool] | None = None
    ) -> ChunkReport:
        chunk = check_targets(targets)
        info: dict[str, Any] = {}
        steps, late0 = 0, getattr(getattr(self, "pacer", None), "late", 0)
        stopped = ""
        for target in chunk:
            info = self.step(target)
            steps += 1
            if should_stop is not None and should_stop(info):
                stopped = "requested"
                break
        late = getattr(getattr(self, "pacer", None), "late", 0) - late0
        return ChunkReport(steps, chunk[:steps], stopped, late, info)

    def now(self) -> float:
        return time.monotonic()
