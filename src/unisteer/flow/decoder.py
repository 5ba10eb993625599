"""The frozen generator ``a = G(s, z)``: K explicit Euler steps of a velocity field.

Shapes: noise / actions ``x`` are ``(B, H, A)`` (batch, chunk horizon, action dim); flow time ``t``
is ``(B,)``; ``cond`` is whatever the policy's encoder returns for a batch of observations and is
passed unchanged to every velocity call (computed once per state, as pi0 caches its prefix).

Time convention: the decoder integrates over an explicit grid ``t_0, ..., t_K`` with
``x_{k+1} = x_k + (t_{k+1} - t_k) * v(x_k, t_k, cond)``. The default grid is the paper's
(``t = 0`` noise -> ``t = 1`` action, ``dt = 1/K``). The pi0 / LeRobot / openpi convention
(``t = 1`` noise -> ``t = 0`` action, ``dt = -1/K``) is the grid ``linspace(1, 0, K + 1)``; see
:func:`pi0_time_grid`. Solvers only ever see ``(t_k, dt_k)`` pairs, so both work unchanged.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch

Velocity = Callable[[torch.Tensor, torch.Tensor, Any], torch.Tensor]
"""``velocity(x: (B, H, A), t: (B,), cond) -> (B, H, A)``."""


def paper_time_grid(num_steps: int) -> torch.Tensor:
    """``(K + 1,)`` float64 grid from 0 (noise) to 1 (action), the paper's convention."""
    return torch.linspace(0.0, 1.0, num_steps + 1, dtype=torch.float64)


def pi0_time_grid(num_steps: int) -> torch.Tensor:
    """``(K + 1,)`` float64 grid from 1 (noise) to 0 (action), as in pi0 / openpi / LeRobot."""
    return torch.linspace(1.0, 0.0, num_steps + 1, dtype=torch.float64)


@dataclass
class DecodeTrace:
    """Every intermediate state of one decode: ``states[k]`` is ``x_k``; ``states[0]`` is the noise."""

    states: list[torch.Tensor]

    @property
    def actions(self) -> torch.Tensor:
        return self.states[-1]


class FlowDecoder:
    """K-step explicit Euler decoder ``G(s, z)`` around a frozen velocity field.

    Args:
        velocity: ``velocity(x, t, cond) -> v`` with ``x, v: (B, H, A)`` and ``t: (B,)``.
        num_steps: K, the number of Euler steps (pi0 uses 10). Ignored when ``time_grid`` is given.
        time_grid: optional ``(K + 1,)`` grid ``t_0 .. t_K``, strictly monotone; ``t_0`` is the
            noise end and ``t_K`` the action end. Defaults to :func:`paper_time_grid`.
        encoder: optional ``encoder(obs) -> cond``; :meth:`encode` calls it (the policy's
            observation encoder, run once per state).

    Decoding runs under ``torch.no_grad()`` unless ``grad=True`` is passed, so a frozen decoder
    never builds a graph by accident.
    """

    def __init__(
        self,
        velocity: Velocity,
        num_steps: int = 10,
        time_grid: torch.Tensor | None = None,
        encoder: Callable[[Any], Any] | None = None,
    ) -> None:
        if time_grid is None:
            if int(num_steps) < 1:
                raise ValueError(f"num_steps must be >= 1, got {num_steps}")
            time_grid = paper_time_grid(int(num_steps))
        time_grid = torch.as_tensor(time_grid, dtype=torch.float64).flatten()
        if time_grid.numel() < 2:
            raise ValueError("time_grid needs at least two points (one Euler step)")
        if not torch.isfinite(time_grid).all():
            raise ValueError("time_grid contains NaN or inf")
        steps = time_grid[1:] - time_grid[:-1]
        if not ((steps > 0).all() or (steps < 0).all()):
            raise ValueError(f"time_grid must be strictly monotone, got {time_grid.tolist()}")
        self.velocity = velocity
        self.time_grid = time_grid
        self.encoder = encoder

    @property
    def num_steps(self) -> int:
        """K, the number of Euler steps."""
        return self.time_grid.numel() - 1

    def step_times(self) -> list[tuple[float, float]]:
        """``[(t_k, dt_k)]`` for k = 0..K-1 in decoding order; ``dt_k = t_{k+1} - t_k``."""
        g = self.time_grid.tolist()
        return [(g[k], g[k + 1] - g[k]) for k in range(self.num_steps)]

    def encode(self, obs: Any) -> Any:
        """Run the policy's encoder once for a batch of observations; returns ``cond``."""
        if self.encoder is None:
            raise ValueError("this FlowDecoder was built without an encoder; pass cond directly")
        with torch.no_grad():
            return self.encoder(obs)

    def velocity_at(self, x: torch.Tensor, t: float, cond: Any) -> torch.Tensor:
        """``v(x, t, cond)`` with a scalar flow time broadcast to ``(B,)`` in x's dtype/device."""
        tt = torch.full((x.shape[0],), t, dtype=x.dtype, device=x.device)
        return self.velocity(x, tt, cond)

    def decode(self, z: torch.Tensor, cond: Any, *, grad: bool = False, trace: bool = False):
        """Map noise ``z: (B, H, A)`` to actions ``(B, H, A)`` (same dtype and device as ``z``).

        With ``trace=True`` returns a :class:`DecodeTrace` holding every ``x_k`` instead.
        With ``grad=True`` the graph is kept (used by optimisation-based inversion and by direct
        action supervision); the decoder's weights are never updated here.
        """
        if z.ndim != 3:
            raise ValueError(f"z must be (B, H, A), got shape {tuple(z.shape)}")
        with torch.set_grad_enabled(grad):
            x = z
            states = [x] if trace else None
            for t, dt in self.step_times():
                x = x + dt * self.velocity_at(x, t, cond)
                if states is not None:
                    states.append(x)
        return DecodeTrace(states) if states is not None else x
