"""Fit a :class:`FlowMatchingPolicy` to (observation, action chunk) pairs.

Logged metrics (namespace ``pretrain/``; JSONL at ``log_dir/metrics.jsonl``, optionally TensorBoard):

* ``pretrain/loss``: the flow-matching loss of the step's batch (normalised action units squared).
* ``pretrain/grad_norm``: global gradient norm before clipping.
* ``pretrain/lr``: the learning rate used for the step.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from unisteer.policies._checks import ArrayLike, as_tensor, check_uint8_images
from unisteer.policies.modeling_flow_matching import FlowMatchingPolicy, count_parameters


@dataclass
class TrainResult:
    """What :func:`train_policy` did: per-step losses and the run's bookkeeping."""

    losses: list[float]
    """``pretrain/loss`` of every gradient step, in order."""
    grad_norms: list[float]
    """Gradient norm (before clipping) of every step."""
    num_grad_steps: int
    """Optimiser steps taken (equals ``len(losses)``)."""
    seconds: float
    """Wall time of the loop."""
    num_params: int
    """Trainable parameters of the policy."""
    normalizer_info: dict[str, int] = field(default_factory=dict)
    """Dims whose std was clamped when fitting the normalisers."""
    log_path: Path | None = None
    """The JSONL file written, if any."""

    def mean_loss(self, start: int, stop: int | None = None) -> float:
        """Mean loss over steps ``[start, stop)``."""
        window = self.losses[start:stop]
        return float(sum(window) / len(window))

    @property
    def initial_loss(self) -> float:
        """Mean loss over the first steps (10, or 10% of the run if shorter; at least one)."""
        return self.mean_loss(0, max(1, min(10, len(self.losses) // 10)))

    @property
    def final_loss(self) -> float:
        """Mean loss over the last 5% of steps (at least one)."""
        return self.mean_loss(-max(1, len(self.losses) // 20))


def _lr_at(step: int, steps: int, lr: float, warmup: int, min_ratio: float) -> float:
    """Linear warm-up to ``lr`` then cosine decay to ``min_ratio * lr`` at the last step."""
    if step < warmup:
        return lr * (step + 1) / warmup
    span = max(1, steps - warmup - 1)
    progress = min(1.0, (step - warmup) / span)
    return lr * (min_ratio + (1 - min_ratio) * 0.5 * (1 + math.cos(math.pi * progress)))


def _check_data(
    policy: FlowMatchingPolicy,
    states: ArrayLike,
    action_chunks: ArrayLike,
    images: dict[str, ArrayLike] | None,
) -> tuple[torch.Tensor, torch.Tensor, dict[str, torch.Tensor]]:
    c = policy.config
    s = as_tensor(states, "states", shape=(None, c.state_dim), dtype=policy.dtype)
    a = as_tensor(action_chunks, "action_chunks", shape=(None, c.horizon, c.action_dim), dtype=policy.dtype)
    if s.shape[0] != a.shape[0] or s.shape[0] == 0:
        raise ValueError(f"states ({s.shape[0]}) and action_chunks ({a.shape[0]}) need the same N >= 1")
    ims: dict[str, torch.Tensor] = {}
    if c.use_images:
        if images is None or sorted(images) != sorted(c.camera_names):
            got = None if images is None else sorted(images)
            raise ValueError(f"use_images=True needs images for cameras {list(c.camera_names)}, got {got}")
        ims = {
            k: check_uint8_images(images[k], f"images[{k!r}]", batch=s.shape[0], size=c.image_size)
            for k in c.camera_names
        }
    elif images is not None:
        raise ValueError("images were given but the policy was configured with use_images=False")
    return s, a, ims


def train_policy(
    policy: FlowMatchingPolicy,
    states: ArrayLike,
    action_chunks: ArrayLike,
    *,
    images: dict[str, ArrayLike] | None = None,
    task_ids: ArrayLike | None = None,
    steps: int | None = None,
    batch_size: int | None = None,
    lr: float | None = None,
    seed: int = 0,
    log_dir: str | Path | None = None,
    log_every: int = 10,
    tensorboard: bool = False,
    progress: bool = True,
    fit_normalizers: bool = True,
) -> TrainResult:
    """Fit ``policy`` in place by flow matching on ``(state[, images]) -> action chunk`` pairs.

    Args:
        states: ``(N, D)`` float, original units.
        action_chunks: ``(N, H, A)`` float, original units.
        images: with ``use_images``, ``{camera: (N, S, S, 3) uint8}`` for every camera name.
        task_ids: ``(N,)`` int task indices, required by an unbound generalist (``config.task_names``
            set, ``config.task`` None; ``states`` then padded to ``max(task_state_dims)``), whose
            state statistics are fitted per entry over the rows that have it.
        steps, batch_size, lr: default to the config's ``train_steps``, ``batch_size``, ``lr``.
        seed: seeds batches, noise and times (the global RNG is restored afterwards), so a run
            from the same initial weights is reproducible.
        log_dir: append ``pretrain/*`` metrics every ``log_every`` steps to ``log_dir/metrics.jsonl``
            (and to TensorBoard event files there with ``tensorboard=True``).

    Fits both normalisers on the data first (overwriting any earlier statistics; with
    ``fit_normalizers=False`` the existing statistics are kept, e.g. to fine-tune a pretrained
    policy), then runs AdamW with warm-up + cosine decay and gradient clipping. Leaves the policy
    in eval mode.
    """
    c = policy.config
    steps = c.train_steps if steps is None else steps
    batch_size = c.batch_size if batch_size is None else batch_size
    lr = c.lr if lr is None else lr
    if steps < 1 or batch_size < 1 or not lr > 0 or log_every < 1:
        raise ValueError(
            f"need steps, batch_size, log_every >= 1 and lr > 0; got {steps}, {batch_size}, {lr}"
        )
    s, a, ims = _check_data(policy, states, action_chunks, images)
    tids = _task_rows(policy, task_ids, s.shape[0])
    info = policy.fit_normalizers(s, a, task_ids=tids) if fit_normalizers else {}
    log_path, writer = _open_log(log_dir, tensorboard=tensorboard)
    opt = torch.optim.AdamW(policy.parameters(), lr=lr, weight_decay=c.weight_decay)
    clip = c.grad_clip_norm if c.grad_clip_norm > 0 else float("inf")
    losses: list[float] = []
    grad_norms: list[float] = []
    policy.train()
    start = time.perf_counter()
    with torch.random.fork_rng(devices=[]), open(log_path, "a") if log_path else _NullFile() as log:
        torch.manual_seed(seed)
        bar = tqdm(range(steps), desc="pretrain", disable=not progress, dynamic_ncols=True)
        for step in bar:
            cur_lr = _lr_at(step, steps, lr, c.warmup_steps, c.min_lr_ratio)
            for group in opt.param_groups:
                group["lr"] = cur_lr
            idx = torch.randint(s.shape[0], (batch_size,))
            obs = {"state": s[idx].to(policy.device), **{k: v[idx] for k, v in ims.items()}}
            if tids is not None:
                obs["task_id"] = tids[idx].to(policy.device)
            loss, gnorm = _step(policy, opt, obs, a[idx].to(policy.device), clip)
            losses.append(loss)
            grad_norms.append(gnorm)
            if step % log_every == 0 or step == steps - 1:
                _log_step(log, writer, step, {"pretrain/loss": loss, "pretrain/grad_norm": gnorm,
                                              "pretrain/lr": cur_lr})
                bar.set_postfix(loss=f"{loss:.4f}")
    if writer is not None:
        writer.close()
    policy.eval()
    return TrainResult(
        losses=losses,
        grad_norms=grad_norms,
        num_grad_steps=len(losses),
        seconds=time.perf_counter() - start,
        num_params=count_parameters(policy),
        normalizer_info=info,
        log_path=log_path,
    )


def _task_rows(policy: FlowMatchingPolicy, task_ids: ArrayLike | None, n: int) -> torch.Tensor | None:
    """``(N,)`` task indices of the rows (``None`` for a single-task policy); an unbound generalist
    needs them."""
    c = policy.config
    if task_ids is None and not (c.is_generalist and c.task is None):
        return None
    if task_ids is None:
        raise ValueError("an unbound generalist trains on several tasks: pass task_ids (N,)")
    return policy.task_ids(torch.as_tensor(np.asarray(task_ids)), n).cpu()


def _open_log(log_dir: str | Path | None, *, tensorboard: bool) -> tuple[Path | None, Any]:
    """``(log_dir/metrics.jsonl, TensorBoard writer or None)``; ``(None, None)`` without a log dir."""
    if log_dir is None:
        return None, None
    Path(log_dir).mkdir(parents=True, exist_ok=True)
    writer = None
    if tensorboard:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(str(log_dir))
    return Path(log_dir) / "metrics.jsonl", writer


def _step(policy: FlowMatchingPolicy, opt: torch.optim.Optimizer, obs: dict[str, torch.Tensor],
          actions: torch.Tensor, clip: float) -> tuple[float, float]:
    """One AdamW step on the flow-matching loss with gradient clipping: ``(loss, grad norm)``."""
    loss = policy.loss(obs, actions)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    gnorm = float(torch.nn.utils.clip_grad_norm_(policy.parameters(), clip))
    opt.step()
    return float(loss.detach()), gnorm


def _log_step(log: Any, writer: Any, step: int, metrics: dict[str, float]) -> None:
    log.write(json.dumps({"step": step, **metrics}) + "\n")
    if writer is not None:
        for key, value in metrics.items():
            writer.add_scalar(key, value, step)


class _NullFile:
    """Stands in for the JSONL file when no ``log_dir`` is given."""

    def __enter__(self) -> _NullFile:
        return self

    def __exit__(self, *_: Any) -> None:
        return None

    def write(self, _: str) -> int:
        return 0
