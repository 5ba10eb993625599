"""Figure 3 as PNG files (matplotlib, Agg backend).

(a) ``figure3a_composition.png``: trajectory composition per adaptation round — mean model-only,
mixed and pure-human episodes per round over tasks and seeds, one panel per method, titled with the
method's human effort (control steps and takeovers per round, mean over its rounds).
(b) ``figure3b_success.png``: average Overall success (the headline mode) over env steps and over
adaptation wall-clock time (``train_seconds``: wall time minus evaluation), mean over tasks and
seeds; the band is the 95 % Wilson interval of the Overall trials in force at each point, pooled
over tasks and seeds. The legend gives each method's human control steps and takeovers per run.
A method without a human (DSRL) has no curve over human control steps: the panel names it.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from unisteer.experiments.aggregate import (  # noqa: E402
    COMPOSITION,
    HUMAN_STEPS_X,
    RunResult,
    average_curve,
    composition_per_round,
    eval_x,
    human_effort,
    pooled_interval,
    time_to_level,
)
from unisteer.experiments.config import STEPS_PER_ROBOT_MINUTE  # noqa: E402

TIME_TO_80_READINGS: dict[str, tuple[int, str]] = {
    "time_to_80": (1, "each evaluation"),
    "time_to_80_last3": (3, "last-3 mean"),
}
"""Each curve's times to 80 %: ``key -> (window of success_curve, the table's name for it)``."""

METHOD_NAMES = {
    "unisteer": "UniSteer",
    "dsrl": "DSRL",
    "dagger": "DAgger",
    "hg_dagger": "HG-DAgger",
    "initial": "Initial policy",
    "zero_noise": "Base, z = 0 (no learning)",
}
KIND_COLORS = {"model_only": "#4C72B0", "mixed": "#DD8452", "pure_human": "#C44E52"}
METHOD_COLORS = {"unisteer": "#2CA02C", "dsrl": "#1F77B4", "dagger": "#D62728", "hg_dagger": "#9467BD"}


def plot_composition(
    by_method: dict[str, Sequence[RunResult]], path: Path
) -> dict[str, dict[str, list[float]]]:
    """Write Figure 3a; returns the plotted numbers ``{method: {kind: [per round]}}``."""
    data: dict[str, Any] = {m: composition_per_round(runs) for m, runs in by_method.items() if runs}
    effort = {m: effort_per_round(by_method[m]) for m in data}
    fig, axes = plt.subplots(
        1, max(1, len(data)), figsize=(4.2 * max(1, len(data)), 3.4), sharey=True, squeeze=False
    )
    for ax, (method, comp) in zip(axes[0], data.items(), strict=False):
        rounds = np.arange(1, len(comp["model_only"]) + 1)
        bottom = np.zeros(len(rounds))
        for kind in COMPOSITION:
            vals = np.asarray(comp[kind])
            ax.bar(rounds, vals, bottom=bottom, color=KIND_COLORS[kind], label=kind.replace("_", " "))
            bottom += vals
        ax.set_title(
            f"{METHOD_NAMES.get(method, method)}\n{_effort_text(effort[method], 'round')}", fontsize=9
        )
        ax.set_xlabel("adaptation round")
        ax.set_xticks(rounds)
    axes[0][0].set_ylabel("episodes per round (mean)")
    axes[0][0].legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return data


def effort_per_round(runs: Sequence[RunResult]) -> dict[str, float | None]:
    """Mean over every round of ``runs`` of human control steps and takeovers (None if unlogged)."""
    recs = [r for run in runs for r in run.rounds]
    out: dict[str, float | None] = {}
    for name, key in (("human_steps", "human/steps"), ("interventions", "human/interventions")):
        values = [r.get(key) for r in recs]
        out[name] = None if not values or None in values else float(np.mean(values))
    return out


def effort_per_run(runs: Sequence[RunResult]) -> dict[str, float | None]:
    """Mean over ``runs`` of each run's total human control steps and takeovers."""
    per = [human_effort(r) for r in runs]
    out: dict[str, float | None] = {}
    for name in ("human_steps", "interventions"):
        values = [p[name] for p in per]
        out[name] = None if not values or None in values else float(np.mean(values))
    return out


def _effort_text(e: dict[str, float | None], unit: str) -> str:
    if e["human_steps"] is None or e["interventions"] is None:
        return "human effort not logged"
    return f"human {e['human_steps']:.0f} steps, {e['interventions']:.1f} takeovers / {unit}"


def _robot_minutes(steps: np.ndarray) -> np.ndarray:
    return steps / STEPS_PER_ROBOT_MINUTE


def _env_steps(minutes: np.ndarray) -> np.ndarray:
    return minutes * STEPS_PER_ROBOT_MINUTE


def plot_success_curves(
    by_method: dict[str, dict[str, Sequence[RunResult]]], path: Path, *, points: int = 200
) -> dict[str, dict[str, dict[str, list[float]]]]:
    """Write Figure 3b from ``{method: {task: runs}}``; returns the plotted curves
    ``{x_key: {method: {"x", "mean", "std", "lo", "hi", "n_seeds", "human_per_run"}}}`` (``lo`` /
    ``hi``: the pooled 95 % Wilson band)."""
    panels = (
        ("env_steps", "env steps (30 Hz; 1 800 = one robot minute)"),
        (HUMAN_STEPS_X, "human control steps (cumulative)"),
        ("train_seconds", "adaptation wall-clock (s, evaluation excluded)"),
    )
    fig, axes = plt.subplots(1, len(panels), figsize=(15, 3.6), sharey=True)
    out: dict[str, dict[str, dict[str, list[float]]]] = {}
    for ax, (x_key, label) in zip(axes, panels, strict=True):
        out[x_key] = {}
        xmax = max(
            (
                float(eval_x(r, x_key).max())
                for per_task in by_method.values()
                for runs in per_task.values()
                for r in runs
                if r.evals
            ),
            default=1.0,
        )
        grid = np.linspace(0.0, max(xmax, 1e-9), points)
        no_human = []
        for method, per_task in by_method.items():
            if not per_task or not all(per_task.values()):
                continue
            runs = [r for rs in per_task.values() for r in rs]
            if x_key == HUMAN_STEPS_X and not any(eval_x(r, x_key).any() for r in runs):
                no_human.append(METHOD_NAMES.get(method, method))  # every point at x = 0: no curve
                continue
            mean, std, n = average_curve(per_task, x_key, grid)
            if n == 0:
                continue
            lo, hi = pooled_interval(per_task, x_key, grid)
            effort = effort_per_run(runs)
            color = METHOD_COLORS.get(method)
            legend = f"{METHOD_NAMES.get(method, method)} (n={n}; {_effort_text(effort, 'run')})"
            ax.plot(grid, 100 * mean, color=color, label=legend)
            ax.fill_between(grid, 100 * lo, 100 * hi, color=color, alpha=0.2, linewidth=0)
            out[x_key][method] = {
                "x": grid.tolist(),
                "mean": mean.tolist(),
                "std": std.tolist(),
                "lo": lo.tolist(),
                "hi": hi.tolist(),
                "n_seeds": n,
                "human_per_run": effort,
                **{key: time_to_level(per_task, x_key, 0.8, window=window)
                   for key, (window, _) in TIME_TO_80_READINGS.items()},
            }
        if no_human:
            ax.text(0.98, 0.02, "no human: " + ", ".join(no_human), transform=ax.transAxes,
                    ha="right", va="bottom", fontsize=8)
        ax.set_xlabel(label)
        if x_key == "env_steps":
            minutes = ax.secondary_xaxis("top", functions=(_robot_minutes, _env_steps))
            minutes.set_xlabel("robot minutes", fontsize=8)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("Overall success (%; 95% Wilson band)")
    axes[0].set_ylim(-2, 102)
    axes[0].legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return out
