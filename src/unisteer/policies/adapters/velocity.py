"""Bring your own flow policy: any velocity callable ``v(x, t, cond)`` and an encoder.

``VelocityPolicy`` wraps them into the decoder contract that the rest of unisteer uses
(:class:`~unisteer.flow.FlowDecoder`, :func:`~unisteer.flow.invert`, a noise actor over
``noise_shape``), with the time convention named explicitly:

* ``"pi0"``: ``t = 1`` noise -> ``t = 0`` action, ``dt = -1/K`` (pi0, openpi, LeRobot);
* ``"paper"``: ``t = 0`` noise -> ``t = 1`` action, ``dt = 1/K`` (the UniSteer paper, our policies).

Shapes: ``x, v: (B, H, A)``, ``t: (B,)`` in x's dtype, ``cond`` whatever ``encoder(obs)`` returns
(batch-first tensors, or dicts/tuples of them, so the solvers can select rows).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch

from unisteer.flow import FlowDecoder, InversionResult, invert, paper_time_grid, pi0_time_grid
from unisteer.flow.decoder import Velocity

CONVENTIONS = {"pi0": pi0_time_grid, "paper": paper_time_grid}


class VelocityPolicy:
    """A frozen flow policy given as ``velocity`` + ``encoder``.

    Args:
        velocity: ``v(x: (B, H, A), t: (B,), cond) -> (B, H, A)``.
        encoder: ``encoder(obs) -> cond`` (run once per state).
        noise_shape: ``(H, A)`` of the noise and of the actions.
        num_steps: K Euler steps.
        convention: ``"pi0"`` or ``"paper"`` (module docstring).
    """

    def __init__(
        self,
        velocity: Velocity,
        encoder: Callable[[Any], Any],
        noise_shape: tuple[int, int],
        *,
        num_steps: int = 10,
        convention: str = "pi0",
    ) -> None:
        if convention not in CONVENTIONS:
            raise ValueError(f"convention must be one of {sorted(CONVENTIONS)}, got {convention!r}")
        if len(noise_shape) != 2 or min(noise_shape) < 1:
            raise ValueError(f"noise_shape must be (H, A) with H, A >= 1, got {noise_shape}")
        if int(num_steps) < 1:
            raise ValueError(f"num_steps must be >= 1, got {num_steps}")
        self.noise_shape = (int(noise_shape[0]), int(noise_shape[1]))
        self.convention = convention
        self._decoder = FlowDecoder(
            self._checked(velocity), time_grid=CONVENTIONS[convention](int(num_steps)), encoder=encoder
        )

    def _checked(self, velocity: Velocity) -> Velocity:
        def v(x: torch.Tensor, t: torch.Tensor, cond: Any) -> torch.Tensor:
            out = velocity(x, t, cond)
            if not isinstance(out, torch.Tensor) or out.shape != x.shape:
                got = tuple(out.shape) if isinstance(out, torch.Tensor) else type(out).__name__
                raise ValueError(f"the velocity must return a tensor shaped like x {tuple(x.shape)}, "
                                 f"got {got}")
            return out

        return v

    @property
    def decoder(self) -> FlowDecoder:
        return self._decoder

    def encode(self, obs: Any) -> Any:
        """``cond`` for a batch of observations (no gradient)."""
        return self._decoder.encode(obs)

    def decode(self, z: torch.Tensor, cond: Any) -> torch.Tensor:
        """``a = G(s, z)``: ``z: (B, H, A)`` -> ``(B, H, A)``."""
        if z.ndim != 3 or tuple(z.shape[1:]) != self.noise_shape:
            H, A = self.noise_shape
            raise ValueError(f"z must be (B, {H}, {A}), got {tuple(z.shape)}")
        return self._decoder.decode(z, cond)

    def invert(self, actions: torch.Tensor, cond: Any, **solver: Any) -> InversionResult:
        """``z_hat`` with ``G(s, z_hat) ~= actions: (B, H, A)``; ``solver``: the settings of
        :func:`~unisteer.flow.invert`."""
        return invert(self._decoder, actions, cond, **solver)
