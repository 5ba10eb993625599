"""Initial placements: ID / OOD regions and the fixed evaluation trials (paper §5.1).

A *placement* is a flat mapping ``{name: float}`` of a task's layout parameters (e.g. object
``x``/``y`` in metres relative to the table centre, ``yaw`` in radians). Each task declares one
in-distribution :class:`Region` (where demonstrations are drawn) and one out-of-distribution region,
disjoint from it. An :class:`EvalProtocol` turns a task's regions into the fixed list of trials.

Every trial differs: trial ``k`` (reset seed ``seed + k``) jitters its cell's nominal placement by a
small seeded offset (:func:`jitter_placement`: at most ``jitter_m`` metres on each position
parameter, ``jitter_rad`` on each ``*yaw`` angle, clamped into the split's region; discrete choices
unchanged), and the environment adds seeded per-step noise (``action_noise`` m) to the executed
position target (``TaskConfig.action_noise``, drawn from the env's RNG seeded by the reset seed).
Both depend on the trial seed alone, so every method meets the same perturbations.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace

import numpy as np

Placement = dict[str, float]

ID = "id"
OOD = "ood"

TRIAL_BLOCK = 20
"""Evaluation trial counts are multiples of this (the paper's 20 trials, 80 % ID / 20 % OOD)."""


def check_trials(n: int) -> int:
    """``n`` if it is a positive multiple of :data:`TRIAL_BLOCK`, else ``ValueError`` (one line)."""
    if isinstance(n, bool) or int(n) != n or n < TRIAL_BLOCK or n % TRIAL_BLOCK:
        raise ValueError(f"trials must be a positive multiple of {TRIAL_BLOCK} (20, 40, ...), got {n}")
    return int(n)


@dataclass(frozen=True)
class Region:
    """A box of continuous parameters plus optional discrete choices.

    Attributes:
        bounds: ``name -> (low, high)``; sampled uniformly.
        choices: ``name -> (v0, v1, ...)``; sampled uniformly among the values.
    """

    bounds: Mapping[str, tuple[float, float]]
    choices: Mapping[str, tuple[float, ...]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name, (lo, hi) in self.bounds.items():
            if not lo <= hi:
                raise ValueError(f"region bound {name!r}: low {lo} > high {hi}")
        for name, values in self.choices.items():
            if not values:
                raise ValueError(f"region choice {name!r} has no values")
            if name in self.bounds:
                raise ValueError(f"{name!r} is both a bound and a choice")

    @property
    def names(self) -> tuple[str, ...]:
        """All parameter names, bounds first."""
        return tuple(self.bounds) + tuple(self.choices)

    def sample(self, rng: np.random.Generator) -> Placement:
        """Draw one placement (floats) with ``rng``."""
        out: Placement = {name: float(rng.uniform(lo, hi)) for name, (lo, hi) in self.bounds.items()}
        for name, values in self.choices.items():
            out[name] = float(values[int(rng.integers(len(values)))])
        return out

    def contains(self, placement: Mapping[str, float], *, tol: float = 1e-9) -> bool:
        """Whether ``placement`` lies inside the region."""
        for name, (lo, hi) in self.bounds.items():
            if not lo - tol <= placement[name] <= hi + tol:
                return False
        return all(
            any(abs(placement[name] - v) <= tol for v in values) for name, values in self.choices.items()
        )

    def clamp(self, placement: Mapping[str, float]) -> Placement:
        """``placement`` with every bounded parameter clipped into its ``(low, high)``."""
        out = {k: float(v) for k, v in placement.items()}
        for name, (lo, hi) in self.bounds.items():
            out[name] = min(max(out[name], lo), hi)
        return out


def is_angle(name: str) -> bool:
    """Layout parameters named ``*yaw`` are angles (rad); every other bounded one is metres."""
    return name.endswith("yaw")


def jitter_placement(
    placement: Mapping[str, float],
    region: Region,
    rng: np.random.Generator,
    *,
    jitter_m: float,
    jitter_rad: float,
) -> Placement:
    """A seeded perturbation of ``placement`` inside ``region``.

    Each bounded parameter moves by ``U(-jitter_rad, jitter_rad)`` (``*yaw`` angles, rad) or
    ``U(-jitter_m, jitter_m)`` (positions, m), then is clamped into the region's bounds, so the
    result is always inside ``region``; discrete choices (e.g. pick_spoon's ``tilt``) are kept.
    Draws happen in the region's parameter order, one per bounded parameter.
    """
    if jitter_m < 0 or jitter_rad < 0:
        raise ValueError(f"jitter must be >= 0, got jitter_m={jitter_m}, jitter_rad={jitter_rad}")
    out = {k: float(v) for k, v in placement.items()}
    for name in region.bounds:
        half = jitter_rad if is_angle(name) else jitter_m
        out[name] += float(rng.uniform(-half, half))
    return region.clamp(out)


@dataclass(frozen=True)
class Trial:
    """One evaluation trial: its split, its (jittered) placement, its reset seed, and which of the
    protocol's fixed cells it perturbs (``placement_index``; ``nominal`` is that cell's placement)."""

    index: int
    split: str
    placement: Placement
    seed: int
    placement_index: int
    nominal: Placement = field(default_factory=dict)


@dataclass(frozen=True)
class EvalProtocol:
    """Fixed-placement protocol: ``n_id`` ID and ``n_ood`` OOD placements, each run ``repeats`` times.

    The placements are drawn once from ``placement_seed`` (fixed, so every method is evaluated on
    the same ten cells); trial ``k`` resets with seed ``seed + k`` and perturbs its cell with a
    jitter drawn from that seed (module docstring). With ``n_ood == 0`` and ``repeats == 1`` this is
    the "consecutive trials" protocol used for fold_towel: ``n_id`` trials, each with a fresh
    placement from the ID region, reported as Overall only.

    Attributes:
        jitter_m: largest position offset of a trial from its cell (m, per parameter).
        jitter_rad: largest ``*yaw`` offset of a trial from its cell (rad).
        action_noise: std (m) of the per-step Gaussian noise on the executed position target that
            :func:`unisteer.eval.evaluate` sets (``TaskConfig.action_noise``).
    """

    n_id: int = 8
    n_ood: int = 2
    repeats: int = 2
    placement_seed: int = 20260
    report_splits: bool = True
    jitter_m: float = 0.003
    jitter_rad: float = 0.05
    action_noise: float = 0.0005

    def __post_init__(self) -> None:
        if self.n_id < 0 or self.n_ood < 0 or self.n_id + self.n_ood == 0:
            raise ValueError("protocol needs at least one placement")
        if self.repeats < 1:
            raise ValueError("repeats must be >= 1")
        if min(self.jitter_m, self.jitter_rad, self.action_noise) < 0:
            raise ValueError("jitter_m, jitter_rad and action_noise must be >= 0")

    def with_trials(self, n: int) -> EvalProtocol:
        """This protocol scaled to ``n`` trials (a positive multiple of its own count): more
        repeats of the same placements, or, for the consecutive protocol, more trials."""
        if isinstance(n, bool) or int(n) != n or n < 1 or n % self.n_trials:
            raise ValueError(f"trials must be a positive multiple of {self.n_trials}, got {n}")
        factor = int(n) // self.n_trials
        if self.n_ood == 0 and self.repeats == 1:
            return replace(self, n_id=self.n_id * factor)
        return replace(self, repeats=self.repeats * factor)

    @property
    def n_trials(self) -> int:
        """Total number of trials."""
        return (self.n_id + self.n_ood) * self.repeats

    def placements(self, id_region: Region, ood_region: Region) -> list[tuple[str, Placement]]:
        """The fixed ``(split, placement)`` list: ID ones first, then OOD."""
        rng = np.random.default_rng(self.placement_seed)
        out = [(ID, id_region.sample(rng)) for _ in range(self.n_id)]
        out += [(OOD, ood_region.sample(rng)) for _ in range(self.n_ood)]
        return out

    def trials(self, id_region: Region, ood_region: Region, *, seed: int = 0) -> list[Trial]:
        """All trials in execution order (each placement ``repeats`` times in a row), each with its
        own jitter drawn from ``(placement_seed, seed + k)``."""
        regions = {ID: id_region, OOD: ood_region}
        trials: list[Trial] = []
        for p_idx, (split, placement) in enumerate(self.placements(id_region, ood_region)):
            for _ in range(self.repeats):
                k = len(trials)
                rng = np.random.default_rng([self.placement_seed, seed + k])
                jittered = jitter_placement(
                    placement, regions[split], rng, jitter_m=self.jitter_m, jitter_rad=self.jitter_rad
                )
                trials.append(Trial(k, split, jittered, seed + k, p_idx, dict(placement)))
        return trials


PLACEMENT_PROTOCOL = EvalProtocol()
CONSECUTIVE_PROTOCOL = EvalProtocol(n_id=20, n_ood=0, repeats=1, report_splits=False)
