"""Pretraining the frozen base policy ("the pretrained VLA") on a task's demonstrations.

The paper warms pi0 up on 30 demonstrations per task. Here the built-in
:class:`~unisteer.policies.FlowMatchingPolicy` is fitted to the task's scripted-expert
demonstrations, recorded under the demonstration conditions (no deployment shift) from the ID
region, and saved as a checkpoint. Everything is cached under ``runs/``: the demo store is
appended to when it holds fewer episodes than asked for, and a finished checkpoint is reused.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

from unisteer.policies import FlowMatchingPolicy, presets, train_policy


@dataclass(frozen=True)
class PretrainSpec:
    """What the base policy is trained on; it names the checkpoint directory."""

    task: str
    n_demos: int = 30
    preset: str = "cpu"
    seed: int = 0
    steps: int | None = None  # None: the preset's train_steps
    demo_noise: float = 0.0  # the demonstrator's position noise std (m)
    demo_speed_jitter: float = 0.0  # per-episode demonstrator speed factor 1 + U(-j, j)

    def __post_init__(self) -> None:
        if self.n_demos < 1:
            raise ValueError(f"n_demos must be >= 1, got {self.n_demos}")
        if self.steps is not None and self.steps < 1:
            raise ValueError(f"steps must be >= 1, got {self.steps}")
        if self.demo_noise < 0 or not 0 <= self.demo_speed_jitter < 1:
            raise ValueError("need demo_noise >= 0 and 0 <= demo_speed_jitter < 1")

    @property
    def demo_style(self) -> str:
        """Names the demonstration recipe ('' for the clean scripted expert)."""
        if self.demo_noise == 0 and self.demo_speed_jitter == 0:
            return ""
        return f"-noise{self.demo_noise:g}-speed{self.demo_speed_jitter:g}"

    @property
    def name(self) -> str:
        steps = "" if self.steps is None else f"-s{self.steps}"
        return f"{self.task}{self.demo_style}-{self.preset}-n{self.n_demos}-seed{self.seed}{steps}"


def demos_dir(runs_dir: Path, task: str, style: str = "") -> Path:
    """Where a task's demonstrations of one recipe live (shared by every pretraining using them)."""
    return Path(runs_dir) / "demos" / f"{task}{style}"


def checkpoint_dir(runs_dir: Path, spec: PretrainSpec) -> Path:
    return Path(runs_dir) / "policies" / spec.name


def ensure_demos(spec: PretrainSpec, runs_dir: Path, *, progress: bool = True):
    """The first ``spec.n_demos`` episodes of the recipe's demo store, recording missing ones."""
    from unisteer.envs.demos import DemoStore, load_episodes, record_demos

    root = demos_dir(runs_dir, spec.task, spec.demo_style)
    have = len(DemoStore(root).episodes) if (root / "manifest.json").exists() else 0
    if have < spec.n_demos:
        kwargs = {"action_noise": spec.demo_noise} if spec.demo_noise else None
        record_demos(
            spec.task,
            spec.n_demos - have,
            root,
            seed=0,
            progress=progress,
            expert_kwargs=kwargs,
            speed_jitter=spec.demo_speed_jitter,
        )
    return load_episodes(root)[: spec.n_demos]


def pretrain(
    spec: PretrainSpec, *, runs_dir: Path = Path("runs"), force: bool = False, progress: bool = True
) -> Path:
    """Fit (or reuse) the base policy of ``spec``; returns its checkpoint directory.

    The directory holds ``model.safetensors`` + ``config.json`` (the policy) and ``pretrain.json``
    (the spec, the demonstrations used, and the initial / final training loss).
    """
    from unisteer.envs.demos import chunk_dataset

    out = checkpoint_dir(runs_dir, spec)
    if not force and (out / "pretrain.json").exists():
        try:
            cached = FlowMatchingPolicy.load(out)
            wanted = presets.get(spec.preset, state_dim=cached.config.state_dim).to_dict()
            # Compare the file itself: a field added since it was written must also retrain.
            if json.loads((out / "config.json").read_text()).get("config") == wanted:
                return out
            print(f"note: retraining {out} (its config differs from the current {spec.preset!r} preset)")
        except ValueError as err:  # written by an older version: retrain
            print(f"note: retraining {out} ({err})")
    episodes = ensure_demos(spec, runs_dir, progress=progress)
    horizon = presets.get(spec.preset, state_dim=1).horizon
    states, chunks = chunk_dataset(episodes, horizon=horizon)
    policy = FlowMatchingPolicy(presets.get(spec.preset, state_dim=states.shape[1]), seed=spec.seed)
    result = train_policy(
        policy, states, chunks, steps=spec.steps, seed=spec.seed, log_dir=out, progress=progress
    )
    policy.save(out)
    meta = {
        "spec": asdict(spec),
        "demos": str(demos_dir(runs_dir, spec.task, spec.demo_style)),
        "episodes": len(episodes),
        "pairs": int(states.shape[0]),
        "initial_loss": result.initial_loss,
        "final_loss": result.final_loss,
        "grad_steps": result.num_grad_steps,
        "seconds": result.seconds,
    }
    (out / "pretrain.json").write_text(json.dumps(meta, indent=2))
    return out
