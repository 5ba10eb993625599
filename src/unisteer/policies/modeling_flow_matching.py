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

Generalist (``config.task_names`` non-empty): one policy for several tasks whose state vectors
differ in width. The observation prefix is ``[state (standardised, zero-padded to
P = max(task_state_dims)), mask (P: 1 where the task has that entry), task embedding]`` -> the
observation MLP -> ``cond``; the velocity MLP (the action expert) is shared. Unbound (training),
``obs`` carries ``"task_id": (B,)`` int and states already padded to ``P`` (zeros in the padding);
bound to a task (``config.task``, :meth:`FlowMatchingPolicy.bind`), ``obs["state"]`` holds that
task's own ``D_k`` entries, as every other policy's does, so the adaptation stack uses it unchanged.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

import unisteer.policies.checkpoint as checkpoint
from unisteer.flow import FlowDecoder, paper_time_grid
from unisteer.nets import ImageEncoder
from unisteer.policies._checks import as_tensor, check_uint8_images
from unisteer.policies.configuration_flow_matching import FlowMatchingPolicyConfig
from unisteer.policies.generator import state_fingerprint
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
            self.task_embedding: nn.Embedding | None = None
            enc_in = c.state_dim
            if c.is_generalist:
                # padded state + mask of its valid entries + task token (module docstring)
                self.task_embedding = nn.Embedding(len(c.task_names), c.task_embed_dim)
                self.register_buffer(
                    "task_widths", torch.tensor(c.task_state_dims, dtype=torch.long), persistent=False
                )
                enc_in = 2 * c.prefix_state_dim + c.task_embed_dim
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
    def fit_normalizers(
        self, states: torch.Tensor, action_chunks: torch.Tensor, *, task_ids: torch.Tensor | None = None
    ) -> dict[str, int]:
        """Fit state stats on ``states: (N, D)`` and action stats on ``action_chunks: (N, H, A)``.

        Action statistics are per action dimension, pooled over the N * H steps of all chunks.
        An unbound generalist needs ``task_ids: (N,)``: each padded state entry's statistics come
        from the rows whose task has that entry (padding never enters them).
        Returns how many dims of each had their std clamped to ``config.norm_min_std``.
        """
        c = self.config
        states = as_tensor(states, "states", shape=(None, c.state_dim))
        action_chunks = as_tensor(action_chunks, "action_chunks", shape=(None, c.horizon, c.action_dim))
        if c.is_generalist and c.task is None:
            if task_ids is None:
                raise ValueError("an unbound generalist fits its state statistics per entry: pass task_ids")
            state_clamped = self._fit_masked_state(states, self.task_ids(task_ids, states.shape[0]))
        else:
            if task_ids is not None:
                self.task_ids(task_ids, states.shape[0])  # checked: a bound generalist's own task only
            state_clamped = self.state_normalizer.fit(states)
        return {
            "state_clamped_dims": state_clamped,
            "action_clamped_dims": self.action_normalizer.fit(action_chunks),
        }

    def _fit_masked_state(self, states: torch.Tensor, ids: torch.Tensor) -> int:
        """Per-entry mean/std of padded ``states: (N, P)`` over the rows whose task has that entry."""
        mask = self.state_mask(ids).to(torch.float64)
        x = states.to(torch.float64) * mask
        count = mask.sum(0)
        if (count == 0).any():
            empty = torch.nonzero(count == 0).flatten().tolist()
            raise ValueError(f"state entries {empty} are valid in no row")
        mean = x.sum(0) / count
        var = ((x - mean) ** 2 * mask).sum(0) / count
        self.state_normalizer.set_stats(mean, var.sqrt())
        return int(self.state_normalizer.clamped.sum())

    # --- the task token (generalists) ---------------------------------------------------------
    def task_ids(self, task_ids: torch.Tensor | None, batch: int) -> torch.Tensor:
        """``(B,)`` int64 task indices: ``task_ids`` checked, or the bound task's repeated."""
        c = self.config
        if not c.is_generalist:
            raise ValueError("task ids need a generalist policy (config.task_names)")
        if task_ids is None:
            if c.task is None:
                raise ValueError("an unbound generalist needs obs['task_id']: (B,) int task indices")
            return torch.full((batch,), c.task_index, dtype=torch.long, device=self.device)
        ids = torch.as_tensor(task_ids, device=self.device)
        if ids.shape != (batch,) or ids.dtype not in (torch.int32, torch.int64):
            raise ValueError(f"task ids must be ({batch},) int, got {tuple(ids.shape)} {ids.dtype}")
        if c.task is not None and bool((ids != c.task_index).any()):
            raise ValueError(f"this generalist is bound to {c.task!r}; task ids must all be {c.task_index}")
        if bool(((ids < 0) | (ids >= len(c.task_names))).any()):
            raise ValueError(f"task ids must be in [0, {len(c.task_names)})")
        return ids.long()

    def state_mask(self, ids: torch.Tensor) -> torch.Tensor:
        """``(B, P)`` bool: which entries of the padded state each row's task has."""
        width = self.task_widths.to(ids.device)[ids]
        return torch.arange(self.config.prefix_state_dim, device=ids.device)[None, :] < width[:, None]

    def _generalist_prefix(self, state: torch.Tensor, obs: Observation) -> torch.Tensor:
        """``[padded normalised state (P), mask (P), task embedding]``: ``(B, 2P + E)``."""
        c = self.config
        ids = self.task_ids(obs.get("task_id"), state.shape[0])
        mask = self.state_mask(ids)
        s = self.normalize_state(state)
        s = torch.nn.functional.pad(s, (0, c.prefix_state_dim - s.shape[1])) * mask.to(s.dtype)
        assert self.task_embedding is not None
        return torch.cat([s, mask.to(s.dtype), self.task_embedding(ids).to(s.dtype)], dim=-1)

    def bind(self, task: str) -> FlowMatchingPolicy:
        """A copy of this unbound generalist that acts on ``task``: ``obs['state']`` holds that
        task's ``D_k`` entries (no ``task_id``); same weights, the task's slice of the state
        statistics. The copy is what the adaptation stack loads, steers and fine-tunes."""
        c = self.config
        if not c.is_generalist or c.task is not None:
            raise ValueError("bind() needs an unbound generalist (task_names set, task None)")
        if task not in c.task_names:
            raise ValueError(f"unknown task {task!r}; this generalist knows {list(c.task_names)}")
        width = c.task_state_dims[c.task_names.index(task)]
        bound = FlowMatchingPolicy(c.replace(task=task, state_dim=width)).to(self.dtype)
        state = {k: v.clone() for k, v in self.state_dict().items()}
        for key in ("mean", "std", "clamped"):
            state[f"state_normalizer.{key}"] = state[f"state_normalizer.{key}"][:width].clone()
        bound.load_state_dict(state, strict=True)
        return bound.to(self.device).train(self.training)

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
        prefix = self._generalist_prefix(state, obs) if c.is_generalist else self.normalize_state(state)
        features = [prefix]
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

    # --- the frozen-generator seam (unisteer.policies.generator.FrozenGenerator) ----------------
    kind = "unisteer"
    can_invert = True
    can_fine_tune = True

    @property
    def chunk_shape(self) -> tuple[int, int]:
        """``(H, A)`` of a decoded chunk."""
        return (self.config.horizon, self.config.action_dim)

    @property
    def noise_shape(self) -> tuple[int, int]:
        """``(H, A)``: the decoder's initial noise (the chunk's shape)."""
        return self.chunk_shape

    @property
    def state_dim(self) -> int:
        """D of ``obs["state"]`` (and of the normalised state the noise actor reads)."""
        return int(self.config.state_dim)

    @property
    def cond_dim(self) -> int:
        """C of ``cond: (B, C)``."""
        return int(self.config.cond_dim)

    @property
    def cameras(self) -> tuple[str, ...]:
        """The camera images :meth:`encode` reads (none for a state policy)."""
        return tuple(self.config.camera_names) if self.config.use_images else ()

    @property
    def image_size(self) -> int:
        """S of the ``(S, S, 3)`` camera images."""
        return int(self.config.image_size)

    @property
    def time_grid(self) -> torch.Tensor:
        """The paper's grid ``t = 0`` (noise) -> ``1`` (action), ``K = config.num_steps``."""
        return paper_time_grid(self.config.num_steps)

    def unnormalize_state(self, state: torch.Tensor) -> torch.Tensor:
        """Standardised ``(..., D)`` -> original units."""
        return self.state_normalizer.unnormalize(state)

    def freeze(self) -> FlowMatchingPolicy:
        """Eval mode, no gradients into the weights (the frozen base); returns the policy."""
        return self.eval().requires_grad_(False)

    def fingerprint(self) -> str:
        """sha256 over the weights and statistics (:func:`~unisteer.policies.generator.state_fingerprint`)."""
        return state_fingerprint(self)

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
