"""Configuration of one adaptation run (``unisteer adapt``); every field documented once here."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

from unisteer.human.simulated import SimulatedHumanConfig

METHODS = ("dsrl", "unisteer", "dagger")
SCHEDULES = ("sft_then_rl", "rl_then_sft", "sft_only", "rl_only")
SUPERVISIONS = ("fixed_point", "anderson", "optimize", "direct")
TARGET_HANDLING = ("project", "clamp")


@dataclass
class AdaptConfig:
    """One online adaptation run of a frozen base policy on one task."""

    task: str = "pick_spoon"
    """Registered task name (``unisteer.envs.TASKS``)."""
    method: str = "unisteer"
    """``dsrl`` (noise-space SAC, no human), ``unisteer`` (SAC + inverted human corrections) or
    ``dagger`` (pure human trajectories; a copy of the flow policy fine-tuned in action space)."""
    seed: int = 0
    """Seeds the actor/critic, the noise draws, the training placements and the simulated human."""
    # --- base policy -------------------------------------------------------------------------
    policy_preset: str = "cpu"
    """Preset of the built-in FlowMatchingPolicy pretrained on the demonstrations."""
    n_demos: int = 30
    """Demonstrations the base policy is pretrained on (the paper warms pi0 up on 30)."""
    policy_seed: int = 0
    """Seed of the base policy's pretraining (fixed across adaptation seeds: one frozen policy)."""
    policy_steps: int | None = None
    """Pretraining gradient steps (None: the preset's ``train_steps``)."""
    demo_noise: float = 0.002
    """Position noise std (m) of the demonstrator that records the pretraining demos."""
    demo_speed_jitter: float = 0.3
    """Per-episode demonstrator speed factor ``1 + U(-j, j)``: human-like variety in the demos.
    Demonstrations by people vary from one to the next; a policy fitted to one scripted motion
    collapses onto it, and every correction then inverts to a noise far outside N(0, I)
    (measured: median noise RMS 3.9 for clean demos vs 0.9 for these, on pick_spoon)."""
    execute_steps: int = 16
    """Actions of each decoded 16-step chunk executed open loop before the next observation
    (one RL step = one executed prefix; the human's corrections are executed the same way)."""
    # --- interaction budget ------------------------------------------------------------------
    total_env_steps: int = 20_000
    """Robot control steps (30 Hz) allowed, whoever acts; the run stops at the first episode end
    past it."""
    episodes_per_round: int = 8
    """Episodes per adaptation round (the unit of Figure 3a; DAgger collects 8 per round)."""
    warmup_episodes: int = 4
    """Initial episodes with ``z ~ N(0, I)`` and no updates (DSRL's warm-up)."""
    ood_fraction: float = 0.2
    """Probability that a training episode starts from the OOD region (the eval protocol has 20 %)."""
    eval_every_rounds: int = 1
    """Run the 20-trial protocol after every this many rounds (and before the first, and at the end)."""
    # --- learner -----------------------------------------------------------------------------
    sac_preset: str = "cpu"
    """Noise actor / critic preset (``cpu`` or ``paper``)."""
    noise_bound: float = 2.0
    """b: the actor's noise is ``b * tanh(u)``; overrides the preset (DSRL's action_magnitude)."""
    utd_ratio: int = 2
    """SAC updates per executed chunk (overrides the preset)."""
    temperature_lr: float | None = None
    """Adam rate of log(alpha); ``None`` keeps the preset's (the paper's 3e-4)."""
    init_temperature: float | None = None
    """Initial alpha; ``None`` keeps the preset's (the paper's 1.0)."""
    backup_entropy: bool | None = None
    """Soft TD target (entropy in the backup); ``None`` keeps the preset's (True)."""
    # --- UniSteer ----------------------------------------------------------------------------
    schedule: str = "sft_then_rl"
    """Per update step: ``sft_then_rl`` (Algorithm 1), ``rl_then_sft``, ``sft_only``, ``rl_only``."""
    supervision: str = "fixed_point"
    """How corrections supervise the actor: noise targets from ``fixed_point`` (paper, M = 16),
    ``anderson`` or ``optimize`` inversion, or ``direct`` action supervision through the decoder."""
    inversion_iters: int = 16
    """M for the inversion (Adam steps for ``optimize``)."""
    sft_lr: float = 6e-5
    """Adam learning rate of the actor-SFT step (paper: 6e-5)."""
    sft_output: str = "mean"
    """What L_demo supervises: ``mean`` (``b * tanh(mu(s))``) or ``sample`` (a draw ``z ~ psi``)."""
    sft_batch_size: int = 64
    """Demo-buffer rows per SFT step."""
    sft_updates_per_chunk: int = 2
    """SFT steps per executed chunk once the demo buffer is non-empty."""
    target_clip: float = 0.98
    """SFT targets are kept within ``+- target_clip * b`` (the actor cannot reach beyond ``b``)."""
    target_handling: str = "project"
    """How an inverted target beyond the bound becomes an SFT target: ``project`` searches the box
    for the noise that best reproduces the correction through the decoder
    (:func:`unisteer.flow.project_to_bound`), ``clamp`` clips it. The RL buffer always gets the
    exact inverted noise; the demo buffer gets the handled target, and its ``inversion_error`` is
    the action error that remains after handling."""
    project_steps: int = 50
    """Adam steps of ``project``."""
    sft_max_error: float | None = 0.05
    """SFT leaves out corrections whose in-bound target still misses the correction by more than
    this action MSE (normalised units; the RL buffer keeps them, with their exact noise). None
    supervises every correction."""
    pure_human_per_round: int = 1
    """Pure human trajectories (takeover from the first chunk) at the start of each round."""
    human: SimulatedHumanConfig = field(default_factory=SimulatedHumanConfig)
    """The simulated human's takeover rule and imperfections (``unisteer`` only)."""
    # --- DAgger (the action-space human-in-the-loop baseline) --------------------------------
    dagger_steps_per_round: int = 400
    """Flow-matching gradient steps on the aggregated dataset after each round."""
    dagger_lr: float = 3e-4
    """Peak learning rate of those steps (warm-up + cosine within each round)."""
    dagger_batch_size: int = 128
    """Chunks per fine-tuning step."""
    dagger_keep_demos: bool = True
    """Aggregate the human data with the 30 pretraining demonstrations (DAgger's D_0)."""
    # --- environment -------------------------------------------------------------------------
    obs_mode: str = "state"
    """``state`` (object poses) or ``image`` (two cameras; the policy must be an image policy)."""
    shift: bool = True
    """Adapt and evaluate under the task's deployment shift."""

    def __post_init__(self) -> None:
        if isinstance(self.human, dict):
            self.human = SimulatedHumanConfig(**self.human)
        checks = {
            "method": (self.method, METHODS),
            "schedule": (self.schedule, SCHEDULES),
            "supervision": (self.supervision, SUPERVISIONS),
            "obs_mode": (self.obs_mode, ("state", "image")),
            "target_handling": (self.target_handling, TARGET_HANDLING),
            "sft_output": (self.sft_output, ("mean", "sample")),
        }
        for name, (value, allowed) in checks.items():
            if value not in allowed:
                raise ValueError(f"{name} must be one of {allowed}, got {value!r}")
        for name in (
            "total_env_steps",
            "episodes_per_round",
            "eval_every_rounds",
            "utd_ratio",
            "inversion_iters",
            "sft_batch_size",
            "n_demos",
        ):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("warmup_episodes", "sft_updates_per_chunk", "pure_human_per_round", "project_steps"):
            if int(getattr(self, name)) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not 0.0 <= self.ood_fraction <= 1.0:
            raise ValueError(f"ood_fraction must be in [0, 1], got {self.ood_fraction}")
        if not self.noise_bound > 0 or not self.sft_lr > 0 or not self.dagger_lr > 0:
            raise ValueError("noise_bound, sft_lr and dagger_lr must be > 0")
        if self.sft_max_error is not None and not self.sft_max_error > 0:
            raise ValueError(f"sft_max_error must be None or > 0, got {self.sft_max_error}")
        if not 0.0 < self.target_clip <= 1.0:
            raise ValueError(f"target_clip must be in (0, 1], got {self.target_clip}")
        if self.pure_human_per_round > self.episodes_per_round:
            raise ValueError("pure_human_per_round cannot exceed episodes_per_round")

    def pretrain_spec(self):
        """The :class:`~unisteer.adapt.pretrain.PretrainSpec` of this run's base policy."""
        from unisteer.adapt.pretrain import PretrainSpec

        return PretrainSpec(
            self.task,
            self.n_demos,
            self.policy_preset,
            self.policy_seed,
            self.policy_steps,
            self.demo_noise,
            self.demo_speed_jitter,
        )

    def sac_overrides(self) -> dict[str, Any]:
        """The fields of this config that override the SAC preset (``get_preset(name, **these)``)."""
        out: dict[str, Any] = {"noise_bound": self.noise_bound, "utd_ratio": self.utd_ratio}
        for name in ("temperature_lr", "init_temperature", "backup_entropy"):
            if getattr(self, name) is not None:
                out[name] = getattr(self, name)
        return out

    @property
    def uses_human(self) -> bool:
        return self.method in ("unisteer", "dagger")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> AdaptConfig:
        known = {f.name for f in fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"unknown AdaptConfig fields {sorted(unknown)}")
        return cls(**data)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    def replace(self, **changes: Any) -> AdaptConfig:
        return replace(self, **changes)
