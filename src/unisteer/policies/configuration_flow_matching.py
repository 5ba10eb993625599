"""Configuration of the built-in flow-matching chunk policy (our stand-in for pi0).

Time convention (the paper's, used everywhere in unisteer): ``t = 0`` is noise, ``t = 1`` is the
action; the linear path is ``x_t = (1 - t) * z + t * a`` and the velocity target is ``a - z``.

Training times follow pi0. openpi samples ``tau = 0.999 * u + 0.001`` with ``u ~ Beta(1.5, 1)`` in
its own convention (``tau = 1`` noise, ``tau = 0`` action), so most mass sits near the noise end.
In our convention ``t = 1 - tau = 0.999 * (1 - u)`` with ``1 - u ~ Beta(1, 1.5)``: ``t`` lies in
``[0, 0.999]`` with density falling from the noise end ``t = 0`` towards the action end. The fields
``time_beta_alpha`` / ``time_beta_beta`` are pi0's ``(1.5, 1)`` and ``time_scale`` is its 0.999.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from typing import Any

from unisteer.nets import conv_output_size
from unisteer.policies.layers import ACTIVATIONS

GENERALIST_FIELDS = ("task_names", "task_state_dims", "task", "task_embed_dim")
"""Config fields that only a generalist uses (left out of a single-task policy's dict)."""


@dataclass
class FlowMatchingPolicyConfig:
    """Every field of :class:`~unisteer.policies.FlowMatchingPolicy`; validated on construction."""

    # --- shapes -------------------------------------------------------------------------------
    horizon: int = 16
    """H, actions per chunk."""
    action_dim: int = 7
    """A, action dimensions (e.g. 6-DoF end-effector delta + gripper)."""
    num_steps: int = 10
    """K, Euler steps of the decoder (pi0 uses 10)."""
    state_dim: int = 32
    """D, the state vector; with ``use_images`` it is the robot's proprioception. A generalist
    bound to a task: that task's D; an unbound generalist: the common width ``max(task_state_dims)``."""
    # --- generalist (one policy for several tasks, conditioned on a task token) --------------
    task_names: tuple[str, ...] = ()
    """The task-token vocabulary (one learned embedding per name); empty: a single-task policy."""
    task_state_dims: tuple[int, ...] = ()
    """Each task's state width D_k (same order as ``task_names``); states are zero-padded to the
    largest, with a mask of the valid entries, in the observation prefix."""
    task: str | None = None
    """The task this generalist acts on (its token; ``obs['state']`` has that task's D_k entries).
    None: unbound (training on every task): ``obs`` carries ``task_id: (B,)`` int and states padded
    to ``max(task_state_dims)``."""
    task_embed_dim: int = 16
    """Width of the learned task embedding (generalists only)."""
    # --- images -------------------------------------------------------------------------------
    use_images: bool = False
    """Read RGB cameras ``camera_names`` as ``(B, S, S, 3)`` uint8 besides the state."""
    camera_names: tuple[str, ...] = ("side", "wrist")
    """Observation keys of the cameras, stacked along channels in this order."""
    image_size: int = 84
    """S, side of the square camera images in pixels."""
    cnn_features: tuple[int, ...] = (32, 32, 32, 32)
    """Channels of each 3x3 conv layer (the paper's noise-actor CNN)."""
    cnn_strides: tuple[int, ...] = (3, 2, 2, 2)
    """Stride of each conv layer."""
    image_latent_dim: int | None = 64
    """Bottleneck after the CNN (Linear -> LayerNorm -> tanh); None keeps the flat conv features."""
    # --- networks -----------------------------------------------------------------------------
    cond_dim: int = 256
    """Width of ``cond``, the encoder's output reused by every velocity call."""
    encoder_hidden: tuple[int, ...] = (256,)
    """Hidden widths of the observation MLP (state [+ image features] -> cond)."""
    velocity_hidden: tuple[int, ...] = (512, 512, 512)
    """Hidden widths of the velocity MLP over ``[flat chunk, cond, time embedding]``."""
    time_embed_dim: int = 64
    """Width of the sinusoidal flow-time embedding (even)."""
    time_min_period: float = 4e-3
    """Shortest period of the time embedding (pi0: 4e-3)."""
    time_max_period: float = 4.0
    """Longest period of the time embedding (pi0: 4.0)."""
    activation: str = "silu"
    """Smooth activation of every MLP: ``silu`` or ``gelu``."""
    # --- flow-matching training ---------------------------------------------------------------
    time_beta_alpha: float = 1.5
    """pi0's Beta(alpha, beta) for training times, in pi0's convention (see module docstring)."""
    time_beta_beta: float = 1.0
    """Second Beta parameter (pi0: 1.0)."""
    time_scale: float = 0.999
    """Training times are ``t = time_scale * (1 - u)``, ``u ~ Beta``; keeps t away from 1."""
    norm_min_std: float = 1e-3
    """Floor on the action normaliser's per-dimension std (original units); clamped dims are recorded."""
    state_min_std: float = 0.02
    """Floor of the state normaliser's std (state units: m, rad). A dimension that barely varies
    in the demonstrations (an object's height on a fixed table) would otherwise turn a 1 cm
    change at deployment into a ten-sigma input; real policies are not that brittle."""
    # --- optimisation (defaults for train_policy) ---------------------------------------------
    lr: float = 3e-4
    """AdamW learning rate (peak of the cosine schedule)."""
    weight_decay: float = 1e-4
    """AdamW weight decay."""
    batch_size: int = 256
    """Samples per gradient step."""
    train_steps: int = 20_000
    """Gradient steps."""
    warmup_steps: int = 200
    """Linear warm-up steps before the cosine decay."""
    min_lr_ratio: float = 0.1
    """The cosine decays the learning rate to ``min_lr_ratio * lr``."""
    grad_clip_norm: float = 1.0
    """Global gradient-norm clip (<= 0 disables)."""

    def __post_init__(self) -> None:
        for name in (
            "camera_names", "cnn_features", "cnn_strides", "encoder_hidden", "velocity_hidden",
            "task_names", "task_state_dims",
        ):
            setattr(self, name, tuple(getattr(self, name)))
        positive = (
            "horizon",
            "action_dim",
            "num_steps",
            "state_dim",
            "image_size",
            "cond_dim",
            "time_embed_dim",
            "batch_size",
            "train_steps",
        )
        for name in positive:
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        if self.time_embed_dim % 2:
            raise ValueError(f"time_embed_dim must be even, got {self.time_embed_dim}")
        for name in ("encoder_hidden", "velocity_hidden", "cnn_features", "cnn_strides"):
            if not all(isinstance(v, int) and v >= 1 for v in getattr(self, name)):
                raise ValueError(f"{name} must hold positive ints, got {getattr(self, name)}")
        if not self.velocity_hidden:
            raise ValueError("velocity_hidden needs at least one layer")
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}, got {self.activation!r}")
        if self.use_images:
            if not self.camera_names or len(set(self.camera_names)) != len(self.camera_names):
                raise ValueError(f"camera_names must be unique and non-empty, got {self.camera_names}")
            if "state" in self.camera_names:
                raise ValueError("'state' is reserved for the state vector, not a camera name")
            if len(self.cnn_features) != len(self.cnn_strides) or not self.cnn_features:
                raise ValueError("cnn_features and cnn_strides must be non-empty and of equal length")
            if conv_output_size(self.image_size, self.cnn_strides) < 1:
                raise ValueError(f"image_size {self.image_size} is too small for strides {self.cnn_strides}")
        self._check_generalist()
        if self.image_latent_dim is not None and self.image_latent_dim < 1:
            raise ValueError(f"image_latent_dim must be None or >= 1, got {self.image_latent_dim}")
        if not 0 < self.time_min_period < self.time_max_period:
            raise ValueError("need 0 < time_min_period < time_max_period")
        if self.time_beta_alpha <= 0 or self.time_beta_beta <= 0:
            raise ValueError("time_beta_alpha and time_beta_beta must be > 0")
        if not 0 < self.time_scale <= 1:
            raise ValueError(f"time_scale must be in (0, 1], got {self.time_scale}")
        if self.norm_min_std <= 0 or self.state_min_std <= 0 or self.lr <= 0 or self.weight_decay < 0:
            raise ValueError("need norm_min_std > 0, state_min_std > 0, lr > 0, weight_decay >= 0")
        if self.warmup_steps < 0 or not 0 <= self.min_lr_ratio <= 1:
            raise ValueError("need warmup_steps >= 0 and 0 <= min_lr_ratio <= 1")

    def _check_generalist(self) -> None:
        if not self.task_names:
            if self.task_state_dims or self.task is not None:
                raise ValueError("task_state_dims and task need task_names (a generalist)")
            return
        if len(set(self.task_names)) != len(self.task_names):
            raise ValueError(f"task_names must be unique, got {self.task_names}")
        if len(self.task_state_dims) != len(self.task_names) or min(self.task_state_dims) < 1:
            raise ValueError("task_state_dims needs one positive width per task name")
        if not isinstance(self.task_embed_dim, int) or self.task_embed_dim < 1:
            raise ValueError(f"task_embed_dim must be a positive int, got {self.task_embed_dim!r}")
        if self.task is not None and self.task not in self.task_names:
            raise ValueError(f"task {self.task!r} is not one of task_names {self.task_names}")
        want = self.prefix_state_dim if self.task is None else self.task_state_dims[self.task_index]
        if self.state_dim != want:
            raise ValueError(f"state_dim must be {want} for task {self.task!r}, got {self.state_dim}")

    @property
    def is_generalist(self) -> bool:
        """Conditioned on a task token (``task_names`` non-empty)."""
        return bool(self.task_names)

    @property
    def prefix_state_dim(self) -> int:
        """Width of the (padded) state in the observation prefix: ``max(task_state_dims)`` for a
        generalist, else ``state_dim``."""
        return max(self.task_state_dims) if self.task_names else self.state_dim

    @property
    def task_index(self) -> int:
        """Index of the bound ``task`` in ``task_names`` (ValueError when unbound)."""
        if self.task is None:
            raise ValueError("this generalist is not bound to a task")
        return self.task_names.index(self.task)

    # --- serialisation -----------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict (tuples become lists). A single-task policy leaves the generalist
        fields out, so its dict (and checkpoint) is what it was before they existed."""
        out = {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}
        if not self.task_names:
            for name in GENERALIST_FIELDS:
                out.pop(name)
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> FlowMatchingPolicyConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise ``ValueError`` (no silent drops)."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown FlowMatchingPolicyConfig fields: {unknown}")
        return cls(**data)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> FlowMatchingPolicyConfig:
        return cls.from_dict(json.loads(text))

    def replace(self, **changes: Any) -> FlowMatchingPolicyConfig:
        """A validated copy with some fields changed."""
        return dataclasses.replace(self, **changes)
