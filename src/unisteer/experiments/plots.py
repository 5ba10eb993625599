"""Figure 3 as PNG files (matplotlib, Agg backend).

(a) ``figure3a_composition.png``: trajectory composition per adaptation round — mean model-only,
mixed and pure-human episodes per round over tasks and seeds, one panel per method.
(b) ``figure3b_success.png``: average Overall success over env steps and over adaptation
wall-clock time (``train_seconds``: wall time minus evaluation), mean over tasks, shaded +- one
std over seeds.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from unisteer.experiments.aggregate import COMPOSITION, RunResult, average_curve, composition_per_round  # noqa: E402

METHOD_NAMES = {
    "unisteer": "UniSteer",
    "dsrl": "DSRL",
    "dagger": "DAgger",
    "initial": "Initial policy",
    "zero_noise": "Base, z = 0 (no learning)",
}
KIND_COLORS = {"model_only": "#4C72B0", "mixed": "#DD8452", "pure_human": "#C44E52"}
METHOD_COLORS = {"unisteer": "#2CA02C", "dsrl": "#1F77B4", "dagger": "#D62728"}


def plot_composition(
    by_method: dict[str, Sequence[RunResult]], path: Path
) -> dict[str, dict[str, list[float]]]:
    """Write Figure 3a; returns the plotted numbers ``{method: {kind: [per round]}}``."""
    data = {m: composition_per_round(runs) for m, runs in by_method.items() if runs}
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
        ax.set_title(METHOD_NAMES.get(method, method))
        ax.set_xlabel("adaptation round")
        ax.set_xticks(rounds)
    axes[0][0].set_ylabel("episodes per round (mean)")
    axes[0][0].legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return data


def plot_success_curves(
    by_method: dict[str, dict[str, Sequence[RunResult]]], path: Path, *, points: int = 200
) -> dict[str, dict[str, dict[str, list[float]]]]:
    """Write Figure 3b from ``{method: {task: runs}}``; returns the plotted curves
    ``{x_key: {method: {"x", "mean", "std", "n_seeds"}}}``."""
    panels = (
        ("env_steps", "env steps (30 Hz)"),
        ("train_seconds", "adaptation wall-clock (s, evaluation excluded)"),
    )
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), sharey=True)
    out: dict[str, dict[str, dict[str, list[float]]]] = {}
    for ax, (x_key, label) in zip(axes, panels, strict=True):
        out[x_key] = {}
        xmax = max(
            (
                e[x_key]
                for per_task in by_method.values()
                for runs in per_task.values()
                for r in runs
                for e in r.evals
            ),
            default=1.0,
        )
        grid = np.linspace(0.0, max(xmax, 1e-9), points)
        for method, per_task in by_method.items():
            if not per_task or not all(per_task.values()):
                continue
            mean, std, n = average_curve(per_task, x_key, grid)
            if n == 0:
                continue
            color = METHOD_COLORS.get(method)
            ax.plot(grid, 100 * mean, color=color, label=f"{METHOD_NAMES.get(method, method)} (n={n})")
            ax.fill_between(grid, 100 * (mean - std), 100 * (mean + std), color=color, alpha=0.2, linewidth=0)
            out[x_key][method] = {
                "x": grid.tolist(),
                "mean": mean.tolist(),
                "std": std.tolist(),
                "n_seeds": n,
            }
        ax.set_xlabel(label)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("average Overall success (%)")
    axes[0].set_ylim(-2, 102)
    axes[0].legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return out
