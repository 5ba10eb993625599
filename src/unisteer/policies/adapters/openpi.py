"""An openpi policy server as the frozen generator ``G(s, z)`` -- generation only, no velocity.

openpi's contract (``openpi/policies/policy.py``): ``Policy.infer(obs, *, noise=None)`` returns
``{"actions": (action_horizon, A), ...}`` for one unbatched observation; ``noise`` is the initial
``(action_horizon, action_dim)`` noise of its Euler loop (``t = 1`` noise -> ``t = 0`` action,
``dt = -1/num_steps``; pi0: horizon 50, action_dim 32, the output cut to the robot's A by the
policy's output transforms). The websocket client of ``openpi-client`` 0.1
(``WebsocketClientPolicy(host, port).infer(obs)``) takes no ``noise`` keyword and the stock
``WebsocketPolicyServer`` calls ``policy.infer(obs)``: over the wire the noise travels as an
observation entry (``noise_key``) and the server must hand it on -- :class:`NoiseForwardingPolicy`
is that server-side wrapper (no dependency; wrap the openpi ``Policy`` with it before serving).

What works through a server: DSRL-style noise-space RL (the actor picks ``z``, the server decodes
it: :meth:`OpenPIServerGenerator.generate`). What does not: UniSteer's inversion of human
corrections needs the velocity ``v(x, t, s)`` at every Euler step, which a server does not expose;
a black-box inverse (finite differences of ``G``) would cost one server round trip per noise entry
and iteration (1,600 per Gauss-Newton step for pi0's 50 x 32). :meth:`OpenPIServerGenerator.invert`
therefore refuses with that explanation. To invert, run the model in-process (openpi's PyTorch
``PI0Pytorch`` has ``denoise_step(state, prefix_pad_masks, past_key_values, x_t, timestep)``, the
same as LeRobot's: :class:`~unisteer.policies.adapters.velocity.VelocityPolicy` or the LeRobot
adapter's capture apply), or serve a velocity endpoint.

``openpi-client`` is imported only when no client is given (it pins numpy < 2, so it is not
installed beside unisteer; install it in the environment that talks to the server).
"""

from __future__ import annotations

import inspect
from collections.abc import Mapping
from typing import Any

import numpy as np

from unisteer.errors import UserError


class NoiseForwardingPolicy:
    """Server side: ``infer(obs)`` -> ``policy.infer(obs without noise_key, noise=obs[noise_key])``.

    Serve ``NoiseForwardingPolicy(policy)`` with openpi's ``WebsocketPolicyServer`` so that a client
    can choose the noise with a stock ``WebsocketClientPolicy``."""

    def __init__(self, policy: Any, *, noise_key: str = "noise") -> None:
        self.policy, self.noise_key = policy, noise_key

    def infer(self, obs: Mapping[str, Any]) -> dict[str, Any]:
        obs = dict(obs)
        noise = obs.pop(self.noise_key, None)
        return self.policy.infer(obs, noise=None if noise is None else np.asarray(noise))

    def reset(self) -> None:
        if hasattr(self.policy, "reset"):
            self.policy.reset()


class OpenPIServerGenerator:
    """``G(s, z)`` through an openpi policy (a websocket client, or any object with ``infer``).

    Args:
        client: an object with ``infer(obs)`` or ``infer(obs, *, noise=None)`` returning
            ``{"actions": (H, A)}``; None connects ``openpi_client.websocket_client_policy.
            WebsocketClientPolicy(host, port)`` (lazy import).
        noise_shape: ``(action_horizon, model_action_dim)`` of the server's model (pi0: (50, 32)).
        noise_key: the observation entry that carries the noise when ``infer`` has no ``noise``
            keyword (the server must run :class:`NoiseForwardingPolicy`).
    """

    def __init__(
        self,
        client: Any = None,
        *,
        noise_shape: tuple[int, int] = (50, 32),
        host: str = "localhost",
        port: int = 8000,
        noise_key: str = "noise",
    ) -> None:
        if client is None:
            try:
                from openpi_client import websocket_client_policy
            except ImportError as err:
                raise UserError("the openpi adapter needs openpi-client (pip install openpi-client, in an "
                                f"environment with numpy < 2): {err}") from None
            client = websocket_client_policy.WebsocketClientPolicy(host=host, port=port)
        if len(noise_shape) != 2 or min(noise_shape) < 1:
            raise ValueError(f"noise_shape must be (horizon, action_dim), got {noise_shape}")
        self.client, self.noise_shape, self.noise_key = client, tuple(int(n) for n in noise_shape), noise_key
        params = inspect.signature(client.infer).parameters
        self.noise_keyword = "noise" in params

    def generate(self, obs: Mapping[str, Any], z: np.ndarray) -> np.ndarray:
        """``a = G(s, z)``: ``z: noise_shape`` float -> the server's ``actions: (H, A)`` float64 (its
        units: openpi un-normalises in its output transforms)."""
        z = np.asarray(z, np.float32)
        if z.shape != self.noise_shape:
            raise ValueError(f"noise must be {self.noise_shape}, got {z.shape}")
        if not np.isfinite(z).all():
            raise ValueError("noise contains NaN or inf")
        if self.noise_keyword:
            out = self.client.infer(dict(obs), noise=z)
        else:
            out = self.client.infer({**obs, self.noise_key: z})
        if "actions" not in out:
            raise ValueError(f"the server's answer has no 'actions' entry (keys: {sorted(out)})")
        actions = np.asarray(out["actions"], np.float64)
        if actions.ndim != 2 or actions.shape[0] != self.noise_shape[0]:
            raise ValueError(f"expected actions ({self.noise_shape[0]}, A), got {actions.shape}")
        return actions

    def invert(self, *args: Any, **kwargs: Any) -> None:
        """Refused: inversion needs the velocity, which a policy server does not expose (module
        docstring: run the model in-process, or serve a velocity endpoint)."""
        raise UserError(
            "an openpi policy server gives G(s, z) only; inverting a correction needs the velocity "
            "v(x, t, s) (run the model in-process with a velocity adapter, see docs/adapters.md)"
        )
