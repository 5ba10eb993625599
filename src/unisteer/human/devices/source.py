"""A takeover device as an :class:`~unisteer.human.base.InterventionSource`.

At every chunk boundary :class:`TeleopHuman` reads its device once (non-blocking: the latest input)
and decides:

* deadman released / toggle off (``Command.engaged`` False) -> ``Decision(None)``: the policy acts
  (reason ``"handback"`` on the first such chunk after a takeover, ``""`` otherwise);
* engaged -> ``Decision(chunk)``, the chunk ``(H, 7)`` built by :mod:`~unisteer.human.devices.command`
  from the current TCP pose (``obs["state"][:7]``); reason ``"takeover"`` on the first chunk,
  ``"continue"`` after;
* a pure episode (``begin_episode(pure=True)``) is the human's from the first chunk to the end:
  every chunk is theirs (reason ``"pure"``), a released deadman holds the pose.

The gripper target starts, at a takeover, from the policy's proposed chunk (``proposed[0, 6]``: the
human does not drop what the policy holds) or, in a pure episode, from the measured openness, and
follows the device's gripper commands after that. The device is opened at the first episode, so
building the source (``make_source``) neither blocks nor needs the hardware; when it opens, its key
legend (:meth:`TeleopHuman.legend`) is printed for the operator (``tqdm.write``: a progress bar
does not overwrite it).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import asdict
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from unisteer.human.base import Decision
from unisteer.human.devices.command import (
    Command,
    InputDevice,
    TeleopConfig,
    apply_offset,
    is_engaged,
    track_chunk,
    velocity_chunk,
)


class TeleopHuman:
    """A person on a takeover device (rules in the module docstring).

    Args:
        device: the opened-on-demand input device (``unisteer.human.devices.DEVICES``).
        config: speeds and the operator's frame, shared by every device.
        horizon: length ``H`` of the chunks it returns.
    """

    replayable = False  # a person does not repeat a round: their corrections are kept on resume

    def __init__(self, device: InputDevice, config: TeleopConfig | None = None, *, horizon: int = 16) -> None:
        if horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        self.device = device
        self.config = config or TeleopConfig()
        self.horizon = horizon
        self.round_counts: Counter[str] = Counter()  # decisions of this round by reason
        self.counters: Counter[str] = Counter()  # over the run: chunks, clamped, limited, takeovers
        self.opened = False
        self.pure = False
        self._reset_episode()

    # ------------------------------------------------------------------ protocol
    def begin_round(self, round_index: int) -> None:  # noqa: ARG002
        self.round_counts = Counter()

    def legend(self) -> list[str]:
        """How the operator drives the device: its ``legend()`` lines (every built-in device has
        one), under a line naming it."""
        name = getattr(self.device, "name", type(self.device).__name__)
        own = self.device.legend() if hasattr(self.device, "legend") else ["(this device has no legend)"]
        return [f"takeover device {name}:", *(f"  {line}" for line in own)]

    def begin_episode(self, env: Any, *, pure: bool = False) -> None:  # noqa: ARG002
        if not self.opened:
            self.device.open()
            self.opened = True
            for line in self.legend():
                tqdm.write(line)
        self.pure = pure
        self._reset_episode()

    def intervene(self, env: Any, obs: dict[str, np.ndarray], proposed: np.ndarray) -> Decision:  # noqa: ARG002
        """``obs["state"][:7]``: the TCP pose and openness; ``proposed: (H, 7)`` the policy's chunk
        -> the human's decision (counted by reason in ``round_counts``)."""
        if not self.opened:
            raise RuntimeError("TeleopHuman.intervene before begin_episode (the device is not open)")
        pose = np.asarray(obs["state"][:7], dtype=np.float64)
        decision = self._decide(pose, self.device.read(), np.asarray(proposed))
        self.round_counts[decision.reason or "policy"] += 1
        return decision

    def close(self) -> None:
        """Release the device (the next episode opens it again)."""
        if self.opened:
            self.device.close()
            self.opened = False

    # ------------------------------------------------------------------ deciding
    def _reset_episode(self) -> None:
        self.in_control = False
        self.device_engaged = False
        self.anchor = np.zeros(6)  # TCP pose when the device engaged (offset devices add to it)
        self.gripper = 1.0

    def _decide(self, pose: np.ndarray, cmd: Command, proposed: np.ndarray) -> Decision:
        engaged = is_engaged(cmd, self.config)
        if engaged and not self.device_engaged:
            self.anchor = pose[:6].copy()
        self.device_engaged = engaged
        if not (engaged or self.pure):
            was = self.in_control
            self.in_control = False
            return Decision(None, "handback" if was else "")
        if self.in_control:
            reason = "pure" if self.pure else "continue"
        else:
            self.in_control = True
            self.counters["takeovers"] += int(not self.pure)
            from_policy = not self.pure and proposed.ndim == 2 and proposed.shape[1] == 7
            self.gripper = float(proposed[0, 6]) if from_policy else float(pose[6])
            reason = "pure" if self.pure else "takeover"
        if cmd.gripper is not None:
            self.gripper = float(np.clip(cmd.gripper, 0.0, 1.0))
        if engaged and cmd.offset is not None:
            target = apply_offset(self.anchor, cmd.offset)
            chunk, limited = track_chunk(pose, target, self.gripper, self.horizon, self.config)
            self.counters["limited"] += int(limited)
        else:
            velocity = cmd.velocity if engaged else np.zeros(6)
            chunk, clamped = velocity_chunk(pose, velocity, self.gripper, self.horizon, self.config)
            self.counters["clamped"] += int(clamped)
        self.counters["chunks"] += 1
        return Decision(chunk, reason)

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        return {"device": self.device.name, "config": asdict(self.config), "counters": dict(self.counters)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state.get("device") != self.device.name:
            raise ValueError(
                f"the checkpoint's human is {state.get('device', 'the simulated human')!r}, "
                f"this run's is the {self.device.name!r} device"
            )
        self.counters = Counter({k: int(v) for k, v in state["counters"].items()})
