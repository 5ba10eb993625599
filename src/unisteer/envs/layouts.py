"""Initial placements: ID / OOD regions and the fixed evaluation trials (paper §5.1).

A *placement* is a flat mapping ``{name: float}`` of a task's layout parameters (e.g. object
``x``/``y`` in metres relative to the table centre, ``yaw`` in radians). Each task declares one
in-distribution :class:`Region` (where demonstrations are drawn) and one out-of-distribution region,
disjoint from it. An :class:`EvalProtocol` turns a task's regions into the fixed list of trials.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

Placement = dict[str, float]

ID = "id"
OOD = "ood"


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


@dataclass(frozen=True)
class Trial:
    """One evaluation trial: which split it counts for, its placement and its reset seed."""

    index: int
    split: str
    placement: Placement
    seed: int
    placement_index: int


@dataclass(frozen=True)
class EvalProtocol:
    """Fixed-placement protocol: ``n_id`` ID and ``n_ood`` OOD placements, each run ``repeats`` times.

    The placements are drawn once from ``placement_seed`` (fixed, so every method is evaluated on
    the same ten positions); trial ``k`` resets with seed ``seed + k``. With ``n_ood == 0`` and
    ``repeats == 1`` this is the "consecutive trials" protocol used for fold_towel: ``n_id`` trials,
    each with a fresh placement from the ID region, reported as Overall only.
    """

    n_id: int = 8
    n_ood: int = 2
    repeats: int = 2
    placement_seed: int = 20260
    report_splits: bool = True

    def __post_init__(self) -> None:
        if self.n_id < 0 or self.n_ood < 0 or self.n_id + self.n_ood == 0:
            raise ValueError("protocol needs at least one placement")
        if self.repeats < 1:
            raise ValueError("repeats must be >= 1")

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
        """All trials in execution order (each placement ``repeats`` times in a row)."""
        trials: list[Trial] = []
        for p_idx, (split, placement) in enumerate(self.placements(id_region, ood_region)):
            for _ in range(self.repeats):
                k = len(trials)
                trials.append(Trial(k, split, dict(placement), seed + k, p_idx))
        return trials


PLACEMENT_PROTOCOL = EvalProtocol()
CONSECUTIVE_PROTOCOL = EvalProtocol(n_id=20, n_ood=0, repeats=1, report_splits=False)
