"""The generalist's pretraining corpus: varied scripted-expert episodes of every task, OOD held out.

The paper's pi0 is pretrained on broad robot data before its 30-demonstration warm-up. Our
stand-in is a corpus simulated with the scripted experts (:mod:`unisteer.envs.experts`), much
wider than the demonstrations:

* **placements over the whole reachable workspace** (:data:`CORPUS_REGIONS`: object positions
  over most of the table, yaws over the full range the task's geometry allows), with the
  protocol's OOD placements **held out** (:func:`held_out`, below);
* **object and table variants**: per episode a random :class:`~unisteer.envs.ShiftSpec` (table
  height, object size, mass, friction; :data:`VARIANT_RANGES`) — other sizes and weights of the
  same objects on other tables;
* **demonstrator styles**: per episode a random speed factor, position noise, reaction delay and
  approach height (:data:`STYLE_RANGES`);
* **recoveries from perturbed states**: with probability ``perturb_prob`` the episode starts with
  a few (5-25) steps towards a random pose in the workspace with a random gripper opening (not
  recorded), and the expert takes over from wherever that left the hand.

Only successful episodes are kept (the experts are not perfect everywhere; the success rate per
task is reported in the corpus metadata).

**Strict corpus** (``CorpusConfig.strict``, ``GeneralistSpec.strict``): any placement with an
OOD-defining parameter (pick_spoon's ``y`` or ``yaw``, the blocks' and the peg's ``ay`` / ``py``,
the towel's ``yaw``) inside its grown OOD band is held out, whatever the other parameters, and the
object / table variants are drawn only on the side of the demonstration conditions away from the
task's deployment shift, so neither the OOD marginals nor the deployment conditions are seen.

**Hold-out.** A placement is held out if it lies in the task's OOD region *grown by a margin*
(:data:`HOLDOUT_MARGIN_M` on positions, :data:`HOLDOUT_MARGIN_RAD` on ``*yaw`` angles; discrete
choices as in the region), which contains every OOD cell of the evaluation protocol and every
jittered OOD trial (the jitter is clamped into the region). Corpus placements are drawn from
:data:`CORPUS_REGIONS` by rejection: a draw that is held out (or whose two objects overlap) is
redrawn, so no corpus episode starts at an evaluation OOD placement. fold_towel's protocol has no
OOD trials; its OOD region (yaw 0.45-0.75) is held out all the same.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from tqdm import tqdm

from unisteer.envs.demos import Episode, expert_episode
from unisteer.envs.layouts import Placement, Region, is_angle
from unisteer.envs.shift import ShiftSpec

HOLDOUT_MARGIN_M = 0.01
"""Held-out band around each OOD region's position bounds (m)."""
HOLDOUT_MARGIN_RAD = 0.1
"""Held-out band around each OOD region's yaw bounds (rad)."""


@dataclass(frozen=True)
class CorpusTask:
    """Where a task's corpus placements are drawn.

    Attributes:
        region: the box (and discrete choices) placements are drawn from, before the hold-out.
        separate: pairs of ``(x, y)`` parameter names of two objects that must stay ``min_sep``
            apart (m) in the plane (two blocks, peg and hole); empty for one-object tasks.
        min_sep: the smallest allowed distance between the two objects (m).
    """

    region: Region
    separate: tuple[tuple[str, str], ...] = ()
    min_sep: float = 0.0

    def valid(self, placement: Mapping[str, float]) -> bool:
        """Whether the objects of ``placement`` do not overlap."""
        if not self.separate:
            return True
        (ax, ay), (bx, by) = self.separate
        return float(np.hypot(placement[ax] - placement[bx], placement[ay] - placement[by])) >= self.min_sep


CORPUS_REGIONS: dict[str, CorpusTask] = {
    "pick_spoon": CorpusTask(
        Region({"x": (-0.18, 0.18), "y": (-0.18, 0.18), "yaw": (-np.pi, np.pi)}, {"tilt": (0.0, 1.0)})
    ),
    "stack_blocks": CorpusTask(
        Region(
            {
                "ax": (-0.18, 0.18),
                "ay": (-0.18, 0.18),
                "ayaw": (-0.8, 0.8),
                "bx": (-0.18, 0.18),
                "by": (-0.18, 0.18),
                "byaw": (-0.8, 0.8),
            }
        ),
        separate=(("ax", "ay"), ("bx", "by")),
        min_sep=0.09,
    ),
    "insert_square": CorpusTask(
        Region(
            {
                "px": (-0.18, 0.18),
                "py": (-0.18, 0.18),
                "pyaw": (-0.8, 0.8),
                "hx": (-0.15, 0.15),
                "hy": (-0.12, 0.12),
            }
        ),
        separate=(("px", "py"), ("hx", "hy")),
        min_sep=0.1,
    ),
    "fold_towel": CorpusTask(Region({"x": (-0.1, 0.1), "y": (-0.1, 0.04), "yaw": (-0.9, 0.9)})),
}
"""Per task: the corpus placement box (the whole reachable table the expert handles) before the
hold-out."""

VARIANT_RANGES: dict[str, tuple[float, float]] = {
    "table_dz": (-0.01, 0.025),
    "object_scale": (0.8, 1.1),
    "mass_scale": (0.7, 2.0),
    "friction_scale": (0.5, 1.3),
}
"""Uniform ranges of the per-episode object / table variant (:class:`ShiftSpec` fields)."""

STYLE_RANGES: dict[str, tuple[float, float]] = {
    "speed": (0.6, 1.5),
    "action_noise": (0.0, 0.004),
    "reaction_delay": (0, 3),
    "approach_height": (0.03, 0.08),
}
"""Uniform ranges of the per-episode demonstrator style (``reaction_delay``: integers, inclusive)."""


def holdout_region(task_cls: Any) -> Region:
    """The task's OOD region grown by the hold-out margins (positions and ``*yaw`` angles)."""
    ood: Region = task_cls.ood_region
    bounds = {}
    for name, (lo, hi) in ood.bounds.items():
        m = HOLDOUT_MARGIN_RAD if is_angle(name) else HOLDOUT_MARGIN_M
        bounds[name] = (lo - m, hi + m)
    return Region(bounds, dict(ood.choices))


def ood_bands(task_cls: Any) -> dict[str, tuple[float, float]]:
    """``name -> (low, high)``: the grown OOD range of every parameter that *defines* the OOD
    split (its OOD bounds differ from its ID bounds; pick_spoon: ``y`` and ``yaw``)."""
    grown, ood, iid = holdout_region(task_cls), task_cls.ood_region, task_cls.id_region
    return {n: grown.bounds[n] for n in ood.bounds if ood.bounds[n] != iid.bounds.get(n)}


def held_out(task_cls: Any, placement: Mapping[str, float], *, strict: bool = False) -> bool:
    """Whether ``placement`` must never appear in the corpus: inside the grown OOD region, or
    (``strict``) with *any* OOD-defining parameter inside its grown OOD band (:func:`ood_bands`),
    whatever the other parameters (so not even the OOD marginals are seen)."""
    if strict:
        return any(lo <= placement[n] <= hi for n, (lo, hi) in ood_bands(task_cls).items())
    return holdout_region(task_cls).contains(placement)


def draw_placement(
    task: str, rng: np.random.Generator, *, strict: bool = False, max_draws: int = 10_000
) -> Placement:
    """One corpus placement of ``task``: uniform over its corpus region, held-out (``strict``:
    see :func:`held_out`) and overlapping draws rejected. Raises ``RuntimeError`` if
    ``max_draws`` draws were all rejected."""
    from unisteer.envs.registry import task_class

    cls, spec = task_class(task), CORPUS_REGIONS[task]
    for _ in range(max_draws):
        p = spec.region.sample(rng)
        if spec.valid(p) and not held_out(cls, p, strict=strict):
            return p
    raise RuntimeError(f"{task}: no admissible corpus placement in {max_draws} draws")


NEUTRAL = {"table_dz": 0.0, "object_scale": 1.0, "mass_scale": 1.0, "friction_scale": 1.0}
"""The demonstration conditions of each :data:`VARIANT_RANGES` field."""


def variant_ranges(task_cls: Any, *, away: bool) -> dict[str, tuple[float, float]]:
    """The variant ranges; with ``away`` each field is cut to the side of the demonstration
    conditions *opposite* the task's deployment shift (e.g. tables only lower, since the shift
    raises it; sizes only larger, since it shrinks the objects), so the deployment conditions are
    held out too. Fields the shift leaves unchanged keep their whole range."""
    if not away:
        return dict(VARIANT_RANGES)
    cfg = task_cls.default_config()
    deploy = cfg.shift.at(cfg.shift_scale)
    out = {}
    for name, (lo, hi) in VARIANT_RANGES.items():
        d, n = getattr(deploy, name), NEUTRAL[name]
        out[name] = (lo, n) if d > n else (n, hi) if d < n else (lo, hi)
    return out


@dataclass(frozen=True)
class CorpusConfig:
    """How much and how varied.

    Attributes:
        episodes_per_task: successful episodes kept per task.
        seed: seeds every draw (episode ``k`` of a task uses ``default_rng([seed, task index, k])``).
        perturb_prob: probability of a perturbed start (a recovery episode).
        perturb_steps: ``(low, high)`` steps of the perturbation, inclusive.
        variants: draw a random object / table variant per episode (else the demonstration
            conditions).
        strict: hold out the OOD bands of every OOD-defining parameter (:func:`held_out`) and
            draw the variants away from the deployment shift (:func:`variant_ranges`).
        max_attempts_factor: give up after ``factor * episodes_per_task`` attempts on a task.
        obs_mode: ``state`` (the state vectors only) or ``image`` (also both cameras, one
            ``(S, S, 3)`` uint8 frame each per recorded step, at the demonstration camera pose).
        image_size: S, in image mode.
    """

    episodes_per_task: int = 200
    seed: int = 0
    perturb_prob: float = 0.5
    perturb_steps: tuple[int, int] = (5, 25)
    variants: bool = True
    strict: bool = False
    max_attempts_factor: int = 4
    obs_mode: str = "state"
    image_size: int = 84

    def __post_init__(self) -> None:
        if self.obs_mode not in ("state", "image"):
            raise ValueError(f"obs_mode must be 'state' or 'image', got {self.obs_mode!r}")
        if self.episodes_per_task < 1 or self.max_attempts_factor < 1:
            raise ValueError("need episodes_per_task >= 1 and max_attempts_factor >= 1")
        if not 0.0 <= self.perturb_prob <= 1.0:
            raise ValueError(f"perturb_prob must be in [0, 1], got {self.perturb_prob}")
        lo, hi = self.perturb_steps
        if not 1 <= lo <= hi:
            raise ValueError(f"perturb_steps must be 1 <= low <= high, got {self.perturb_steps}")


@dataclass
class TaskCorpus:
    """The kept episodes of one task and what it took to get them."""

    task: str
    episodes: list[Episode]
    attempts: int
    seconds: float
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def success_rate(self) -> float:
        """Kept / attempted episodes."""
        return len(self.episodes) / max(1, self.attempts)


def _variant(rng: np.random.Generator, ranges: Mapping[str, tuple[float, float]]) -> ShiftSpec:
    return ShiftSpec(**{k: float(rng.uniform(lo, hi)) for k, (lo, hi) in ranges.items()})


def _style(rng: np.random.Generator) -> dict[str, float]:
    out = {k: float(rng.uniform(lo, hi)) for k, (lo, hi) in STYLE_RANGES.items() if k != "reaction_delay"}
    lo, hi = STYLE_RANGES["reaction_delay"]
    out["reaction_delay"] = int(rng.integers(int(lo), int(hi) + 1))
    return out


def _perturb(env: Any, rng: np.random.Generator, steps: int) -> dict[str, np.ndarray] | None:
    """Move the hand towards a random pose with a random opening for ``steps`` steps; returns the
    last observation, or None if that ended the episode."""
    goal = np.array([rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), env.table_top + rng.uniform(0.03, 0.25)])
    yaw, openness = rng.uniform(-1.5, 1.5), rng.uniform(0.2, 1.0)
    obs = None
    for _ in range(steps):
        action = np.array([*(goal + rng.normal(0, 0.005, 3)), 0.0, 0.0, yaw, openness])
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            return None
    return obs


def rollout_corpus_episode(task: str, rng: np.random.Generator, cfg: CorpusConfig) -> Episode:
    """One corpus episode of ``task`` drawn with ``rng`` (placement, variant, style, perturbation).

    The returned episode holds only the expert's steps (states before each action, actions; in
    image mode also both cameras' frames before each action; :func:`~unisteer.envs.demos.
    expert_episode`); ``meta`` records the placement, the variant, the style, the perturbation
    length and success.
    """
    from unisteer.envs.experts import make_expert
    from unisteer.envs.registry import task_class

    cls = task_class(task)
    placement = draw_placement(task, rng, strict=cfg.strict)
    variant = _variant(rng, variant_ranges(cls, away=cfg.strict)) if cfg.variants else ShiftSpec()
    style = _style(rng)
    config = dataclasses.replace(cls.default_config(), shift=variant, shift_scale=1.0)
    env = cls(config, obs_mode=cfg.obs_mode, shift=True, image_size=cfg.image_size)
    try:
        obs, _ = env.reset(seed=int(rng.integers(2**31)), options={"placement": placement})
        n_perturb = 0
        if rng.uniform() < cfg.perturb_prob:
            n_perturb = int(rng.integers(cfg.perturb_steps[0], cfg.perturb_steps[1] + 1))
            obs = _perturb(env, rng, n_perturb)
            if obs is None:
                raise RuntimeError("perturbation ended the episode")
        expert = make_expert(task, seed=int(rng.integers(2**31)), **style)
        episode = expert_episode(env, expert, obs)
    finally:
        env.close()
    episode.meta = {
        "placement": placement,
        "variant": dataclasses.asdict(variant),
        "style": style,
        "perturb_steps": n_perturb,
        "success": episode.meta["success"],
    }
    return episode


def generate_task_corpus(
    task: str, cfg: CorpusConfig, *, task_index: int = 0, progress: bool = True
) -> TaskCorpus:
    """``cfg.episodes_per_task`` successful corpus episodes of ``task``.

    Raises ``RuntimeError`` when more than ``max_attempts_factor * episodes_per_task`` attempts
    were needed (an expert that fails almost everywhere in the corpus region).
    """
    start = time.perf_counter()
    kept: list[Episode] = []
    attempts = 0
    limit = cfg.max_attempts_factor * cfg.episodes_per_task
    bar = tqdm(total=cfg.episodes_per_task, desc=f"corpus {task}", disable=not progress)
    while len(kept) < cfg.episodes_per_task:
        if attempts >= limit:
            have = f"{len(kept)}/{cfg.episodes_per_task}"
            raise RuntimeError(f"{task}: only {have} corpus episodes in {attempts} attempts")
        rng = np.random.default_rng([cfg.seed, task_index, attempts])
        attempts += 1
        try:
            ep = rollout_corpus_episode(task, rng, cfg)
        except RuntimeError:  # the perturbation ran out the clock: not an expert episode
            continue
        if ep.meta["success"]:
            kept.append(ep)
            bar.update(1)
    bar.close()
    return TaskCorpus(task, kept, attempts, time.perf_counter() - start)
