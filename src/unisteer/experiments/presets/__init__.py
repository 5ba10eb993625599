"""Named experiment presets, one small file each: ``quick`` (a reduced end-to-end check, under
30 minutes on 2 cores) and ``full`` (the reproduction, about 4 hours on 2 cores, resumable).

Each file is a :class:`~unisteer.experiments.config.PresetRecipe` (what that preset fixes that the
other does not) and its budget rule; :meth:`PresetRecipe.build` holds what every preset shares.
``get_preset(name, **params)`` calls the preset's ``make(**params)``; the parameters (seeds,
budgets, tasks...) are keyword arguments of ``make`` and ``PresetRecipe.build``, not code constants.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from unisteer.experiments.config import ExperimentPreset
from unisteer.experiments.presets import full, quick

PRESETS: dict[str, Callable[..., ExperimentPreset]] = {"quick": quick.make, "full": full.make}


def get_preset(name: str, **params: Any) -> ExperimentPreset:
    """The preset ``name`` built with ``params`` (see its ``make``).

    Raises:
        ValueError: unknown preset name (the message lists the known ones).
    """
    if name not in PRESETS:
        raise ValueError(f"unknown experiment preset {name!r}; known presets: {sorted(PRESETS)}")
    return PRESETS[name](**params)


__all__ = ["PRESETS", "get_preset"]
