"""The base policy's prior, task-only vs generalist, side by side (issue 11, part 3).

For every task and base (``task``: the 30-demo policy; ``generalist``: the multi-task generalist
warmed up on the same 30 demos), under the deployment shift, on the 20-trial protocol:

* ``z = 0`` and ``z ~ N(0, I)`` success of the frozen base (``unisteer.adapt.evaluation.flow_agent``);
* the corrections' noise along the expert's rollouts (:func:`unisteer.adapt.ceiling.correction_noise`):
  median / mean RMS of the exact inverse of the expert's chunks, fraction of entries beyond
  b = 1.5, 2, 2.5, the in-bound reconstruction error after bound handling at b = 2 and the share
  of corrections it leaves out of SFT (``sft_max_error`` 0.05);
* the oracle steering ceiling at b = 1.5, 2, 2.5 (:func:`unisteer.adapt.ceiling.steering_ceiling`);
* the pretraining / corpus / warm-up wall times read from the checkpoints' ``pretrain.json``.

Usage:
    # once: the corpus, the generalist and the four warm-ups (cached under runs/)
    OMP_NUM_THREADS=1 python benchmarks/prior.py --stage pretrain
    # the measurement (the JSON is rewritten after every (task, base); --resume skips those done)
    OMP_NUM_THREADS=1 python benchmarks/prior.py --json docs/results/prior_ceiling.json \
        --md docs/results/prior.md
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

import torch  # noqa: E402

from machine import machine_info, machine_line, pct  # noqa: E402  (beside this script)
from unisteer.adapt.ceiling import correction_noise, steering_ceiling  # noqa: E402
from unisteer.adapt.config import AdaptConfig  # noqa: E402
from unisteer.adapt.evaluation import flow_agent  # noqa: E402
from unisteer.adapt.generalist import (  # noqa: E402
    GeneralistSpec,
    base_generalist,
    generalist_dir,
    pretrain_generalist,
)
from unisteer.adapt.pretrain import pretrain  # noqa: E402
from unisteer.adapt.steered import SteeredPolicy  # noqa: E402
from unisteer.envs import TASKS  # noqa: E402
from unisteer.eval import evaluate  # noqa: E402
from unisteer.policies import FlowMatchingPolicy  # noqa: E402

SPLITS = ("id", "ood", "overall")
BASES = ("task", "generalist", "generalist_strict")


def costs(base: str, policy_dir: Path, runs: Path, obs_mode: str = "state") -> dict:
    """Wall times (s) from the checkpoints: the task policy's training, or the generalist's corpus,
    pretraining and this task's warm-up."""
    meta = json.loads((policy_dir / "pretrain.json").read_text())
    if base == "task":
        return {"pretrain_seconds": meta["seconds"], "final_loss": meta["final_loss"]}
    gspec = base_generalist(base, obs_mode)
    g = json.loads((generalist_dir(runs, gspec) / "pretrain.json").read_text())
    return {
        "generalist": str(generalist_dir(runs, gspec)),
        "corpus_seconds": sum(g["corpus_seconds"].values()),
        "corpus_pairs": g["corpus_pairs"],
        "corpus_success_rate": g["corpus_success_rate"],
        "generalist_train_seconds": g["seconds"],
        "generalist_final_loss": g["final_loss"],
        "generalist_params": g["num_params"],
        "warmup_seconds": meta["seconds"],
        "final_loss": meta["final_loss"],
    }


def measure(task: str, base: str, bounds: list[float], runs: Path, obs_mode: str = "state") -> dict:
    spec = AdaptConfig(task=task, base=base, obs_mode=obs_mode).pretrain_spec()
    policy_dir = pretrain(spec, runs_dir=runs, progress=False)
    policy = FlowMatchingPolicy.load(policy_dir)
    steered = SteeredPolicy(policy)
    start = time.perf_counter()
    reports = {
        mode: evaluate(
            task, flow_agent(steered, mode), obs_mode=obs_mode, progress=False, policy_name=f"base {mode}"
        )
        for mode in ("mode", "sample")
    }
    probe = correction_noise(task, policy, 2.0, report_bounds=bounds, obs_mode=obs_mode, progress=False)
    rows = steering_ceiling(task, policy, bounds, obs_mode=obs_mode, progress=False)
    return {
        "task": task,
        "base": base,
        "obs_mode": obs_mode,
        "policy": str(policy_dir),
        "z0": {s: getattr(reports["mode"], s) for s in SPLITS},
        "sample": {s: getattr(reports["sample"], s) for s in SPLITS},
        "corrections": probe,
        "ceiling": rows,
        "costs": costs(base, policy_dir, runs, obs_mode),
        "seconds": time.perf_counter() - start,
    }


def _label(r: dict) -> str:
    """The base's name in the tables (``generalist image`` for the image-mode generalist)."""
    return r["base"] + (" image" if r.get("obs_mode", "state") == "image" else "")



def to_markdown(data: dict) -> str:
    bounds = data["bounds"]
    lines = [
        "# The base policy's prior: task-only vs generalist",
        "",
        f"Command: `{data['command']}`",
        "",
        f"Machine: {machine_line(data['machine'])}. Measurement wall time {data['seconds'] / 60:.1f} min.",
        "",
        "Success (%) on the 20-trial protocol under the deployment shift (one protocol per cell). "
        "`z=0`, `N(0,I)`: the frozen base decoded from the zero noise / a seeded draw. `oracle b`: "
        "the steering ceiling (the expert's chunk inverted and brought inside the bound at every chunk).",
        "",
        "| task | base | split | z=0 | N(0,I) | " + " | ".join(f"oracle b={b:g}" for b in bounds) + " |",
        "|" + "---|" * (5 + len(bounds)),
    ]
    for r in data["results"]:
        for split in SPLITS:
            if r["z0"][split] is None:
                continue
            cells = [r["task"], _label(r), split, pct(r["z0"][split]), pct(r["sample"][split])]
            cells += [pct(row[split]) for row in r["ceiling"]]
            lines.append("| " + " | ".join(cells) + " |")
    lines += [
        "",
        "Corrections along the expert's rollouts (the expert's chunk at every chunk of the 20 trials, "
        "inverted exactly, fixed point M = 16; handled = brought inside b = 2 by projection):",
        "",
        "| task | base | chunks | noise RMS median | mean | "
        + " | ".join(f"beyond {b:g}" for b in bounds)
        + " | handled MSE median | mean | left out of SFT (> 0.05) |",
        "|" + "---|" * (8 + len(bounds)),
    ]
    for r in data["results"]:
        c = r["corrections"]
        cells = [r["task"], _label(r), str(c["chunks"])]
        cells += [f"{c['noise_rms_median']:.2f}", f"{c['noise_rms_mean']:.2f}"]
        cells += [f"{100 * c['beyond_fraction'][f'{b:g}']:.1f} %" for b in bounds]
        cells += [f"{c['handled_mse_median']:.3g}", f"{c['handled_mse_mean']:.3g}"]
        cells.append(f"{100 * c['left_out_fraction']:.0f} %")
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "Costs (wall time on the machine above, one torch thread):", ""]
    for r in data["results"]:
        k = r["costs"]
        if r["base"] == "task":
            lines.append(f"- {r['task']} task base: pretraining {k['pretrain_seconds']:.0f} s")
        else:
            lines.append(
                f"- {r['task']} {_label(r)}: warm-up {k['warmup_seconds']:.0f} s (the generalist, shared: "
                f"corpus {k['corpus_seconds'] / 60:.1f} min + training "
                f"{k['generalist_train_seconds'] / 60:.1f} min)"
            )
    return "\n".join(lines) + "\n"


def stage_pretrain(runs: Path, tasks: list[str], base: str) -> None:
    start = time.perf_counter()
    gdir = pretrain_generalist(base_generalist(base), runs_dir=runs, progress=True)
    print(f"generalist: {gdir} ({time.perf_counter() - start:.0f} s)", flush=True)
    for task in tasks:
        t0 = time.perf_counter()
        spec = AdaptConfig(task=task, base=base).pretrain_spec()
        out = pretrain(spec, runs_dir=runs, progress=False)
        print(f"warm-up {task}: {out} ({time.perf_counter() - t0:.0f} s)", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--stage", choices=("pretrain", "measure"), default="measure")
    ap.add_argument("--tasks", nargs="+", default=list(TASKS), choices=list(TASKS))
    ap.add_argument("--bases", nargs="+", default=list(BASES), choices=BASES)
    ap.add_argument("--bounds", nargs="+", type=float, default=[1.5, 2.0, 2.5])
    ap.add_argument("--runs", type=Path, default=Path("runs"), help="cache of demos, corpus and policies")
    ap.add_argument("--json", type=Path, default=Path("prior_ceiling.json"))
    ap.add_argument("--md", type=Path, default=None)
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--obs-mode", choices=("state", "image"), default="state")
    ap.add_argument(
        "--merge",
        nargs="+",
        type=Path,
        default=None,
        help="combine the results of these JSONs (runs measured in parallel) into --json / --md",
    )
    args = ap.parse_args()
    torch.set_num_threads(1)
    if args.stage == "pretrain":
        stage_pretrain(args.runs, args.tasks, args.bases[-1] if args.bases[-1] != "task" else "generalist")
        return
    if args.merge:
        parts = [json.loads(p.read_text()) for p in args.merge]
        data = {**parts[0], "results": [r for p in parts for r in p["results"]]}
        data["seconds"] = sum(p["seconds"] for p in parts)
        data["command"] = " ; ".join(p["command"] for p in parts)
        data["tasks"] = [t for t in TASKS_ORDER if any(r["task"] == t for r in data["results"])]
        data["generalist_base"] = GeneralistSpec().name
        data["generalist_strict_base"] = GeneralistSpec(strict=True).name
        data["generalist_image_base"] = base_generalist("generalist", "image").name
        data["results"].sort(key=_order)
        args.json.write_text(json.dumps(data, indent=1))
        md = to_markdown(data)
        print(md)
        if args.md:
            args.md.write_text(md)
        return
    data = {
        "command": "python benchmarks/prior.py " + " ".join(sys.argv[1:]),
        "machine": machine_info(threads=1),
        "generalist_base": GeneralistSpec().name,
        "generalist_strict_base": GeneralistSpec(strict=True).name,
        "generalist_image_base": base_generalist("generalist", "image").name,
        "tasks": args.tasks,
        "bounds": args.bounds,
        "results": [],
        "seconds": 0.0,
    }
    if args.resume and args.json.exists():
        old = json.loads(args.json.read_text())
        data["results"], data["seconds"] = old["results"], old["seconds"]
    done = {(r["task"], r["base"], r.get("obs_mode", "state")) for r in data["results"]}
    for task in args.tasks:
        for base in args.bases:
            if (task, base, args.obs_mode) in done:
                continue
            res = measure(task, base, args.bounds, args.runs, args.obs_mode)
            data["results"].append(res)
            data["results"].sort(key=_order)
            data["seconds"] += res["seconds"]
            args.json.write_text(json.dumps(data, indent=1))
            ceil = " ".join(f"b{r['bound']:g}:{pct(r['overall'])}" for r in res["ceiling"])
            print(
                f"{task} {base}: z0 {pct(res['z0']['overall'])} N(0,I) {pct(res['sample']['overall'])} "
                f"oracle {ceil} rms {res['corrections']['noise_rms_median']:.2f} ({res['seconds']:.0f} s)",
                flush=True,
            )
    md = to_markdown(data)
    print(md)
    if args.md:
        args.md.write_text(md)


TASKS_ORDER = list(TASKS)


def _order(r: dict) -> tuple[int, int, bool]:
    return TASKS_ORDER.index(r["task"]), BASES.index(r["base"]), r.get("obs_mode", "state") == "image"


if __name__ == "__main__":
    main()
