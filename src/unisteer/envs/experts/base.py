"""Scripted privileged-state experts (demonstrators and the simulated human).

Every task is a grasp-then-carry problem, so one :class:`PickPlaceExpert` holds the logic and a
task only supplies where to grasp (``grasp_pose``), what to do while holding (``carry``) and when
the job is done (``placed``). The decision is recomputed from the simulator state at every step
(no script position to lose), so the expert can take over from any mid-episode state — e.g.
from a failing learned policy. Human-like imperfection: Gaussian action noise, a reaction delay
(the expert acts on what it saw ``reaction_delay`` steps ago) and a speed factor.

Actions are the environment's (7,) layout: TCP target position (m), rotation vector (rad, only
yaw is used: ``(0, 0, yaw)``), openness. Targets are rate-limited waypoints ahead of the
environment's current mocap target, so the motion is smooth at any speed setting.
"""

from __future__ import annotations

import copy
from collections import deque
from dataclasses import dataclass
from typing import Any, NamedTuple

import gymnasium
import numpy as np

from unisteer.envs.base import GripperTaskEnv
from unisteer.envs.geometry import nearest_symmetric_yaw, wrap_angle, yaw_of_quat

OPEN = 1.0
CLOSED = 0.0


@dataclass(frozen=True)
class ExpertConfig:
    """Expert knobs.

    Attributes:
        action_noise: std of Gaussian noise on the position target (m); yaw gets ``5 x`` that (rad).
        reaction_delay: control steps between observing the state and emitting the action.
        speed: multiplier on every motion speed below (1 = nominal).
        seed: seed of the noise generator.
        fast_speed: free-space speed (m/s).
        slow_speed: speed for the last centimetres before grasping or placing (m/s).
        yaw_speed: rotation speed (rad/s).
        approach_height: pre-grasp height above the grasp point (m).
        xy_tol: horizontal alignment needed before descending (m).
        yaw_tol: yaw alignment needed before descending (rad).
        z_tol: height tolerance for "at grasp height" (m).
        min_gap: a finger gap below this with nothing held means the grasp missed (m).
        retreat_steps: after a missed grasp, rise for this many steps before retrying.
    """

    action_noise: float = 0.0
    reaction_delay: int = 0
    speed: float = 1.0
    seed: int | None = None
    fast_speed: float = 0.3
    slow_speed: float = 0.08
    yaw_speed: float = 2.0
    approach_height: float = 0.05
    xy_tol: float = 0.004
    yaw_tol: float = 0.06
    z_tol: float = 0.004
    min_gap: float = 0.002
    retreat_steps: int = 8

    def __post_init__(self) -> None:
        if self.action_noise < 0:
            raise ValueError("action_noise must be >= 0")
        if self.reaction_delay < 0 or int(self.reaction_delay) != self.reaction_delay:
            raise ValueError("reaction_delay must be a non-negative integer")
        if not self.speed > 0:
            raise ValueError("speed must be > 0")
        for name in (
            "fast_speed",
            "slow_speed",
            "yaw_speed",
            "approach_height",
            "xy_tol",
            "yaw_tol",
            "z_tol",
        ):
            if not getattr(self, name) > 0:
                raise ValueError(f"ExpertConfig.{name} must be > 0")


class Goal(NamedTuple):
    """Where the expert wants the TCP: position (3,) m, yaw (rad), openness, speed (m/s)."""

    pos: np.ndarray
    yaw: float
    openness: float
    speed: float


class PickPlaceExpert:
    """Grasp ``held_body`` at ``grasp_pose``, then follow ``carry`` until ``placed``.

    Subclasses set ``task`` and ``held_body`` and implement ``grasp_pose`` and ``carry``.
    """

    task: str = ""
    held_body: str = ""
    grasp_yaw_period: float = float(np.pi)  # parallel jaws are symmetric under a half turn

    def __init__(self, config: ExpertConfig | None = None) -> None:
        self.config = config or ExpertConfig()
        self.reset()

    # ---------------------------------------------------------------- task hooks
    def grasp_pose(self, env: GripperTaskEnv) -> tuple[np.ndarray, float]:
        """TCP position (3,) m and gripper yaw (rad) that grasp ``held_body``."""
        raise NotImplementedError

    def top_grasp(self, env: GripperTaskEnv, clearance: float) -> tuple[np.ndarray, float]:
        """A grasp from above at ``held_body``'s origin: the TCP position (3,) m, no lower than
        ``clearance`` m above the table top, and the body's heading (rad, :func:`yaw_of_quat`)."""
        bid = env.model.body(self.held_body).id
        pos = env.data.xpos[bid].copy()
        pos[2] = max(pos[2], env.table_top + clearance)
        return pos, yaw_of_quat(env.data.xquat[bid])

    def carry(self, env: GripperTaskEnv) -> Goal:
        """The goal while ``held_body`` is grasped."""
        raise NotImplementedError

    def placed(self, env: GripperTaskEnv) -> bool:
        """Whether the object is where it should be (the expert then lets go and backs off)."""
        return env._success_now()

    # ---------------------------------------------------------------- public API
    def reset(self, env: gymnasium.Env | None = None) -> None:
        """Forget the previous episode (called automatically when a new episode is detected)."""
        self._rng = np.random.default_rng(self.config.seed)
        self._buffer: deque[Goal] = deque()
        self._retreat = 0
        self._last_step = -1

    def act(self, env: gymnasium.Env) -> np.ndarray:
        """The next action ``(7,)`` float64 for the environment's current state."""
        u: GripperTaskEnv = env.unwrapped  # type: ignore[assignment]
        if u.step_count <= self._last_step and u.step_count == 0:
            self._buffer.clear()
            self._retreat = 0
        self._last_step = u.step_count
        # the delay applies to the decision (what the expert saw); the waypoint is taken from the
        # current target, so a late reaction still moves smoothly
        self._buffer.append(self.decide(u))
        if len(self._buffer) == 1:
            for _ in range(self.config.reaction_delay):
                self._buffer.append(self._buffer[0])
        action = self._waypoint(u, self._buffer.popleft())
        if self.config.action_noise > 0:
            noise = self._rng.normal(0.0, self.config.action_noise, 4)
            action[:3] += noise[:3]
            action[5] += 5.0 * noise[3]
        return action

    def plan_chunk(self, env: gymnasium.Env, horizon: int = 16) -> np.ndarray:
        """What the expert would do over the next ``horizon`` steps: ``(horizon, 7)`` float64.

        Simulates forward on the environment and restores it (and this expert) afterwards, so
        neither the environment nor the expert's noise/delay state is changed. If the episode
        would end earlier, the last action is repeated.
        """
        if horizon < 1:
            raise ValueError("horizon must be >= 1")
        u: GripperTaskEnv = env.unwrapped  # type: ignore[assignment]
        snap = u.snapshot()
        saved = self._save()
        actions: list[np.ndarray] = []
        try:
            for _ in range(horizon):
                a = self.act(u)
                actions.append(a)
                _, terminated, truncated, _ = u.step_physics(a)
                if terminated or truncated:
                    break
        finally:
            u.restore(snap)
            self._load(saved)
        while len(actions) < horizon:
            actions.append(actions[-1].copy())
        return np.stack(actions)

    # ---------------------------------------------------------------- what the expert sees
    def goal(self, env: gymnasium.Env) -> Goal:
        """The goal the expert would pursue from the current state (its state is left unchanged)."""
        saved = self._save()
        try:
            return self.decide(env.unwrapped)  # type: ignore[arg-type]
        finally:
            self._load(saved)

    def holding(self, env: gymnasium.Env) -> bool:
        """Whether the object the task is about (``held_body``) is grasped."""
        return bool(env.unwrapped.grasping(self.held_body))  # type: ignore[attr-defined]

    def closed_on_nothing(self, env: gymnasium.Env) -> bool:
        """The fingers are shut (gap below ``min_gap``) with nothing between them: a missed grasp."""
        u: GripperTaskEnv = env.unwrapped  # type: ignore[assignment]
        return u.finger_gap < self.config.min_gap and not self.holding(u)

    # ---------------------------------------------------------------- decision logic
    def decide(self, env: GripperTaskEnv) -> Goal:
        """Pick the goal for the current state (no stored script position)."""
        cfg = self.config
        ee = env.ee_pos
        if self.placed(env):
            return Goal(np.array([ee[0], ee[1], ee[2] + 0.05]), self._current_yaw(env), OPEN, cfg.slow_speed)
        if env.grasping(self.held_body):
            self._retreat = 0
            return self.carry(env)
        grasp, yaw = self.grasp_pose(env)
        yaw = nearest_symmetric_yaw(yaw, self._current_yaw(env), self.grasp_yaw_period)
        pre_z = grasp[2] + cfg.approach_height
        if self._retreat > 0:
            self._retreat -= 1
            return Goal(np.array([ee[0], ee[1], pre_z]), yaw, OPEN, cfg.fast_speed)
        xy_err = float(np.linalg.norm(ee[:2] - grasp[:2]))
        yaw_err = abs(wrap_angle(yaw - yaw_of_quat(env.ee_quat)))
        high = ee[2] > pre_z - 0.01
        if xy_err > (cfg.xy_tol if high else 3 * cfg.xy_tol) or yaw_err > (
            cfg.yaw_tol if high else 3 * cfg.yaw_tol
        ):
            if not high and xy_err > 0.015:  # rise before travelling sideways
                return Goal(np.array([ee[0], ee[1], pre_z]), yaw, OPEN, cfg.fast_speed)
            return Goal(np.array([grasp[0], grasp[1], pre_z]), yaw, OPEN, cfg.fast_speed)
        if ee[2] > grasp[2] + cfg.z_tol:
            speed = cfg.slow_speed if ee[2] < grasp[2] + 0.03 else cfg.fast_speed
            return Goal(grasp, yaw, OPEN, speed)
        if env.finger_gap < cfg.min_gap:  # closed on nothing: back off and retry
            self._retreat = cfg.retreat_steps
            return Goal(np.array([ee[0], ee[1], pre_z]), yaw, OPEN, cfg.fast_speed)
        return Goal(grasp, yaw, CLOSED, cfg.slow_speed)

    def transport(
        self,
        env: GripperTaskEnv,
        obj_pos: np.ndarray,
        target: np.ndarray,
        *,
        clearance: float,
        release_dz: float,
        yaw: float | None = None,
        yaw_err: float = 0.0,
        xy_tol: float | None = None,
        yaw_tol: float | None = None,
    ) -> Goal:
        """Carry a grasped object whose reference point is at ``obj_pos`` (3,) to ``target`` (3,).

        Rises to ``target z + clearance``, travels there, aligns (xy within ``xy_tol`` and
        ``yaw_err`` within ``yaw_tol``), descends, and opens once the object is within
        ``release_dz`` of the target height. ``yaw`` is the gripper yaw to hold (default: current);
        ``xy_tol`` / ``yaw_tol`` override the config's alignment tolerances.
        """
        cfg = self.config
        xy_tol = cfg.xy_tol if xy_tol is None else xy_tol
        yaw_tol = cfg.yaw_tol if yaw_tol is None else yaw_tol
        ee = env.ee_pos
        offset = obj_pos - ee
        yaw = self._current_yaw(env) if yaw is None else yaw
        travel_z = target[2] + clearance
        err_xy = float(np.linalg.norm(obj_pos[:2] - target[:2]))
        low = obj_pos[2] < travel_z - 0.01
        tol = 3 * xy_tol if low else xy_tol
        if err_xy > tol or abs(yaw_err) > (3 * yaw_tol if low else yaw_tol):
            if low and err_xy > 3 * xy_tol:
                goal = np.array([obj_pos[0], obj_pos[1], travel_z])  # rise before travelling
            else:
                goal = np.array([target[0], target[1], travel_z])
            return Goal(goal - offset, yaw, CLOSED, cfg.fast_speed)
        if obj_pos[2] > target[2] + release_dz:
            speed = cfg.slow_speed if obj_pos[2] < target[2] + 0.03 else cfg.fast_speed
            return Goal(np.asarray(target, dtype=np.float64) - offset, yaw, CLOSED, speed)
        return Goal(ee, yaw, OPEN, cfg.slow_speed)

    def _current_yaw(self, env: GripperTaskEnv) -> float:
        return yaw_of_quat(env.target_quat)

    def _waypoint(self, env: GripperTaskEnv, goal: Goal) -> np.ndarray:
        """Turn a goal into a rate-limited absolute target ``(7,)``."""
        period = 1.0 / env.config.control_hz
        base = env.target_pos
        delta = np.asarray(goal.pos, dtype=np.float64) - base
        step = goal.speed * self.config.speed * period
        dist = float(np.linalg.norm(delta))
        if dist > step:
            delta *= step / dist
        yaw0 = self._current_yaw(env)
        dyaw = wrap_angle(goal.yaw - yaw0)
        max_dyaw = self.config.yaw_speed * self.config.speed * period
        yaw = yaw0 + float(np.clip(dyaw, -max_dyaw, max_dyaw))
        return np.array([*(base + delta), 0.0, 0.0, wrap_angle(yaw), goal.openness], dtype=np.float64)

    def _save(self) -> dict[str, Any]:
        return copy.deepcopy(
            {"rng": self._rng, "buffer": self._buffer, "retreat": self._retreat, "last": self._last_step}
        )

    def _load(self, saved: dict[str, Any]) -> None:
        self._rng = saved["rng"]
        self._buffer = saved["buffer"]
        self._retreat = saved["retreat"]
        self._last_step = saved["last"]
