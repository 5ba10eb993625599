"""Calibrate each task's deployment shift against the pretrained base policy (issue 3, paper §5.1).

For every task and every ``shift_scale`` on a grid, this measures

* the **base policy** — the built-in flow-matching policy pretrained on 30 expert demonstrations
  (recorded without the shift, from the ID region), driven with ``z ~ N(0, I)`` — on the task's
  20-trial protocol (ID / OOD / Overall), for several pretraining seeds; plus its success on
  ``--ood-extra`` additional random placements from the OOD region (the protocol's 2 OOD
  placements are a small sample; this checks that the whole region, not just two points, is
  out of the base policy's reach);
* the **scripted expert** (closed loop, no imperfection) on the same protocol at the same scale,
  plus ``--expert-extra`` random placements per split, so that a chosen scale is one the task
  stays solvable at (target >= 95 % on every split).

Target (paper): base policy 10-35 % Overall on average over seeds, 0 % OOD; the task's default
``shift_scale`` (its config) is marked in the table.

Usage:
    OMP_NUM_THREADS=1 python benchmarks/calibrate_shift.py \
        --json docs/results/shift_calibration.json --md docs/results/shift_calibration.md
    # a subset, merged later with --merge:
    OMP_NUM_THREADS=1 python benchmarks/calibrate_shift.py --tasks pick_spoon --json /tmp/a.json
    python benchmarks/calibrate_shift.py --merge /tmp/a.json /tmp/b.json --json out.json --md out.md
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MUJOCO_GL", "egl")

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from unisteer.adapt.config import AdaptConfig  # noqa: E402
from unisteer.adapt.pretrain import PretrainSpec, pretrain  # noqa: E402
from unisteer.adapt.steered import SteeredAgent, SteeredPolicy  # noqa: E402
from unisteer.envs import ID, OOD, TASKS, task_class  # noqa: E402
from unisteer.envs.layouts import Trial  # noqa: E402
from unisteer.eval import ExpertAgent, evaluate  # noqa: E402
from unisteer.policies import FlowMatchingPolicy  # noqa: E402

EXTRA_PLACEMENT_SEED = 777  # random extra placements (disjoint from the protocol's seed 20260)
SPLITS = ("id", "ood", "overall")


def extra_trials(task: str, split: str, n: int) -> list[Trial]:
    """``n`` random placements from ``split``'s region, one trial each (reset seed = index)."""
    region = task_class(task).region(split)
    rng = np.random.default_rng(EXTRA_PLACEMENT_SEED)
    return [Trial(k, split, region.sample(rng), k, k) for k in range(n)]


def summarise(values: list[float | None]) -> dict | None:
    """Mean / min / max / std over seeds of success fractions (None when the split is not reported)."""
    if any(v is None for v in values):
        return None
    a = np.asarray(values, dtype=float)
    return {"mean": float(a.mean()), "min": float(a.min()), "max": float(a.max()), "std": float(a.std())}


def calibrate_task(task: str, scales: list[float], seeds: list[int], args: argparse.Namespace) -> dict:
    report_splits = task_class(task).protocol.report_splits
    policies = {}
    for s in seeds:
        t0 = time.perf_counter()
        path = pretrain(
            PretrainSpec(task, n_demos=args.n_demos, preset=args.preset, seed=s, demo_noise=args.demo_noise,
                         demo_speed_jitter=args.demo_speed_jitter),
            runs_dir=Path(args.runs_dir),
            progress=False,
        )
        policies[s] = FlowMatchingPolicy.load(path)
        print(f"[{task}] base policy seed {s}: {path} ({time.perf_counter() - t0:.1f} s)", file=sys.stderr)
    ood_extra = extra_trials(task, OOD, args.ood_extra) if report_splits and args.ood_extra else []
    rows = []
    for scale in scales:
        t0 = time.perf_counter()
        per_seed = []
        for s, policy in policies.items():
            agent = SteeredAgent(SteeredPolicy(policy), seed=args.noise_seed)
            rep = evaluate(task, agent, shift=True, progress=False, shift_scale=scale)
            rec = {"seed": s, "id": rep.id, "ood": rep.ood, "overall": rep.overall}
            if ood_extra:
                extra = evaluate(task, agent, shift=True, progress=False, trials=ood_extra, shift_scale=scale)
                rec["ood_extra"] = extra.overall
            per_seed.append(rec)
        base = {k: summarise([r[k] for r in per_seed]) for k in SPLITS}
        if ood_extra:
            base["ood_extra"] = summarise([r["ood_extra"] for r in per_seed])
        rep = evaluate(task, ExpertAgent(task, seed=0), shift=True, progress=False, shift_scale=scale)
        expert = {"id": rep.id, "ood": rep.ood, "overall": rep.overall}
        for split in (ID, OOD) if report_splits else (ID,):
            if args.expert_extra:
                trials = extra_trials(task, split, args.expert_extra)
                extra = evaluate(
                    task,
                    ExpertAgent(task, seed=0),
                    shift=True,
                    progress=False,
                    trials=trials,
                    shift_scale=scale,
                )
                expert[f"{split}_extra"] = extra.overall
        row = {"scale": scale, "base": base, "base_per_seed": per_seed, "expert": expert}
        row["seconds"] = time.perf_counter() - t0
        rows.append(row)
        print(
            f"[{task}] scale {scale}: base {fmt_row(base)} expert {expert} ({row['seconds']:.0f} s)",
            file=sys.stderr,
        )
    return {
        "default_scale": task_class(task).default_config().shift_scale,
        "report_splits": report_splits,
        "regions": {
            split: {
                "bounds": {k: list(v) for k, v in task_class(task).region(split).bounds.items()},
                "choices": {k: list(v) for k, v in task_class(task).region(split).choices.items()},
            }
            for split in (ID, OOD)
        },
        "rows": rows,
    }


def fmt(stat: dict | None) -> str:
    if stat is None:
        return "—"
    return f"{100 * stat['mean']:.0f} ({100 * stat['min']:.0f}–{100 * stat['max']:.0f})"


def fmt_row(base: dict) -> str:
    return " / ".join(fmt(base.get(k)) for k in (*SPLITS, "ood_extra"))


def pct(v: float | None) -> str:
    return "—" if v is None else f"{100 * v:.0f}"


def to_markdown(result: dict) -> str:
    meta = result["meta"]
    lines = [
        "# Deployment-shift calibration (`benchmarks/calibrate_shift.py`)",
        "",
        f"Command: `{meta['command']}`",
        "",
        f"Machine: {meta['machine']}. Python {meta['python']}, MuJoCo {meta['mujoco']}, "
        f"torch {meta['torch']}; {meta['seconds']:.0f} s.",
        "",
        f"Base policy: `FlowMatchingPolicy` preset `{meta['preset']}`, {meta['n_demos']} demos (no shift, ID "
        f"region), pretraining seeds {meta['seeds']}, noise z ~ N(0, I) "
        f"(generator seed {meta['noise_seed']}). "
        'Cells: success % as mean over seeds (min–max). "OOD region" = '
        f"{meta['ood_extra']} extra random OOD placements per seed (one trial each). Expert: closed loop, "
        f'no imperfection; "+{meta["expert_extra"]}" columns are extra random placements per split. '
        "**bold** = the task's default `shift_scale`.",
        "",
    ]
    for task, res in result["tasks"].items():
        lines += [f"## {task}", ""]
        for split, reg in res["regions"].items():
            desc = ", ".join(f"{k} in [{lo:g}, {hi:g}]" for k, (lo, hi) in reg["bounds"].items())
            desc += "".join(
                f", {k} in {{{', '.join(f'{v:g}' for v in vals)}}}" for k, vals in reg["choices"].items()
            )
            lines.append(f"* {split.upper()} region: {desc}")
        lines.append("")
        if res["report_splits"]:
            lines += [
                "| shift_scale | base ID | base OOD | base Overall | base OOD region "
                "| expert ID | expert OOD "
                f"| expert ID +{meta['expert_extra']} | expert OOD +{meta['expert_extra']} |",
                "|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
            ]
        else:
            lines += [
                f"| shift_scale | base Overall | expert Overall | expert ID +{meta['expert_extra']} |",
                "|---:|---:|---:|---:|",
            ]
        for row in res["rows"]:
            b, e = row["base"], row["expert"]
            scale = f"{row['scale']:g}"
            scale = f"**{scale}**" if abs(row["scale"] - res["default_scale"]) < 1e-9 else scale
            if res["report_splits"]:
                cells = [
                    scale,
                    fmt(b["id"]),
                    fmt(b["ood"]),
                    fmt(b["overall"]),
                    fmt(b.get("ood_extra")),
                    pct(e["id"]),
                    pct(e["ood"]),
                    pct(e.get("id_extra")),
                    pct(e.get("ood_extra")),
                ]
            else:
                cells = [scale, fmt(b["overall"]), pct(e["overall"]), pct(e.get("id_extra"))]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", nargs="+", default=sorted(TASKS))
    p.add_argument("--scales", nargs="+", type=float, default=[0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0])
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2], help="pretraining seeds")
    p.add_argument("--n-demos", type=int, default=30)
    p.add_argument("--preset", default="cpu")
    p.add_argument("--demo-noise", type=float, default=AdaptConfig.demo_noise, help="demonstrator noise (m)")
    p.add_argument("--demo-speed-jitter", type=float, default=AdaptConfig.demo_speed_jitter)
    p.add_argument("--noise-seed", type=int, default=0, help="seed of the N(0, I) noise generator")
    p.add_argument("--ood-extra", type=int, default=20, help="extra random OOD placements (base policy)")
    p.add_argument("--expert-extra", type=int, default=10, help="extra random placements per split (expert)")
    p.add_argument("--runs-dir", default="runs")
    p.add_argument("--machine", default="2 CPU cores, no GPU, shared with other jobs (loaded)")
    p.add_argument("--merge", nargs="+", help="merge these result JSONs instead of running")
    p.add_argument("--json", type=Path)
    p.add_argument("--md", type=Path)
    args = p.parse_args(argv)
    torch.set_num_threads(1)

    if args.merge:
        parts = [json.loads(Path(f).read_text()) for f in args.merge]
        result = parts[0]
        for part in parts[1:]:
            result["tasks"].update(part["tasks"])
            result["meta"]["seconds"] += part["meta"]["seconds"]
            result["meta"]["command"] += " && " + part["meta"]["command"]
        result["tasks"] = dict(sorted(result["tasks"].items()))
        result["meta"]["command"] += " && python benchmarks/calibrate_shift.py " + " ".join(sys.argv[1:])
    else:
        t0 = time.perf_counter()
        tasks = {task: calibrate_task(task, args.scales, args.seeds, args) for task in args.tasks}
        result = {
            "meta": {
                "command": "OMP_NUM_THREADS=1 python benchmarks/calibrate_shift.py " + " ".join(sys.argv[1:]),
                "machine": args.machine,
                "python": platform.python_version(),
                "mujoco": mujoco.__version__,
                "torch": torch.__version__,
                "preset": args.preset,
                "n_demos": args.n_demos,
                "seeds": args.seeds,
                "noise_seed": args.noise_seed,
                "ood_extra": args.ood_extra,
                "expert_extra": args.expert_extra,
                "scales": args.scales,
                "seconds": time.perf_counter() - t0,
            },
            "tasks": tasks,
        }
    md = to_markdown(result)
    print(md)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    if args.md:
        args.md.parent.mkdir(parents=True, exist_ok=True)
        args.md.write_text(md + "\n")


if __name__ == "__main__":
    main()
