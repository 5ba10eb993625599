"""Named :class:`~unisteer.rl.config.SACConfig` presets, one small file each.

``get_preset("cpu")`` / ``get_preset("paper")``; ``available_presets()`` lists the names.
"""

from __future__ import annotations

from collections.abc import Callable

from unisteer.rl.config import SACConfig
from unisteer.rl.presets import cpu, paper

_REGISTRY: dict[str, Callable[[], SACConfig]] = {
    "cpu": cpu.config,
    "paper": paper.config,
}


def available_presets() -> list[str]:
    """Sorted names accepted by :func:`get_preset`."""
    return sorted(_REGISTRY)


def get_preset(name: str, **overrides: object) -> SACConfig:
    """A fresh ``SACConfig`` for preset ``name`` with ``overrides`` applied (validated)."""
    if name not in _REGISTRY:
        raise KeyError(f"unknown SAC preset {name!r}; available: {available_presets()}")
    cfg = _REGISTRY[name]()
    return cfg.replace(**overrides) if overrides else cfg
