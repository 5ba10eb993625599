"""The 20-trial evaluation protocol (paper §5.1) and its report.

Position-based tasks: 10 fixed placements (8 ID, 2 OOD), each run twice; reported as ID (16
trials), OOD (4) and Overall (20). fold_towel: 20 consecutive trials, Overall only. ``n_trials``
(a multiple of 20) scales the repeats (fold_towel: the trials) with the same 80/20 split. Every
trial jitters its placement and runs with seeded actuation noise (:mod:`unisteer.envs.layouts`),
both from the trial's seed, so repeats differ and every agent meets the same perturbations. The
trials come from the task (``task_class(task).eval_trials(seed=...)``), so this loop has no
per-task code. Every success fraction is reported with its 95 % Wilson interval
(:mod:`unisteer.eval.intervals`).

A trial that a stop ends (a real scene: the episode's last ``info["interrupted"]`` names the stop,
:mod:`unisteer.robots.episodes`) did not measure the policy: it is run again, up to
:data:`MAX_RERUNS` times (a trial still interrupted then counts as a failure), and each
interrupted attempt is listed in the report (``interrupted``). A simulator never interrupts.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import gymnasium
import numpy as np
from tqdm import tqdm

from unisteer.envs import ID, OOD, execute_chunk, make, task_class
from unisteer.envs.base import GripperTaskEnv
from unisteer.envs.layouts import Trial
from unisteer.eval.intervals import format_interval, wilson

VIDEO_SIZE = 240
MAX_RERUNS = 3
"""Times a trial ended by a stop is run again before it counts as a failure."""


@runtime_checkable
class Agent(Protocol):
    """What :func:`evaluate` drives.

    ``reset(env)`` is called at the start of every episode; ``act_chunk(obs, env)`` returns the
    next ``(n, 7)`` actions, executed open loop (the expert returns a short chunk, a flow policy
    its 16-step chunk). ``env`` is passed for privileged agents (experts); learned policies should
    use ``obs`` only.
    """

    def reset(self, env: gymnasium.Env) -> None: ...

    def act_chunk(self, obs: dict[str, np.ndarray], env: gymnasium.Env) -> np.ndarray: ...


@dataclass
class TrialRecord:
    """Outcome of one trial."""

    index: int
    split: str
    placement_index: int
    placement: dict[str, float]
    seed: int
    success: bool
    steps: int
    seconds: float
    chunks: int
    n_clipped: int
    video: str | None = None


def _rate(records: list[TrialRecord]) -> float | None:
    return float(np.mean([r.success for r in records])) if records else None


@dataclass
class EvalReport:
    """All trial records plus ID / OOD / Overall success fractions (None for an empty split)."""

    task: str
    policy: str
    obs_mode: str
    shift: bool
    report_splits: bool
    trials: list[TrialRecord] = field(default_factory=list)
    interrupted: list[dict[str, Any]] = field(default_factory=list)
    """Attempts a stop ended and that were run again: ``{"trial": index, "stop": kind}``."""

    @property
    def id(self) -> float | None:
        return _rate([t for t in self.trials if t.split == ID]) if self.report_splits else None

    @property
    def ood(self) -> float | None:
        return _rate([t for t in self.trials if t.split == OOD]) if self.report_splits else None

    @property
    def overall(self) -> float | None:
        return _rate(self.trials)

    def split_counts(self) -> dict[str, tuple[int, int]]:
        """``split -> (successes, trials)`` for the splits this task reports."""
        groups = {"Overall": self.trials}
        if self.report_splits:
            groups = {
                "ID": [t for t in self.trials if t.split == ID],
                "OOD": [t for t in self.trials if t.split == OOD],
                **groups,
            }
        return {k: (sum(t.success for t in v), len(v)) for k, v in groups.items()}

    def counts(self) -> dict[str, tuple[int, int] | None]:
        """``{"id", "ood", "overall"} -> (successes, trials)``; None for a split not reported."""
        named = {"ID": "id", "OOD": "ood", "Overall": "overall"}
        out: dict[str, tuple[int, int] | None] = dict.fromkeys(named.values())
        for split, (ok, n) in self.split_counts().items():
            out[named[split]] = (ok, n) if n else None
        return out

    def to_dict(self) -> dict[str, Any]:
        """Fractions (``id`` / ``ood`` / ``overall``), ``counts`` ``[successes, trials]``, 95 %
        Wilson ``intervals`` ``[lo, hi]`` (None for a split not reported) and every trial."""
        counts = self.counts()
        return {
            "task": self.task,
            "policy": self.policy,
            "obs_mode": self.obs_mode,
            "shift": self.shift,
            "id": self.id,
            "ood": self.ood,
            "overall": self.overall,
            "counts": {k: None if c is None else list(c) for k, c in counts.items()},
            "intervals": {k: None if c is None else list(wilson(*c)) for k, c in counts.items()},
            "trials": [asdict(t) for t in self.trials],
            **({"interrupted": list(self.interrupted)} if self.interrupted else {}),
        }

    def to_json(self, **kwargs: Any) -> str:
        return json.dumps(self.to_dict(), **kwargs)

    def to_markdown(self) -> str:
        rows = [
            "| Task | Policy | Split | Success | 95% Wilson CI | Trials |",
            "|---|---|---|---:|---:|---:|",
        ]
        for split, (ok, n) in self.split_counts().items():
            ci = format_interval(ok, n) if n else "–"
            rows.append(
                f"| {self.task} | {self.policy} | {split} | {100 * ok / max(n, 1):.1f}% | {ci} | {ok}/{n} |"
            )
        return "\n".join(rows)


def evaluate(
    task: str,
    agent: Agent,
    *,
    obs_mode: str = "state",
    shift: bool = True,
    seed: int = 0,
    trials: list[Trial] | None = None,
    n_trials: int | None = None,
    video_dir: str | Path | None = None,
    progress: bool = True,
    policy_name: str = "agent",
    image_size: int = 84,
    env: Any | None = None,
    about: dict[str, Any] | None = None,
    **env_overrides: Any,
) -> EvalReport:
    """Run the task's evaluation protocol with ``agent``.

    Args:
        task: registered task name.
        agent: see :class:`Agent`.
        obs_mode: ``"state"`` or ``"image"``.
        shift: evaluate under the deployment shift (the paper's setting; default True).
        seed: trial ``k`` resets with ``seed + k`` (placements are fixed by the task).
        trials: override the protocol's trial list (e.g. a subset, or many random placements).
        n_trials: run this many protocol trials (a multiple of 20; None = 20); ignored with ``trials``.
        video_dir: if given, write one mp4 of the side camera per trial there.
        progress: show a progress bar.
        policy_name: label for the report.
        image_size: camera resolution in image mode.
        env: run the trials in this environment instead of a new simulator of the task (a real
            scene, ``unisteer.robots.SceneEnv``: the operator sets each trial's placement up and
            labels its success); it is not closed here, and ``shift``/``env_overrides`` do not apply.
        about: what the trials are, for a real scene's operator: each reset gets ``options["about"]``
            = ``about`` with the trial's ``trial`` (1-based) and ``trials``
            (:func:`unisteer.robots.episodes.describe_episode`).
        env_overrides: task config overrides passed to ``make`` (e.g. ``shift_scale=0.5``);
            ``action_noise`` defaults to the protocol's (pass 0 to evaluate without it).
    """
    cls = task_class(task)
    trials = trials if trials is not None else cls.eval_trials(seed=seed, n_trials=n_trials)
    env_overrides.setdefault("action_noise", cls.protocol.action_noise)
    own = env is None
    if own:
        env = make(task, obs_mode=obs_mode, shift=shift, image_size=image_size, **env_overrides)
    report = EvalReport(task, policy_name, obs_mode, shift, cls.protocol.report_splits)
    out = Path(video_dir) if video_dir is not None else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    try:
        for k, trial in enumerate(tqdm(trials, desc=f"eval {task}", disable=not progress)):
            told = {**about, "trial": k + 1, "trials": len(trials)} if about else None
            report.trials.append(_trial_with_reruns(env, agent, trial, out, told, report))
    finally:
        if own:
            env.close()
    return report


def _trial_with_reruns(env: Any, agent: Agent, trial: Trial, out: Path | None, told: dict[str, Any] | None,
                       report: EvalReport) -> TrialRecord:
    """One trial's record; a trial a robot stop ended is run again (up to :data:`MAX_RERUNS`
    times), each interruption noted in ``report.interrupted``."""
    record, stop = _run_trial(env, agent, trial, out, told)
    for _ in range(MAX_RERUNS):
        if stop is None:
            break
        report.interrupted.append({"trial": trial.index, "stop": stop})
        record, stop = _run_trial(env, agent, trial, out, told)
    return record


def _run_trial(env: GripperTaskEnv, agent: Agent, trial: Trial, video_dir: Path | None,
               about: dict[str, Any] | None = None) -> tuple[TrialRecord, str | None]:
    """One trial -> its record and the kind of the stop that ended it (None: it ran to its end)."""
    options = {"placement": trial.placement, **({"about": about} if about else {})}
    obs, _ = env.reset(seed=trial.seed, options=options)
    agent.reset(env)
    frames: list[np.ndarray] = []

    def grab(u: GripperTaskEnv) -> None:
        frames.append(u.render_camera("side", VIDEO_SIZE))

    on_step = grab if video_dir is not None else None
    if on_step is not None:
        grab(env)
    chunks, terminated, truncated, info = 0, False, False, {}
    while not (terminated or truncated):
        result = execute_chunk(env, agent.act_chunk(obs, env), on_step=on_step)
        obs, terminated, truncated, info = result.obs, result.terminated, result.truncated, result.info
        chunks += 1
    video = None
    if video_dir is not None:
        import imageio.v2 as imageio

        video = str(video_dir / f"{env.name}_trial{trial.index:02d}_{trial.split}.mp4")
        imageio.mimwrite(video, frames, fps=int(env.config.control_hz), macro_block_size=1)
    record = TrialRecord(
        index=trial.index,
        split=trial.split,
        placement_index=trial.placement_index,
        placement=dict(trial.placement),
        seed=trial.seed,
        success=bool(terminated),
        steps=env.step_count,
        seconds=env.step_count / env.config.control_hz,
        chunks=chunks,
        n_clipped=int(info.get("n_clipped", 0)),
        video=video,
    )
    stop = None if terminated else info.get("interrupted")  # a success at the stop's step stands
    return record, None if stop is None else str(stop)
