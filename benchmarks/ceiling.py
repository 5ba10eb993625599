"""Steering ceiling of the base policies: success of oracle in-bound noise (unisteer.adapt.ceiling).

For every task, pretraining seed and noise bound ``b``, run the 20-trial protocol (under the
deployment shift) with :class:`~unisteer.adapt.ceiling.OracleSteeringAgent`: at every chunk the
expert's next chunk is inverted through the frozen decoder (fixed point, M = 16), brought inside
``|z| <= 0.98 b`` exactly as UniSteer's SFT targets are (50 projection steps), and executed. The
result bounds what any noise actor at that ``b`` can reach by imitating the expert; the base
policy's own success (``z ~ N(0, I)``) is measured beside it.

Usage:
    OMP_NUM_THREADS=1 python benchmarks/ceiling.py \
        --json docs/results/ceiling.json --md docs/results/ceiling.md
    python benchmarks/ceiling.py --tasks pick_spoon --seeds 0 --bounds 2 none --json /tmp/c.json

The JSON is rewritten after every (task, seed), and ``--resume`` skips the ones it already holds.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MUJOCO_GL", "egl")

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

from machine import machine_info, machine_line, pct  # noqa: E402  (beside this script)
from unisteer.adapt.ceiling import steering_ceiling  # noqa: E402
from unisteer.adapt.config import AdaptConfig  # noqa: E402
from unisteer.adapt.pretrain import pretrain  # noqa: E402
from unisteer.adapt.steered import SteeredAgent, SteeredPolicy  # noqa: E402
from unisteer.envs import TASKS  # noqa: E402
from unisteer.eval import evaluate  # noqa: E402
from unisteer.policies import FlowMatchingPolicy  # noqa: E402

SPLITS = ("id", "ood", "overall")


def _bound(text: str) -> float | None:
    return None if text.lower() in ("none", "exact") else float(text)


def measure(task: str, seed: int, bounds: list[float | None], runs: Path) -> dict:
    spec = AdaptConfig(task=task, policy_seed=seed).pretrain_spec()
    policy_dir = pretrain(spec, runs_dir=runs, progress=False)
    policy = FlowMatchingPolicy.load(policy_dir)
    start = time.perf_counter()
    base = evaluate(task, SteeredAgent(SteeredPolicy(policy), seed=0), progress=False, policy_name="base")
    rows = steering_ceiling(task, policy, bounds, progress=False)
    return {
        "task": task,
        "seed": seed,
        "policy": str(policy_dir),
        "base": {s: getattr(base, s) for s in SPLITS},
        "rows": rows,
        "seconds": time.perf_counter() - start,
    }



def _mean_sd(values: list[float | None]) -> str:
    vals = [v for v in values if v is not None]
    if not vals:
        return "-"
    if len(vals) == 1:
        return f"{100 * vals[0]:.0f}"
    return f"{100 * np.mean(vals):.0f} ± {100 * np.std(vals, ddof=1):.0f}"


def to_markdown(data: dict) -> str:
    results = data["results"]
    bounds = data["bounds"]
    head = ["task", "split", "base N(0, I)"] + [
        "oracle exact" if b is None else f"oracle b={b:g}" for b in bounds
    ]
    lines = [
        "# Steering ceiling: what in-bound noise can make the base policies do",
        "",
        f"Command: `{data['command']}`",
        "",
        f"Machine: {machine_line(data['machine'])}. Wall time {data['seconds'] / 60:.1f} min.",
        "",
        "Base policies (the `AdaptConfig` defaults of the commit that ran it): "
        + ", ".join(f"`{r['policy']}`" for r in results) + ".",
        "",
        "Success (%) on the 20-trial protocol under the deployment shift, mean ± sample std over the "
        f"pretraining seeds {sorted({r['seed'] for r in results})} (one 20-trial protocol each). "
        "`oracle b=...`: at every chunk the expert's next chunk, inverted and brought inside the "
        "bound as UniSteer's SFT targets are, is executed; `oracle exact`: the exact inverse.",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for task in data["tasks"]:
        rs = [r for r in results if r["task"] == task]
        if not rs:
            continue
        for split in SPLITS:
            if all(r["base"][split] is None for r in rs):
                continue
            cells = [task, split, _mean_sd([r["base"][split] for r in rs])]
            for i, _ in enumerate(bounds):
                cells.append(_mean_sd([r["rows"][i][split] for r in rs]))
            lines.append("| " + " | ".join(cells) + " |")
    lines += [
        "",
        "Mean action MSE (normalised units) of the executed oracle chunks, per bound: "
        + "; ".join(
            f"{task}: "
            + ", ".join(
                f"{'exact' if b is None else f'b={b:g}'} "
                f"{np.mean([r['rows'][i]['handled_mse_mean'] for r in results if r['task'] == task]):.3g}"
                for i, b in enumerate(bounds)
            )
            for task in data["tasks"]
            if any(r["task"] == task for r in results)
        ),
        "",
    ]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", nargs="+", default=list(TASKS), choices=list(TASKS))
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--bounds", nargs="+", type=_bound, default=[2.0, 4.0])
    ap.add_argument("--runs", type=Path, default=Path("runs"), help="cache of demos and base policies")
    ap.add_argument("--json", type=Path, default=Path("ceiling.json"))
    ap.add_argument("--md", type=Path, default=None)
    ap.add_argument("--resume", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(1)
    data = {
        "command": "python benchmarks/ceiling.py " + " ".join(sys.argv[1:]),
        "machine": machine_info(threads=1),
        "tasks": args.tasks,
        "bounds": args.bounds,
        "results": [],
        "seconds": 0.0,
    }
    if args.resume and args.json.exists():
        old = json.loads(args.json.read_text())
        if old["bounds"] != args.bounds:
            raise SystemExit(f"--resume: {args.json} was measured with bounds {old['bounds']}")
        data["results"], data["seconds"] = old["results"], old["seconds"]
        data["resumed_with"], data["command"] = data["command"], old["command"]
    done = {(r["task"], r["seed"]) for r in data["results"]}
    for task in args.tasks:
        for seed in args.seeds:
            if (task, seed) in done:
                continue
            res = measure(task, seed, args.bounds, args.runs)
            data["results"].append(res)
            data["seconds"] += res["seconds"]
            args.json.write_text(json.dumps(data, indent=1))
            cells = " ".join(
                f"{'exact' if r['bound'] is None else r['bound']}:{pct(r['overall'])}" for r in res["rows"]
            )
            base = pct(res["base"]["overall"])
            print(f"{task} seed {seed}: base {base} oracle {cells} ({res['seconds']:.0f} s)")
    md = to_markdown(data)
    print(md)
    if args.md:
        args.md.write_text(md)


if __name__ == "__main__":
    main()
