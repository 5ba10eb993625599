"""A learning-free reference for Table 1: the base policy decoded from the zero noise.

Every noise actor is evaluated through its deterministic output ``b * tanh(mu(s))``, and an actor
whose mean stays near 0 executes ``G(s, 0)``, the decoder's central action, which for a flow policy
is often better than a random draw. The "initial" column (``z ~ N(0, I)``, the paper's initial
policy) therefore understates what an adapted actor gets without learning anything. This module
evaluates ``G(s, 0)`` on the same protocol so the tables can show how much of a gain is learning.

Results are cached as ``<out>/reference/<task>-<policy>.json`` (``{"id", "ood", "overall"}`` and
``counts: {split: [successes, trials]}``) and computed once per base policy; the evaluation is
deterministic (fixed trial seeds, jitter and actuation noise, fixed noise).

Runs made with the two-mode evaluation (:mod:`unisteer.adapt.evaluation`) already evaluate the base
policy at z = 0 (``eval/mode/...`` of their first record: Table 1's "Initial policy" in the
``mode`` column), so this cached reference matters only for older runs.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch

from unisteer.experiments.plan import Plan

REFERENCE_DIR = "reference"
SPLITS = ("id", "ood", "overall")


def _path(out: Path, task: str, policy_name: str) -> Path:
    return Path(out) / REFERENCE_DIR / f"{task}-{policy_name}.json"


def _base_policies(plan: Plan) -> dict[str, Any]:
    """``task -> PretrainSpec`` of Table 1's runs (one base policy per task in every preset)."""
    specs: dict[str, Any] = {}
    for cell in plan.cells_of(1):
        for run in cell.runs:
            specs.setdefault(run.task, run.config.pretrain_spec())
    return specs


def ensure_zero_noise_reference(plan: Plan, out: Path, runs_dir: Path, *, progress: bool = True) -> None:
    """Evaluate ``G(s, 0)`` for every task of Table 1 whose reference is not cached yet."""
    from unisteer.adapt.pretrain import pretrain
    from unisteer.adapt.steered import SteeredAgent, SteeredPolicy
    from unisteer.eval import evaluate
    from unisteer.policies import FlowMatchingPolicy

    for task, spec in _base_policies(plan).items():
        path = _path(out, task, spec.name)
        if path.exists():
            continue
        steered = SteeredPolicy(FlowMatchingPolicy.load(pretrain(spec, runs_dir=runs_dir, progress=progress)))
        zero = torch.zeros(1, *steered.noise_shape)
        report = evaluate(
            task, SteeredAgent(steered, lambda _obs, z=zero: z), progress=progress, policy_name="base, z = 0"
        )
        path.parent.mkdir(parents=True, exist_ok=True)
        counts = report.counts()
        path.write_text(json.dumps({**{s: getattr(report, s) for s in SPLITS}, "counts": counts}))


def zero_noise_reference(plan: Plan, out: Path) -> dict[str, dict[str, float | None]]:
    """The cached references: ``task -> {split: success}`` (tasks without one are left out)."""
    refs = {}
    for task, spec in _base_policies(plan).items():
        path = _path(out, task, spec.name)
        if path.exists():
            refs[task] = json.loads(path.read_text())
    return refs
