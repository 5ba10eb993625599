"""The intervention interface: who acts on each chunk.

At every chunk boundary the adaptation loop shows the active :class:`InterventionSource` the
state and the chunk the policy proposes; the source either lets it run (returns ``None``) or takes
over and returns a corrective chunk ``a_h: (H, 7)`` in environment units. A source keeps control
for as many chunks as it likes and hands back by returning ``None`` again. Teleoperation devices
implement the same protocol (``intervene`` then blocks on the operator's input).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np


@dataclass(frozen=True)
class Decision:
    """What the source did on one chunk: ``chunk`` is ``None`` when the policy acts."""

    chunk: np.ndarray | None
    reason: str = ""  # why the source took over / kept control ("deviation", "stall", "pure", ...)


class InterventionSource(Protocol):
    """A human (simulated or real) who may take over at chunk boundaries.

    ``replayable``: True if, restored from ``state_dict``, the source makes the same decisions again
    (the simulated human), so a run resumed after a kill replays the interrupted round and checks
    the corrections match; False for a person, whose corrections after the checkpoint are kept.
    A source without the attribute counts as replayable.
    """

    replayable: bool

    def begin_round(self, round_index: int) -> None:
        """A new adaptation round starts (per-round budgets reset here)."""

    def begin_episode(self, env: Any, *, pure: bool = False) -> None:
        """A new episode starts; ``pure=True`` asks for a pure human trajectory (takeover from the
        first chunk to the end)."""

    def intervene(self, env: Any, obs: dict[str, np.ndarray], proposed: np.ndarray) -> Decision:
        """Called before every chunk with the policy's proposed chunk ``(H, 7)``."""

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume deterministically."""

    def load_state_dict(self, state: dict[str, Any]) -> None: ...
