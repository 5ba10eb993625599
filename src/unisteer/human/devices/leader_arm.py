"""The AgileX Piper leader arm (``piper_sdk``), read on its **own** CAN bus.

A leader Piper (``MasterSlaveConfig(0xFA, 0, 0, 0)``) emits joint control frames (0x155-0x157,
0.001 deg) and gripper control frames (0x159, stroke in 0.001 mm) for a follower to execute. On a
shared bus the follower would obey the leader directly; for policy control with human takeover
the leader is on its own interface (e.g. ``can1``) and the PC reads its frames with
``GetArmJointCtrl()`` / ``GetArmGripperCtrl()`` (docs/devices.md). Forward kinematics is the SDK's
own (``piper_sdk.kinematics.C_PiperForwardKinematics.CalFK``: the DH parameters the SDK ships,
with or without the 2 deg j2/j3 offset of firmware S-V1.6-3; flange (link 6) pose in mm and
roll/pitch/yaw degrees, ``R = Rz(yaw) Ry(pitch) Rx(roll)``); the tool point is ``tcp_offset`` m
along the flange's z axis.

Frames as piper_sdk parses them (:mod:`piper_sdk.protocol.protocol_v2`): 0x155 = joints 1, 2;
0x156 = joints 3, 4; 0x157 = joints 5, 6, each a big-endian signed int32 in 0.001 deg (bytes 0-3,
4-7); 0x159 = gripper stroke (int32, 0.001 mm), effort (uint16, 0.001 N m), status (uint8),
set-zero (uint8). The SDK keeps the latest of each with the frame's CAN timestamp.

Mapping (a clutch, so nothing jumps at a takeover): the follower's TCP target is its pose when the
takeover began plus the leader's motion since it began — translation ``scale * R_base (p - p0)``,
rotation ``R_base rotvec(R R0^T)`` (``R_base`` = the leader base's heading ``base_yaw`` in the
world) — tracked at most at ``TeleopConfig``'s speeds; the gripper openness is the leader's stroke
over ``gripper_full_open``.

Takeover flag (the leader has no deadman): the leader **moved** away from where it rested (more
than ``engage_distance`` / ``engage_angle``, or the gripper by ``engage_gripper``) = intervention;
held still (less than ``still_distance`` / ``still_angle`` between boundaries) for
``release_chunks`` boundaries = hand back, and where it rests then is the new reference. No fresh
control frame for ``frame_timeout`` seconds is a :class:`~unisteer.errors.UserError`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from unisteer.envs.geometry import quat_conj, quat_from_yaw, quat_mul, quat_to_mat, rotvec_from_quat
from unisteer.errors import UserError, one_line
from unisteer.human.devices.command import Command

MDEG = 1e-3  # SDK joint unit: 0.001 degree
UM = 1e-6  # SDK gripper stroke unit: 0.001 mm, in m


@dataclass(frozen=True)
class LeaderArmConfig:
    """The leader's bus, its frame in the world, and the takeover thresholds."""

    channel: str = "can1"
    """The leader's own CAN interface (the follower is on another one)."""
    interface: str = "socketcan"
    """python-can interface (``"virtual"`` in the tests); socketcan ports are checked (up, 1 Mbit/s)."""
    tcp_offset: float = 0.0
    """m from the flange to the tool point along the flange's z axis (the point whose motion is
    copied; 0 = the flange; measure the fingertips of your gripper from the flange face)."""
    dh_is_offset: int = 1
    """SDK FK parameters: 1 = firmware with the 2 deg j2/j3 offset (S-V1.6-3 on), 0 = older."""
    base_yaw: float = 0.0
    """rad: heading of the leader base's x axis in the environment's world frame."""
    scale: float = 1.0
    """Follower translation per leader translation (rotation is 1:1)."""
    engage_distance: float = 0.01
    """m the leader's flange must move from its rest pose to take over."""
    engage_angle: float = 0.1
    """rad the leader's flange must turn from its rest pose to take over."""
    engage_gripper: float = 0.1
    """Openness change of the leader's gripper that takes over."""
    still_distance: float = 0.003
    """m between two boundaries below which the leader counts as held still..."""
    still_angle: float = 0.03
    """...and rad (both, and the gripper within ``engage_gripper``)."""
    release_chunks: int = 3
    """Boundaries held still before handing back (3 x 16 steps = 1.6 s at 30 Hz)."""
    gripper_full_open: float = 0.07
    """m: the leader's gripper stroke that is openness 1 (the Piper's 0-70 mm)."""
    frame_timeout: float = 0.5
    """s without a fresh control frame before the leader counts as lost."""

    def __post_init__(self) -> None:
        for name in ("scale", "engage_distance", "engage_angle", "engage_gripper", "still_distance",
                     "still_angle", "gripper_full_open", "frame_timeout"):
            if not getattr(self, name) > 0:
                raise ValueError(f"LeaderArmConfig.{name} must be > 0, got {getattr(self, name)}")
        if not self.tcp_offset >= 0:
            raise ValueError(f"LeaderArmConfig.tcp_offset must be >= 0, got {self.tcp_offset}")
        if self.release_chunks < 1 or self.dh_is_offset not in (0, 1):
            raise ValueError("LeaderArmConfig: release_chunks must be >= 1 and dh_is_offset 0 or 1")


def quat_from_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """``Rz(yaw) Ry(pitch) Rx(roll)`` (radians) as a quaternion ``(4,)`` (w, x, y, z)."""
    qx = np.array([math.cos(roll / 2), math.sin(roll / 2), 0.0, 0.0])
    qy = np.array([math.cos(pitch / 2), 0.0, math.sin(pitch / 2), 0.0])
    return quat_mul(quat_from_yaw(yaw), quat_mul(qy, qx))


@dataclass(frozen=True)
class LeaderPose:
    """The leader's tool point in its base frame and its gripper: ``pos (3,) m``, ``quat (4,)``
    (w, x, y, z), ``openness`` in [0, 1] (None: no gripper frame since the device opened),
    ``stamp`` (s, the joint frames' CAN timestamp)."""

    pos: np.ndarray
    quat: np.ndarray
    openness: float | None
    stamp: float


class LeaderArm:
    """:class:`~unisteer.human.devices.command.InputDevice` for the Piper leader (module docstring)."""

    name: ClassVar[str] = "leader_arm"

    def __init__(self, config: LeaderArmConfig | None = None) -> None:
        self.config = config or LeaderArmConfig()
        self._iface: Any = None
        self._fk: Any = None
        self._base = quat_to_mat(quat_from_yaw(self.config.base_yaw))
        self.engaged = False
        self.rest: LeaderPose | None = None  # reference while idle; origin of the offset while engaged
        self.last: LeaderPose | None = None
        self.still = 0
        self._opened_at = float("inf")

    # ------------------------------------------------------------------ connection
    def legend(self) -> list[str]:
        """The operator's legend: move the leader to take over, hold it still to hand back."""
        c = self.config
        return [f"take over: move the leader arm (more than {1000 * c.engage_distance:g} mm or "
                f"{c.engage_angle:g} rad, or its gripper); the follower copies its motion from there",
                f"hand back: hold the leader still for {c.release_chunks} chunk boundaries"]

    def open(self) -> None:
        try:
            from piper_sdk import C_PiperInterface_V2
            from piper_sdk.kinematics import C_PiperForwardKinematics
        except ImportError:
            raise UserError("leader_arm: piper_sdk is missing (pip install 'unisteer[robot]')") from None
        c = self.config
        socketcan = c.interface == "socketcan"
        self._probe_bus()  # piper_sdk reports a bus that fails to open only in its log
        iface = C_PiperInterface_V2(
            c.channel, judge_flag=False, can_auto_init=False, dh_is_offset=c.dh_is_offset
        )
        try:
            iface.CreateCanBus(c.channel, bustype=c.interface, judge_flag=socketcan)
        except ConnectionError:
            raise UserError(
                f"leader_arm: cannot open CAN interface {c.channel!r} ({c.interface}); bring it up at "
                f"1 Mbit/s (piper_sdk's can_activate.sh {c.channel} 1000000)"
            ) from None
        # piper_sdk keeps one interface per channel name (a singleton): what it holds from an
        # earlier session is stale, so only a frame stamped after this point counts
        start = time.time()
        iface.ConnectPort(piper_init=False)  # a reader thread; nothing is sent to the leader
        self._iface, self._fk = iface, C_PiperForwardKinematics(c.dh_is_offset)
        deadline = start + c.frame_timeout
        while not self._fresh(start) and time.time() < deadline:
            time.sleep(0.005)
        if not self._fresh(start):
            self.close()
            raise UserError(
                f"leader_arm: no joint control frames on {c.channel} within {c.frame_timeout} s; is the "
                "leader powered and set as leader (MasterSlaveConfig(0xFA, 0, 0, 0)) on its own bus?"
            )
        self.engaged, self.rest, self.last, self.still = False, None, None, 0
        self._opened_at = start

    def _probe_bus(self) -> None:
        """Open and close the leader's bus once with python-can; a UserError if it cannot open."""
        import can

        c = self.config
        try:
            can.Bus(channel=c.channel, interface=c.interface, bitrate=1_000_000).shutdown()
        except (can.CanError, OSError, ValueError, ImportError) as err:
            raise UserError(
                f"leader_arm: cannot open CAN interface {c.channel!r} ({c.interface}: {one_line(err)}); "
                f"bring it up at 1 Mbit/s (piper_sdk's can_activate.sh {c.channel} 1000000)"
            ) from None

    def _fresh(self, since: float) -> bool:
        """Whether a joint control frame arrived after ``since`` (time.time() s)."""
        return self._iface.GetArmJointCtrl().time_stamp >= since

    def close(self) -> None:
        if self._iface is not None:
            self._iface.DisconnectPort()
            self._iface = None

    # ------------------------------------------------------------------ reading
    def pose(self) -> LeaderPose:
        """The leader's latest control frames through the SDK's FK (raises if they are stale)."""
        if self._iface is None:
            raise RuntimeError("LeaderArm.read before open")
        jc = self._iface.GetArmJointCtrl()
        gc = self._iface.GetArmGripperCtrl()
        age = time.time() - jc.time_stamp
        if age > self.config.frame_timeout:
            raise UserError(
                f"leader_arm: no control frame on {self.config.channel} for {age:.2f} s (leader lost)"
            )
        j = jc.joint_ctrl
        raw = (j.joint_1, j.joint_2, j.joint_3, j.joint_4, j.joint_5, j.joint_6)
        joints = [math.radians(v * MDEG) for v in raw]
        pos, quat = self.tool_pose(joints)
        openness = None
        if gc.time_stamp >= self._opened_at:
            stroke = gc.gripper_ctrl.grippers_angle * UM  # m
            openness = float(np.clip(stroke / self.config.gripper_full_open, 0.0, 1.0))
        return LeaderPose(pos, quat, openness, float(jc.time_stamp))

    def tool_pose(self, joints: list[float]) -> tuple[np.ndarray, np.ndarray]:
        """Joint angles ``(6,)`` rad -> the tool point ``(3,)`` m and orientation quaternion
        ``(4,)`` (w, x, y, z) in the leader's base frame (the SDK's FK of the flange, then
        ``tcp_offset`` along its z axis)."""
        if self._fk is None:
            from piper_sdk.kinematics import C_PiperForwardKinematics

            self._fk = C_PiperForwardKinematics(self.config.dh_is_offset)
        x, y, z, roll, pitch, yaw = self._fk.CalFK(list(joints))[-1]  # flange: mm, degrees
        quat = quat_from_rpy(math.radians(roll), math.radians(pitch), math.radians(yaw))
        pos = np.array([x, y, z]) * 1e-3 + quat_to_mat(quat)[:, 2] * self.config.tcp_offset
        return pos, quat

    @staticmethod
    def _moved(a: LeaderPose, b: LeaderPose) -> tuple[float, float, float]:
        dist = float(np.linalg.norm(a.pos - b.pos))
        angle = float(np.linalg.norm(rotvec_from_quat(quat_mul(a.quat, quat_conj(b.quat)))))
        grip = 0.0 if a.openness is None or b.openness is None else abs(a.openness - b.openness)
        return dist, angle, grip

    def read(self) -> Command:
        c = self.config
        now = self.pose()
        if self.rest is None:
            self.rest = now
        if not self.engaged:
            dist, angle, grip = self._moved(now, self.rest)
            if dist > c.engage_distance or angle > c.engage_angle or grip > c.engage_gripper:
                self.engaged, self.still = True, 0  # the offset counts from the rest pose
        else:
            dist, angle, grip = self._moved(now, self.last)
            still = dist < c.still_distance and angle < c.still_angle and grip < c.engage_gripper
            self.still = self.still + 1 if still else 0
            if self.still >= c.release_chunks:
                self.engaged, self.rest = False, now
        self.last = now
        if not self.engaged:
            return Command(engaged=False)
        turn = rotvec_from_quat(quat_mul(now.quat, quat_conj(self.rest.quat)))  # base frame
        offset = np.concatenate([c.scale * self._base @ (now.pos - self.rest.pos), self._base @ turn])
        return Command(engaged=True, offset=offset, gripper=now.openness)
