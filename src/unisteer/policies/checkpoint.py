"""Policy checkpoints: ``model.safetensors`` (every parameter and buffer) + ``config.json``.

The safetensors metadata repeats the config and a ``kind`` tag, so a ``config.json`` edited or
swapped after saving is caught as a mismatch instead of silently building the wrong network.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file, save_file
from torch import nn

WEIGHTS_NAME = "model.safetensors"
CONFIG_NAME = "config.json"
FORMAT_VERSION = 1


def save(directory: str | Path, state: dict[str, torch.Tensor], config: dict[str, Any], *, kind: str) -> Path:
    """Write ``state`` and ``config`` under ``directory`` (created if needed); returns the directory."""
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    doc = {"kind": kind, "format_version": FORMAT_VERSION, "config": config}
    text = json.dumps(doc, indent=2, sort_keys=True)
    tensors = {k: v.detach().contiguous().cpu() for k, v in state.items()}
    save_file(tensors, str(out / WEIGHTS_NAME), metadata={"unisteer": json.dumps(doc, sort_keys=True)})
    (out / CONFIG_NAME).write_text(text + "\n")
    return out


def load(
    directory: str | Path, *, kind: str, map_location: str | torch.device = "cpu"
) -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
    """Read ``(config dict, state dict)``; raises ``FileNotFoundError`` / ``ValueError`` with the path."""
    path = Path(directory)
    if not path.is_dir():
        raise FileNotFoundError(f"policy checkpoint directory {path} does not exist")
    for name in (WEIGHTS_NAME, CONFIG_NAME):
        if not (path / name).is_file():
            raise FileNotFoundError(f"{path} has no {name}; is it a checkpoint written by policy.save()?")
    try:
        doc = json.loads((path / CONFIG_NAME).read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{path / CONFIG_NAME} is not valid JSON: {err}") from err
    if not isinstance(doc, dict) or doc.get("kind") != kind or "config" not in doc:
        raise ValueError(f"{path / CONFIG_NAME} is not a {kind!r} policy config")
    if doc.get("format_version") != FORMAT_VERSION:
        raise ValueError(f"{path}: format_version {doc.get('format_version')} != {FORMAT_VERSION}")
    try:
        with safe_open(str(path / WEIGHTS_NAME), framework="pt") as f:
            meta = f.metadata() or {}
        state = load_file(str(path / WEIGHTS_NAME), device=str(map_location))
    except (SafetensorError, OSError) as err:
        raise ValueError(f"{path / WEIGHTS_NAME} is not a readable safetensors file: {err}") from err
    saved = meta.get("unisteer")
    if saved is None or json.loads(saved).get("config") != doc["config"]:
        raise ValueError(
            f"{path}: config.json does not match the config stored with the weights "
            "(edited or swapped after saving?)"
        )
    return doc["config"], state


def load_state_strict(module: nn.Module, state: dict[str, torch.Tensor], directory: str | Path) -> None:
    """``load_state_dict(strict=True)`` with shape/key mismatches reported as ``ValueError``."""
    own = module.state_dict()
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    shapes = [
        f"{k}: {tuple(state[k].shape)} vs {tuple(v.shape)}"
        for k, v in own.items()
        if k in state and state[k].shape != v.shape
    ]
    if missing or unexpected or shapes:
        raise ValueError(
            f"{directory}: weights do not match the config (missing {missing[:5]}, "
            f"unexpected {unexpected[:5]}, shape mismatches {shapes[:5]})"
        )
    module.load_state_dict(state, strict=True)
