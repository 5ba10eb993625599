"""Synthetic (state, action chunk) data with real structure, for tests and benchmarks.

Each chunk is a smooth, nonlinear, state-dependent trajectory plus a latent mode: with
``multimodal=True`` every sample picks one of two detours (``m = +-1``, "pass the obstacle left or
right") that the state does not determine, so the conditional action distribution is bimodal and a
flow policy must use its noise to choose between them. Actions are in robot-like units (small
translation deltas, larger rotation deltas, a gripper in [0, 1]) with offsets, so unnormalised
training would be visibly off.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SyntheticChunks:
    """``states (N, D)`` float32, ``actions (N, H, A)`` float32 (original units), ``modes (N,)`` int8 +-1."""

    states: np.ndarray
    actions: np.ndarray
    modes: np.ndarray


def _unit_scales(action_dim: int) -> np.ndarray:
    """Per-dim unit of the actions, ``(A,)`` from 0.02 to 0.5 (e.g. metres vs radians)."""
    return np.geomspace(0.02, 0.5, action_dim)


def synthetic_chunk_mean(
    states: np.ndarray, modes: np.ndarray, horizon: int = 16, action_dim: int = 7, *, function_seed: int = 0
) -> np.ndarray:
    """The noise-free chunk ``(N, H, A)`` for ``states (N, D)`` in [-1, 1] and ``modes (N,)`` in {-1, +1}.

    Per action dim ``j`` and chunk step ``tau_h = h / (H - 1)``::

        a[h, j] = scale_j * ( off_j(s) + amp_j(s) * sin(2 pi f_j tau_h + phase_j(s))
                              + 1.5 * m * sin(pi tau_h) * (0.5 + |dir_j(s)|) ) + bias_j

    with ``off, phase, dir`` tanh/sin of random projections of ``s`` and a softplus amplitude;
    ``scale_j`` spans 0.02 .. 0.5 (units differ 25x across dims). The last dim is a gripper command
    in [0, 1]: a sigmoid ramp whose timing depends on ``s`` (and not on the mode).
    """
    n, state_dim = states.shape
    f = np.random.default_rng(function_seed)
    proj = f.normal(size=(4, state_dim, action_dim)) / np.sqrt(state_dim)
    freq = f.uniform(0.3, 1.2, size=action_dim)
    bias = f.uniform(-0.2, 0.2, size=action_dim)
    scale = _unit_scales(action_dim)
    s = states.astype(np.float64)
    m = modes.astype(np.float64)[:, None, None]
    tau = np.linspace(0.0, 1.0, horizon)[None, :, None]  # (1, H, 1)
    off = np.tanh(2.0 * s @ proj[0])[:, None, :]  # (N, 1, A)
    amp = np.log1p(np.exp(s @ proj[1]))[:, None, :]
    phase = np.pi * np.tanh(s @ proj[2])[:, None, :]
    direction = np.sin(2.0 * s @ proj[3])[:, None, :]
    detour = 1.5 * m * np.sin(np.pi * tau) * (0.5 + np.abs(direction))
    actions = scale * (off + amp * np.sin(2 * np.pi * freq * tau + phase) + detour) + bias
    ramp = 4.0 * off[..., -1] + 6.0 * (tau[..., 0] - 0.5) * np.sign(phase[..., -1])
    actions[..., -1] = 1.0 / (1.0 + np.exp(-ramp))
    return actions


def make_synthetic_chunks(
    n: int,
    state_dim: int = 32,
    horizon: int = 16,
    action_dim: int = 7,
    seed: int = 0,
    *,
    function_seed: int = 0,
    multimodal: bool = True,
    noise_std: float = 0.01,
) -> SyntheticChunks:
    """Draw ``n`` pairs: ``s ~ U[-1, 1]^D``, a random mode, the chunk of :func:`synthetic_chunk_mean`.

    ``seed`` draws states, modes and noise; ``function_seed`` fixes the map itself, so two calls
    with different ``seed`` and the same ``function_seed`` sample one task (train / held-out split).
    ``noise_std`` is relative to each dim's scale (0.01 = 1% of the dim's unit); none on the gripper.
    """
    if min(n, state_dim, horizon, action_dim) < 1:
        raise ValueError(
            f"n, state_dim, horizon, action_dim must be >= 1; got {(n, state_dim, horizon, action_dim)}"
        )
    if noise_std < 0:
        raise ValueError(f"noise_std must be >= 0, got {noise_std}")
    r = np.random.default_rng(seed)
    states = r.uniform(-1.0, 1.0, size=(n, state_dim))
    modes = np.where(r.random(n) < 0.5, -1, 1) if multimodal else np.ones(n, dtype=int)
    actions = synthetic_chunk_mean(states, modes, horizon, action_dim, function_seed=function_seed)
    noise = noise_std * _unit_scales(action_dim) * r.normal(size=actions.shape)
    noise[..., -1] = 0.0
    actions = actions + noise
    return SyntheticChunks(
        states=states.astype(np.float32), actions=actions.astype(np.float32), modes=modes.astype(np.int8)
    )
