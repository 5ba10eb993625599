"""Configuration of one adaptation run (``unisteer adapt``); every field documented once here."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

from unisteer.envs.layouts import check_trials
from unisteer.human.simulated import SimulatedHumanConfig
from unisteer.rl.config import DEFAULT_NOISE_BOUND

SAC_OVERRIDES = (
    "utd_ratio", "temperature_lr", "init_temperature", "backup_entropy", "target_entropy_per_dim",
    "num_critics", "critic_reduction", "actor_update_every", "alpha_max",
)
"""AdaptConfig fields that, when not None, override the SAC preset's field of the same name."""

METHODS = ("dsrl", "unisteer", "dagger", "hg_dagger")
SCHEDULES = ("sft_then_rl", "rl_then_sft", "sft_only", "rl_only")
SUPERVISIONS = ("fixed_point", "anderson", "optimize", "direct")
TARGET_HANDLING = ("regularised", "project", "clamp")
TARGET_REFS = ("zero", "actor")
RL_CORRECTION_NOISE = ("exact", "in_bound")
EVAL_MODES = ("mode", "sample")
"""How a method's policy is evaluated (``RunBase.eval_agent(mode)``): ``mode`` = the noise actor's
mean ``b * tanh(mu(s))`` (DSRL, UniSteer), ``z = 0`` (base policy, DAgger's copy); ``sample`` = a
draw from the actor, ``z ~ N(0, I)`` (base, DAgger)."""
ACTOR_OBS = ("prefix", "cnn")
"""What the noise actor reads in image mode (:attr:`AdaptConfig.actor_obs`)."""
REWARDS = ("success", "minus_one")
DISCOUNTS = ("chunk", "step")
LEARNERS = ("sync", "async")
"""Where the updates run (:attr:`AdaptConfig.learner`)."""

ABSENT_MEANS: dict[str, Any] = {
    "rl_correction_noise": "exact",
    "target_handling": "project",
    "alpha_max": None,
}
"""What a stored config that lacks one of these fields was run with: the field's value before its
default changed (2026-12-22, docs/adaptation.md "Regularised targets"). Every stored config is a
full dump (:meth:`AdaptConfig.to_dict`), so a missing field means a run made before it existed;
:meth:`AdaptConfig.from_dict` fills it with this value, not with today's default."""


def merge_nested(data: dict[str, Any], overrides: dict[str, Any]) -> None:
    """Apply ``overrides`` to the config dict ``data`` in place; a dict-valued override of a
    dict-valued field (a group such as ``human``) updates that group's keys, not the whole group."""
    for key, value in overrides.items():
        if isinstance(value, dict) and isinstance(data.get(key), dict):
            merge_nested(data[key], value)
        else:
            data[key] = value


@dataclass
class AdaptConfig:
    """One online adaptation run of a frozen base policy on one task."""

    task: str = "pick_spoon"
    """Registered task name (``unisteer.envs.TASKS``)."""
    method: str = "unisteer"
    """``dsrl`` (noise-space SAC, no human), ``unisteer`` (SAC + inverted human corrections),
    ``dagger`` (pure human trajectories; a copy of the flow policy fine-tuned in action space) or
    ``hg_dagger`` (human-gated takeovers in the learner's rollouts, fine-tuned the same way)."""
    seed: int = 0
    """Seeds the actor/critic, the noise draws, the training placements and the simulated human."""
    # --- base policy -------------------------------------------------------------------------
    policy_preset: str = "cpu"
    """Preset of the built-in FlowMatchingPolicy pretrained on the demonstrations (``base="task"``;
    a generalist base uses its own, ``GeneralistSpec.preset``)."""
    n_demos: int = 30
    """Demonstrations the base policy is pretrained on (the paper warms pi0 up on 30)."""
    policy_seed: int = 0
    """Seed of the base policy's pretraining (fixed across adaptation seeds: one frozen policy)."""
    policy_steps: int | None = None
    """Pretraining gradient steps (None: the preset's ``train_steps``; with ``base="generalist"``
    the warm-up's, default ``unisteer.adapt.generalist.WARMUP_STEPS``)."""
    base: str = "generalist"
    """The frozen base policy: ``generalist`` (the default, the pi0-like case: the multi-task
    generalist pretrained on the simulated corpus, warmed up on the same demonstrations;
    docs/policy.md "The generalist"), ``task`` (fitted to the ``n_demos`` demonstrations alone,
    preset ``policy_preset``; the tests use it, it pretrains in ~20 s) or
    ``generalist_strict`` (its strict corpus: OOD bands and deployment conditions held out too)."""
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
    """Initial episodes with ``z ~ N(0, I)`` (the base policy) and no updates: the replay buffer's
    pre-fill with base-policy rollouts (ajwagen/dsrl pre-fills 1 501-20 001 steps x 4 envs; dsrl_pi0
    starts learning after its first trajectory). The update burst (``burst_updates``) follows them."""
    ood_fraction: float = 0.2
    """Probability that a training episode starts from the OOD region (the eval protocol has 20 %)."""
    eval_every_rounds: int = 1
    """Run the 20-trial protocol after every this many rounds (and before the first, and at the end)."""
    eval_trials: int = 20
    """Trials per evaluation, a multiple of 20 (more repeats of the 10 placements, 80/20 ID/OOD;
    fold_towel: that many consecutive trials)."""
    base_eval: bool = True
    """Evaluate the frozen base before any training (``eval_trials`` trials in each of the two
    modes; on a real scene that is ``2 * eval_trials`` episodes the operator sets up). False skips
    it, to reach training sooner: ``summary.json``'s ``initial`` is then null and the result table
    shows no base row; a Table 1 comparison needs it."""
    eval_headline: str = "mode"
    """Which of ``EVAL_MODES`` the headline ``eval/id|ood|overall`` report (both are logged as
    ``eval/mode/...`` and ``eval/sample/...``)."""
    # --- learner -----------------------------------------------------------------------------
    # Every ``None`` keeps the SAC preset's value (rl/presets). Which anchor uses which value is
    # in each docstring; which values unisteer chose, and the measurements behind them, are in
    # docs/rl.md ("Settings").
    sac_preset: str = "cpu"
    """Noise actor / critic preset (``cpu`` or ``paper``)."""
    noise_bound: float = DEFAULT_NOISE_BOUND
    """b: the actor's noise is ``b * tanh(u)``; overrides the preset (DSRL's action_magnitude:
    dsrl_pi0 1.0 on Libero, 2.0 on Aloha, 2.5 on the robot; ajwagen/dsrl 1.5)."""
    noise_param: str = "full"
    """What the actor chooses: ``full``, the whole ``H x A`` noise (ajwagen/dsrl), or ``tied``, one
    ``A``-row repeated over the horizon (dsrl_pi0). A correction is inverted exactly and then, for
    ``tied``, fitted by the best in-bound row (its action error is ``inversion/handled_recon_mse``)."""
    utd_ratio: int | None = None
    """SAC updates per executed chunk (dsrl_pi0: 20 sim / 30 real; ajwagen/dsrl and RLPD: 20);
    ``None`` keeps the preset's (20)."""
    actor_update_every: int | None = None
    """The actor and temperature step once per this many critic steps (1: SAC's, dsrl_pi0's;
    ``utd_ratio``: REDQ's and RLPD's, once per chunk); ``None`` keeps the preset's."""
    burst_updates: int = 1000
    """Extra SAC updates run once, right after the warm-up episodes (dsrl_pi0: 5 000 after its
    first real trajectory; 1 000 here, about 20 s on one core); 0 turns the burst off."""
    temperature_lr: float | None = None
    """Adam rate of log(alpha); ``None`` keeps the preset's (the paper's 3e-4)."""
    init_temperature: float | None = None
    """Initial alpha (paper and dsrl_pi0: 1.0; HIL-SERL: 1e-2)."""
    alpha_max: float | None = 1.0
    """Cap on alpha (the temperature cannot rise above it; None: uncapped SAC). 1.0 = the paper's
    initial temperature: the entropy term may never weigh more than it did at the start
    (docs/adaptation.md "Regularised targets": uncapped, UniSteer's alpha ran away to 3.6)."""
    backup_entropy: bool | None = None
    """Entropy term in the TD target (SB3 / ajwagen/dsrl: yes; dsrl_pi0, HIL-SERL, RLPD on sparse
    tasks: no)."""
    target_entropy_per_dim: float | None = None
    """Target entropy per noise dimension (dsrl_pi0 on Libero: -0.5); ``None`` keeps the preset's
    absolute ``target_entropy`` (paper, dsrl_pi0 on Aloha / robot: 0)."""
    num_critics: int | None = None
    """Critic ensemble size (dsrl_pi0: 10 in sim, 2 on the robot; HIL-SERL 2; RLPD 10)."""
    critic_reduction: str | None = None
    """``min`` or ``mean`` over the ensemble (dsrl_pi0: mean with 10 in sim, min with 2 on the robot)."""
    reward: str = "minus_one"
    """Chunk reward: ``success`` (1 on the chunk that solves the task, else 0) or ``minus_one``
    (-1 per chunk, 0 on the success chunk: dsrl_pi0's). Success ends the episode (no bootstrap)
    under both; a time limit bootstraps."""
    discount: str = "step"
    """``chunk``: gamma per executed chunk (ajwagen/dsrl); ``step``: ``gamma ** execute_steps`` per
    chunk, i.e. gamma per control step (dsrl_pi0's ``discount ** query_freq``)."""
    intervention_batch_fraction: float = 0.5
    """UniSteer: fraction of every SAC batch (critic and actor) drawn from the corrected
    transitions (HIL-SERL / RLPD: 0.5), the rest from the whole RL buffer; 0 samples uniformly."""
    learner: str = "sync"
    """``sync``: each chunk's update steps run after it, in the control loop (Algorithm 1, the
    default); ``async`` (dsrl, unisteer): a learner thread runs them while the actor acts, the sim
    paced at 30 Hz real time (docs/async.md)."""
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
    sft_demo_fraction: float = 0.0
    """UniSteer, state mode: fraction of every SFT batch drawn from the base's warm-up
    demonstrations (the 30 the DAgger variants also train on), inverted into noise targets exactly
    as corrections are, one every ``execute_steps`` steps; 0 supervises the corrections only (the
    paper). SFT then starts with the first update, before any correction. Measured at Table 1's
    budget: 0.25 lowers success by 35 points over 5 paired seeds (docs/results/curves-v2/RUN.md,
    "Supervising the warm-up demonstrations too"), so the default stays 0."""
    sft_updates_per_chunk: int = 20
    """SFT steps per executed chunk once the demo buffer is non-empty. 20 = the presets' UTD: one
    SFT step per SAC update, Algorithm 1's pairing (measured: 2 per chunk, against 20 SAC steps,
    never fits the corrections online; docs/rl.md "UniSteer's update schedule")."""
    target_clip: float = 0.98
    """SFT targets are kept within ``+- target_clip * b`` (the actor cannot reach beyond ``b``)."""
    target_handling: str = "regularised"
    """How a correction becomes an SFT target. ``regularised`` (default; unisteer's extension beyond
    the paper, docs/inversion.md "Regularised targets"): the least-change in-bound noise that
    reproduces it, ``argmin mean(w (G(s, z) - a_h)^2) + target_lambda * mean((z - z_ref)^2)``
    (:func:`unisteer.flow.regularised_target`). The paper's exact inverse, brought inside the
    bound: ``project`` searches the box for the noise that best reproduces the correction through
    the decoder (:func:`unisteer.flow.project_to_bound`), ``clamp`` clips it. The demo buffer gets
    the target, and its ``inversion_error`` is the action error it leaves; the RL buffer's noise is
    ``rl_correction_noise``'s."""
    target_lambda: float = 1e-2
    """``regularised``: weight of ``mean((z - z_ref)^2)`` against the action MSE (normalised units)."""
    target_ref: str = "zero"
    """``regularised``: the noise a target changes least, and its search's start: ``zero`` (the base
    policy's z = 0) or ``actor`` (the noise actor's current mean at that state)."""
    target_weights: list[float] | None = None
    """``regularised``: one non-negative weight per action dimension of the action MSE (normalised
    units); None weighs them equally."""
    regularise_steps: int = 150
    """``regularised``: Adam steps on ``u`` (``z = target_clip * b * tanh(u)``), rate 0.05."""
    rl_correction_noise: str = "in_bound"
    """The noise a correction's RL (and intervention) rows store, full parametrisation:
    ``in_bound`` (default), the SFT target, inside the bound (what the actor can output) and off
    the executed chunk by its ``inversion_error``: the paper's one ẑ in both buffers; ``exact``,
    the exact inverse, which decodes to the executed chunk but often lies beyond the actor's bound
    (the default before 2026-12-22). The tied parametrisation stores its in-bound row either way."""
    project_steps: int = 50
    """Adam steps of ``project``."""
    sft_max_error: float | None = 0.05
    """SFT leaves out corrections whose in-bound target still misses the correction by more than
    this action MSE (normalised units; the RL buffer keeps them, with ``rl_correction_noise``'s). None
    supervises every correction."""
    pure_human_per_round: int = 1
    """Pure human trajectories (takeover from the first chunk) at the start of each round."""
    human: SimulatedHumanConfig = field(default_factory=SimulatedHumanConfig)
    """The simulated human's takeover rule and imperfections (``unisteer`` only)."""
    takeover_device: str = ""
    """Who takes over: ``""`` the simulated human (``human``); a name of
    ``unisteer.human.devices.DEVICES`` (``leader_arm``, ``spacemouse``, ``gamepad``, ``keyboard``,
    ``pygame_keyboard``): a person on that device (docs/devices.md). A person cannot replay a round:
    on resume their corrections given after the last checkpoint are kept, not regenerated."""
    takeover_options: dict[str, Any] = field(default_factory=dict)
    """The device config's fields (``LeaderArmConfig``, ...) and, under ``"teleop"``, those of
    ``TeleopConfig`` (speeds, deadzone, operator frame); used with ``takeover_device`` only."""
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
    """``state`` (proprio + object poses) or ``image`` (the ``side`` and ``wrist`` cameras + proprio:
    the run pretrains / loads an image policy, its own checkpoint directory)."""
    actor_obs: str = "prefix"
    """Image mode only: what the noise actor and critic read. ``prefix``: the frozen policy's cond
    (its prefix embedding, computed once per chunk anyway) + proprio, as dsrl_pi0 reads pi0's;
    ``cnn``: their own CNN over both cameras (the paper's [32]x4, strides [3, 2, 2, 2]) + proprio.
    State mode always reads the normalised state vector. Costs: docs/results/actor_obs.md."""
    state_actor_obs: str = "state"
    """State mode only: what the noise actor and critic read. ``state``: the normalised state
    vector; ``prefix``: the frozen policy's cond (its encoding of that state, computed once per
    chunk anyway) beside it (docs/adaptation.md "What the actor reads")."""
    shift: bool = True
    """Adapt and evaluate under the task's deployment shift."""

    def __post_init__(self) -> None:
        """A one-line ``ValueError`` for any field out of its range or choices, or any combination
        the run cannot make."""
        if isinstance(self.human, dict):
            self.human = SimulatedHumanConfig(**self.human)
        self._check_choices()
        self._check_counts()
        self._check_ranges()
        self._check_combinations()
        self._check_takeover()

    def _check_choices(self) -> None:
        checks = {
            "method": (self.method, METHODS),
            "schedule": (self.schedule, SCHEDULES),
            "supervision": (self.supervision, SUPERVISIONS),
            "obs_mode": (self.obs_mode, ("state", "image")),
            "base": (self.base, ("task", "generalist", "generalist_strict")),
            "actor_obs": (self.actor_obs, ACTOR_OBS),
            "state_actor_obs": (self.state_actor_obs, ("state", "prefix")),
            "target_handling": (self.target_handling, TARGET_HANDLING),
            "rl_correction_noise": (self.rl_correction_noise, RL_CORRECTION_NOISE),
            "target_ref": (self.target_ref, TARGET_REFS),
            "sft_output": (self.sft_output, ("mean", "sample")),
            "eval_headline": (self.eval_headline, EVAL_MODES),
            "noise_param": (self.noise_param, ("full", "tied")),
            "reward": (self.reward, REWARDS),
            "discount": (self.discount, DISCOUNTS),
            "critic_reduction": (self.critic_reduction, (None, "min", "mean")),
            "learner": (self.learner, LEARNERS),
        }
        for name, (value, allowed) in checks.items():
            if value not in allowed:
                raise ValueError(f"{name} must be one of {allowed}, got {value!r}")

    def _check_counts(self) -> None:
        for name in (
            "total_env_steps",
            "episodes_per_round",
            "eval_every_rounds",
            "inversion_iters",
            "sft_batch_size",
            "n_demos",
        ):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("utd_ratio", "num_critics", "actor_update_every"):
            if getattr(self, name) is not None and int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be None or >= 1, got {getattr(self, name)}")
        for name in ("warmup_episodes", "sft_updates_per_chunk", "pure_human_per_round", "project_steps",
                     "burst_updates", "regularise_steps"):
            if int(getattr(self, name)) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        try:
            check_trials(self.eval_trials)
        except ValueError:
            msg = f"eval_trials must be a positive multiple of 20, got {self.eval_trials}"
            raise ValueError(msg) from None

    def _check_ranges(self) -> None:
        if not 0.0 <= self.sft_demo_fraction <= 1.0:
            raise ValueError(f"sft_demo_fraction must be in [0, 1], got {self.sft_demo_fraction}")
        if not 0.0 <= self.intervention_batch_fraction <= 1.0:
            raise ValueError(
                f"intervention_batch_fraction must be in [0, 1], got {self.intervention_batch_fraction}"
            )
        if not 0.0 <= self.ood_fraction <= 1.0:
            raise ValueError(f"ood_fraction must be in [0, 1], got {self.ood_fraction}")
        if not self.noise_bound > 0 or not self.sft_lr > 0 or not self.dagger_lr > 0:
            raise ValueError("noise_bound, sft_lr and dagger_lr must be > 0")
        if self.sft_max_error is not None and not self.sft_max_error > 0:
            raise ValueError(f"sft_max_error must be None or > 0, got {self.sft_max_error}")
        if not self.target_lambda >= 0:
            raise ValueError(f"target_lambda must be >= 0, got {self.target_lambda}")
        if self.target_weights is not None:
            self.target_weights = [float(w) for w in self.target_weights]
            if any(not w >= 0 for w in self.target_weights):
                raise ValueError(f"target_weights must be non-negative, got {self.target_weights}")
        if self.alpha_max is not None and not self.alpha_max > 0:
            raise ValueError(f"alpha_max must be None or > 0, got {self.alpha_max}")
        if not 0.0 < self.target_clip <= 1.0:
            raise ValueError(f"target_clip must be in (0, 1], got {self.target_clip}")

    def _check_combinations(self) -> None:
        if self.learner == "async" and self.method not in ("dsrl", "unisteer"):
            raise ValueError(f"learner='async' runs dsrl and unisteer only, not {self.method!r}")
        if self.actor_obs == "cnn" and self.obs_mode != "image":
            raise ValueError("actor_obs='cnn' reads the cameras: it needs obs_mode='image'")
        if self.sft_demo_fraction > 0 and self.method != "unisteer":
            raise ValueError(f"sft_demo_fraction supervises UniSteer's actor; method is {self.method!r}")
        if self.target_handling == "regularised" and self.noise_param == "tied":
            raise ValueError("target_handling='regularised' needs noise_param='full' "
                             "(use 'project' with tied)")
        if self.pure_human_per_round > self.episodes_per_round:
            raise ValueError("pure_human_per_round cannot exceed episodes_per_round")

    def _check_takeover(self) -> None:
        """``ValueError`` unless ``takeover_device``/``takeover_options`` name a device the method
        can use (built once, not opened: the device's own checks run; no hardware is needed)."""
        if not self.takeover_device:
            if self.takeover_options:
                raise ValueError("takeover_options need a takeover_device")
            return
        if not self.uses_human:
            raise ValueError(f"method {self.method!r} uses no human: takeover_device must be empty")
        from unisteer.errors import UserError

        try:
            self.takeover_source(horizon=1)
        except UserError as err:
            raise ValueError(str(err)) from None

    def make_human(self, horizon: int):
        """The run's intervention source returning ``(horizon, 7)`` chunks: None for a method
        without a human (DSRL), the person on ``takeover_device``, else the simulated human of
        ``human``."""
        if not self.uses_human:
            return None
        if self.takeover_device:
            return self.takeover_source(horizon)
        from unisteer.human import SimulatedHuman

        human = self.human if self.human.seed is not None else replace(self.human, seed=self.seed)
        return SimulatedHuman(self.task, human, horizon=horizon)

    def takeover_source(self, horizon: int):
        """The person on ``takeover_device`` as an intervention source returning ``(horizon, 7)``
        chunks (:class:`~unisteer.human.devices.TeleopHuman`; the device opens at the first
        episode). ``UserError`` on an unknown device or option."""
        from unisteer.human.devices import make_source

        options = dict(self.takeover_options)
        teleop = options.pop("teleop", None)
        return make_source(self.takeover_device, horizon=horizon, teleop=teleop, **options)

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
            obs_mode=self.obs_mode,
            base=self.base,
        )

    def sac_overrides(self) -> dict[str, Any]:
        """The fields of this config that override the SAC preset (``get_preset(name, **these)``).

        ``discount="step"`` turns the preset's per-step gamma into ``gamma ** execute_steps``
        per chunk (the caller applies it: see :meth:`sac_config`)."""
        out: dict[str, Any] = {"noise_bound": self.noise_bound}
        for name in SAC_OVERRIDES:
            if getattr(self, name) is not None:
                out[name] = getattr(self, name)
        return out

    def sac_config(self):
        """The run's :class:`~unisteer.rl.SACConfig`: the preset, the overrides, the discount."""
        from unisteer.rl import get_preset

        sac = get_preset(self.sac_preset, **self.sac_overrides())
        if self.discount == "step":
            sac = sac.replace(gamma=sac.gamma ** self.execute_steps)
        return sac

    @property
    def uses_human(self) -> bool:
        return self.method in ("unisteer", "dagger", "hg_dagger")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> AdaptConfig:
        """The config of a stored full dump (:meth:`to_dict`); a field it lacks takes
        :data:`ABSENT_MEANS`' value where the default has changed since, else the default."""
        known = {f.name for f in fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"unknown AdaptConfig fields {sorted(unknown)}")
        return cls(**{**{k: v for k, v in ABSENT_MEANS.items() if k not in data}, **data})

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    def replace(self, **changes: Any) -> AdaptConfig:
        return replace(self, **changes)
