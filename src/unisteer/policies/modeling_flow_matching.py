"""The built-in frozen flow-matching chunk policy (our stand-in for pi0).

Contract (openpi-style, written next to the code):

* ``obs`` is a dict of batched tensors: ``"state": (B, D)`` float (original units) and, with
  ``use_images``, one ``(B, S, S, 3)`` uint8 RGB tensor per camera name (``"side"``, ``"wrist"``);
  other keys are ignored.
* ``policy.sample(obs, *, noise=None) -> (B, H, A)`` actions in ORIGINAL units.
  ``noise: (B, H, A)`` is the decoder's initial ``z`` in NORMALISED action space (``N(0, I)``).
* ``policy.decoder()`` is a :class:`~unisteer.flow.FlowDecoder` over normalised actions:
  ``decoder.decode(z, decoder.encode(obs))`` returns NORMALISED actions; map them with
  :meth:`FlowMatchingPolicy.unnormalize_actions`, and map human corrections into the decoder's
  space with :meth:`FlowMatchingPolicy.normalize_actions` before inverting them.
* Time: ``t = 0`` noise -> ``t = 1`` action (the paper's); ``x_t = (1 - t) z + t a``, ``v* = a - z``.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from unisteer.flow import FlowDecoder
from unisteer.policies import checkpoint
from unisteer.policies._checks import as_tensor, check_uint8_images
from unisteer.policies.configuration_flow_matching import FlowMatchingPolicyConfig
from unisteer.policies.encoders import ImageEncoder
from unisteer.policies.layers import mlp, sinusoidal_time_embedding
from unisteer.policies.normalizer import Normalizer

Observation = dict[str, torch.Tensor]


class FlowMatchingPolicy(nn.Module):
    """Observation encoder + velocity MLP over the ``(H, A)`` chunk, with action/state normalisers.

    Args:
        config: the architecture and training defaults.
        seed: if given, initialise the weights under this seed (the global RNG is left untouched).
    """

    def __init__(self, config: FlowMatchingPolicyConfig, *, seed: int | None = None) -> None:
        super().__init__()
        if not isinstance(config, FlowMatchingPolicyConfig):
            raise ValueError(f"config must be a FlowMatchingPolicyConfig, got {type(config).__name__}")
        self.config = c = config
        with torch.random.fork_rng(devices=[]):
            if seed is not None:
                torch.manual_seed(seed)
            self.state_normalizer = Normalizer(c.state_dim, name="state", min_std=c.state_min_std)
            self.action_normalizer = Normalizer(c.action_dim, name="action", min_std=c.norm_min_std)
            self.image_encoder: ImageEncoder | None = None
            enc_in = c.state_dim
            if c.use_images:
                self.image_encoder = ImageEncoder(
                    c.cnn_features, c.cnn_strides, c.image_size, len(c.camera_names), c.image_latent_dim
                )
                enc_in += self.image_encoder.output_dim
            self.obs_mlp = mlp(enc_in, c.encoder_hidden, c.cond_dim, c.activation)
            chunk = c.horizon * c.action_dim
            self.velocity_mlp = mlp(
                chunk + c.cond_dim + c.time_embed_dim, c.velocity_hidden, chunk, c.activation
            )

    # --- dtype / device ---------------------------------------------------------------------
    @property
    def dtype(self) -> torch.dtype:
        return self.velocity_mlp[0].weight.dtype

    @property
    def device(self) -> torch.device:
        return self.velocity_mlp[0].weight.device

    # --- normalisation ------------------------------------------------------------------------
    def fit_normalizers(self, states: torch.Tensor, action_chunks: torch.Tensor) -> dict[str, int]:
        """Fit state stats on ``states: (N, D)`` and action stats on ``action_chunks: (N, H, A)``.

        Action statistics are per action dimension, pooled over the N * H steps of all chunks.
        Returns how many dims of each had their std clamped to ``config.norm_min_std``.
        """
        c = self.config
        states = as_tensor(states, "states", shape=(None, c.state_dim))
        action_chunks = as_tensor(action_chunks, "action_chunks", shape=(None, c.horizon, c.action_dim))
        return {
            "state_clamped_dims": self.state_normalizer.fit(states),
            "action_clamped_dims": self.action_normalizer.fit(action_chunks),
        }

    def normalize_actions(self, actions: torch.Tensor) -> torch.Tensor:
        """Original units ``(..., A)`` -> decoder space ``(..., A)`` (per-dim ``(a - mean) / std``)."""
        return self.action_normalizer.normalize(actions)

    def unnormalize_actions(self, x: torch.Tensor) -> torch.Tensor:
        """Decoder space ``(..., A)`` -> original units ``(..., A)``."""
        return self.action_normalizer.unnormalize(x)

    def normalize_state(self, state: torch.Tensor) -> torch.Tensor:
        """Original units ``(..., D)`` -> standardised ``(..., D)``."""
        return self.state_normalizer.normalize(state)

    # --- the two pieces the decoder needs ----------------------------------------------------
    def encode(self, obs: Observation) -> torch.Tensor:
        """``obs`` (see module docstring) -> ``cond: (B, cond_dim)`` in the policy's dtype.

        Raises ``ValueError`` for a missing key, a wrong shape or dtype, or NaN/inf in the state.
        """
        c = self.config
        if not isinstance(obs, dict) or "state" not in obs:
            raise ValueError("obs must be a dict with a 'state' entry of shape (B, state_dim)")
        state = as_tensor(obs["state"], "obs['state']", shape=(None, c.state_dim))
        state = state.to(device=self.device, dtype=self.dtype)
        features = [self.normalize_state(state)]
        if self.image_encoder is not None:
            missing = [k for k in c.camera_names if k not in obs]
            if missing:
                raise ValueError(f"obs is missing camera images {missing} (use_images=True)")
            images = [
                check_uint8_images(obs[k], f"obs[{k!r}]", batch=state.shape[0], size=c.image_size).to(
                    self.device
                )
                for k in c.camera_names
            ]
            features.insert(0, self.image_encoder(images))
        return self.obs_mlp(torch.cat(features, dim=-1))

    def velocity(self, x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """``v(x, t, cond)``: ``x: (B, H, A)`` normalised, ``t: (B,)`` in [0, 1] -> ``(B, H, A)``.

        Shape and dtype are checked (dtype must equal the policy's: ``policy.double()`` for
        float64); values are NOT checked, so inversion solvers can detect NaN/inf themselves.
        """
        c = self.config
        if x.ndim != 3 or x.shape[1:] != (c.horizon, c.action_dim):
            raise ValueError(f"x must be (B, {c.horizon}, {c.action_dim}), got {tuple(x.shape)}")
        B = x.shape[0]
        if t.ndim == 0:
            t = t.expand(B)
        if t.shape != (B,) or cond.shape != (B, c.cond_dim):
            raise ValueError(
                f"need t: ({B},) and cond: ({B}, {c.cond_dim}); got {tuple(t.shape)}, {tuple(cond.shape)}"
            )
        if x.dtype != self.dtype or cond.dtype != self.dtype:
            raise ValueError(f"x/cond are {x.dtype}/{cond.dtype} but the policy is {self.dtype}")
        temb = sinusoidal_time_embedding(
            t.to(x.dtype), c.time_embed_dim, min_period=c.time_min_period, max_period=c.time_max_period
        )
        out = self.velocity_mlp(torch.cat([x.reshape(B, -1), cond, temb], dim=-1))
        return out.reshape(B, c.horizon, c.action_dim)

    def decoder(self) -> FlowDecoder:
        """The frozen generator ``G(s, z)`` over normalised actions, with :meth:`encode` as its encoder."""
        return FlowDecoder(velocity=self.velocity, num_steps=self.config.num_steps, encoder=self.encode)

    # --- inference and training ---------------------------------------------------------------
    def sample(
        self, obs: Observation, *, noise: torch.Tensor | None = None, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """Decode a chunk per observation: ``(B, H, A)`` actions in ORIGINAL units (no autograd).

        ``noise: (B, H, A)`` normalised-space ``z`` (default: ``N(0, I)`` from ``generator``).
        """
        c = self.config
        dec = self.decoder()
        cond = dec.encode(obs)
        B = cond.shape[0]
        if noise is None:
            noise = torch.randn(
                (B, c.horizon, c.action_dim), generator=generator, dtype=self.dtype, device=self.device
            )
        else:
            noise = as_tensor(noise, "noise", shape=(B, c.horizon, c.action_dim))
            noise = noise.to(device=self.device, dtype=self.dtype)
        return self.unnormalize_actions(dec.decode(noise, cond))

    def sample_times(self, batch_size: int) -> torch.Tensor:
        """Training flow times ``(B,)``: ``t = time_scale * (1 - u)``, ``u ~ Beta(alpha, beta)``."""
        c = self.config
        beta = torch.distributions.Beta(
            torch.tensor(c.time_beta_alpha, dtype=torch.float64),
            torch.tensor(c.time_beta_beta, dtype=torch.float64),
        )
        u = beta.sample((batch_size,))
        return (c.time_scale * (1.0 - u)).to(device=self.device, dtype=self.dtype)

    def loss(
        self,
        obs: Observation,
        action_chunks: torch.Tensor,
        *,
        noise: torch.Tensor | None = None,
        t: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Flow-matching loss (scalar): ``mean ||v(x_t, t, s) - (a - z)||^2`` over B, H, A.

        ``action_chunks: (B, H, A)`` in ORIGINAL units (normalised here); ``x_t = (1 - t) z + t a``.
        ``noise`` (``(B, H, A)``, normalised space) and ``t`` (``(B,)``) default to ``N(0, I)`` and
        :meth:`sample_times`.
        """
        c = self.config
        a = as_tensor(action_chunks, "action_chunks", shape=(None, c.horizon, c.action_dim))
        a = self.normalize_actions(a.to(device=self.device, dtype=self.dtype))
        cond = self.encode(obs)
        B = a.shape[0]
        if cond.shape[0] != B:
            raise ValueError(f"obs batch {cond.shape[0]} != action_chunks batch {B}")
        z = torch.randn_like(a) if noise is None else as_tensor(noise, "noise", shape=tuple(a.shape)).to(a)
        t = self.sample_times(B) if t is None else as_tensor(t, "t", shape=(B,)).to(a)
        tt = t[:, None, None]
        x_t = (1.0 - tt) * z + tt * a
        return torch.mean((self.velocity(x_t, t, cond) - (a - z)) ** 2)

    # --- persistence --------------------------------------------------------------------------
    def save(self, directory: str | Path) -> Path:
        """Write ``model.safetensors`` (weights + normaliser stats) and ``config.json``."""
        return checkpoint.save(directory, self.state_dict(), self.config.to_dict(), kind="flow_matching")

    @classmethod
    def load(cls, directory: str | Path, *, map_location: str | torch.device = "cpu") -> FlowMatchingPolicy:
        """Restore a policy written by :meth:`save` (same dtype, bit-identical decodes), in eval mode."""
        config_dict, state = checkpoint.load(directory, kind="flow_matching", map_location=map_location)
        try:
            config = FlowMatchingPolicyConfig.from_dict(config_dict)
        except (TypeError, ValueError) as err:
            raise ValueError(f"{directory}: invalid config.json: {err}") from err
        policy = cls(config)
        dtypes = {v.dtype for v in state.values() if v.is_floating_point()}
        if len(dtypes) != 1:
            raise ValueError(f"{directory}: expected one floating dtype in the weights, found {dtypes}")
        policy.to(device=map_location, dtype=dtypes.pop())
        checkpoint.load_state_strict(policy, state, directory)
        return policy.eval()

    def extra_repr(self) -> str:
        c = self.config
        return f"H={c.horizon}, A={c.action_dim}, K={c.num_steps}, D={c.state_dim}, images={c.use_images}"


def count_parameters(module: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad)
