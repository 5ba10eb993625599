"""Calibrate the deployment shift's perception bias against a base policy (issue 11).

The generalist base (:mod:`unisteer.adapt.generalist`) is trained on a corpus that covers the
physical part of the deployment shift (table height, object size, mass, friction), so under the
physical shift alone it already solves three of the four tasks (z = 0: 95-100 %). A real
deployment also perceives the scene through a camera whose calibration is never exact; in state
mode that is :attr:`unisteer.envs.ShiftSpec.pose_bias`, a rigid error of every perceived object
pose. This sweep measures, per task and per **effective** bias ``(dx, dy, dz, dyaw)`` (m, m, m, rad;
the declared value times the task's ``shift_scale``):

* the frozen base decoded from ``z = 0`` (``mode``) and from a seeded ``z ~ N(0, I)`` (``sample``),
  ID / OOD / Overall on the 20-trial protocol, under the rest of the task's shift;
* the scripted expert (the simulated human sees the scene itself, so it must stay at 100 %).

Target (issue 11): the initial N(0, I) Overall in 10-35 % per task. The oracle ceiling at the
chosen bias is measured by ``benchmarks/prior.py`` (it runs on the tasks' declared shift).

Usage:
    OMP_NUM_THREADS=1 python benchmarks/perception_bias.py \
        --json docs/results/perception_bias.json --md docs/results/perception_bias.md
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MUJOCO_GL", "egl")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import torch  # noqa: E402

from machine import machine_info, pct  # noqa: E402
from unisteer.adapt.config import AdaptConfig  # noqa: E402
from unisteer.adapt.evaluation import flow_agent  # noqa: E402
from unisteer.adapt.pretrain import pretrain  # noqa: E402
from unisteer.adapt.steered import SteeredPolicy  # noqa: E402
from unisteer.envs import TASKS  # noqa: E402
from unisteer.envs.registry import task_class  # noqa: E402
from unisteer.eval import evaluate  # noqa: E402
from unisteer.eval.agents import ExpertAgent  # noqa: E402
from unisteer.policies import FlowMatchingPolicy  # noqa: E402

SPLITS = ("id", "ood", "overall")
PLANAR = [(0.0, 0.0, 0.0, 0.0), (0.01, 0.01, 0.01, 0.0), (0.015, -0.015, 0.01, 0.1), (0.02, 0.02, 0.015, 0.0)]
GRID = {
    "pick_spoon": PLANAR + [(0.025, -0.025, 0.02, 0.2)],
    "stack_blocks": PLANAR + [(0.025, -0.025, 0.02, 0.2)],
    "fold_towel": PLANAR + [(0.025, -0.025, 0.02, 0.2)],
    "insert_square": [(0.0, 0.0, 0.0, 0.0), (0.003, 0.003, 0.003, 0.0), (0.005, 0.005, 0.005, 0.0),
                      (0.007, 0.0, 0.0, 0.0), (0.01, 0.01, 0.01, 0.0), (0.02, 0.02, 0.015, 0.0)],
}  # fmt: skip


def measure(task: str, base: str, biases: list[tuple[float, ...]], runs: Path) -> list[dict]:
    """One row per effective bias: z = 0 / N(0, I) success of ``base``, the expert at the declared one."""
    steered = SteeredPolicy(
        FlowMatchingPolicy.load(
            pretrain(AdaptConfig(task=task, base=base).pretrain_spec(), runs_dir=runs, progress=False)
        )
    )
    config = task_class(task).default_config()
    declared = tuple(round(v * config.shift_scale, 6) for v in config.shift.pose_bias)
    rows = []
    for bias in biases:
        spec = dataclasses.replace(config.shift, pose_bias=tuple(v / config.shift_scale for v in bias))
        start = time.perf_counter()
        row: dict = {"task": task, "base": base, "bias": list(bias), "declared": tuple(bias) == declared}
        for mode in ("mode", "sample"):
            report = evaluate(task, flow_agent(steered, mode), progress=False, shift_spec=spec)
            row[mode] = {s: getattr(report, s) for s in SPLITS}
        if row["declared"]:
            row["expert"] = evaluate(task, ExpertAgent(task), progress=False, shift_spec=spec).overall
        row["seconds"] = time.perf_counter() - start
        rows.append(row)
        print(json.dumps(row), flush=True)
    return rows



def to_markdown(data: dict) -> str:
    lines = [
        "# The perception bias of the deployment shift, calibrated on the generalist base",
        "",
        f"Command: `{data['command']}`. Machine: {data['machine']['cpu']}, {data['machine']['logical_cpus']} "
        f"logical CPUs, torch {data['machine']['torch']}. Wall time {data['seconds'] / 60:.1f} min.",
        "",
        "Success (%) on the 20-trial protocol under the task's shift with the given **effective** perception "
        "bias (dx, dy, dz in cm, dyaw in rad; the declared `pose_bias` times the task's `shift_scale`). "
        "`z=0` / `N(0,I)`: the frozen base decoded from the zero noise / a seeded draw. The row marked "
        "**declared** is the task's default; the scripted expert (who sees the scene itself) is run there.",
        "",
        "| task | bias (cm, cm, cm, rad) | z=0 ID | z=0 OOD | z=0 Overall "
        "| N(0,I) ID | N(0,I) OOD | N(0,I) Overall | expert |",
        "|---|---|---|---|---|---|---|---|---|",
    ]  # fmt: skip
    for r in data["results"]:
        dx, dy, dz, dyaw = r["bias"]
        name = f"{100 * dx:g}, {100 * dy:g}, {100 * dz:g}, {dyaw:g}" + (
            " **declared**" if r["declared"] else ""
        )
        z, n = r["mode"], r["sample"]
        cells = [pct(z[s]) for s in SPLITS] + [pct(n[s]) for s in SPLITS]
        lines.append(f"| {r['task']} | {name} | " + " | ".join(cells) + f" | {pct(r.get('expert'))} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", nargs="+", default=list(TASKS), choices=list(TASKS))
    ap.add_argument("--base", default="generalist")
    ap.add_argument("--runs", type=Path, default=Path("runs"), help="cache of demos, corpus and policies")
    ap.add_argument("--json", type=Path, default=Path("perception_bias.json"))
    ap.add_argument("--md", type=Path, default=None)
    args = ap.parse_args()
    args.json.parent.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)
    data = {
        "command": "python benchmarks/perception_bias.py " + " ".join(sys.argv[1:]),
        "machine": machine_info(1),
        "base": args.base,
        "results": [],
        "seconds": 0.0,
    }
    for task in args.tasks:
        start = time.perf_counter()
        data["results"] += measure(task, args.base, GRID[task], args.runs)
        data["seconds"] += time.perf_counter() - start
        args.json.write_text(json.dumps(data, indent=1))
    md = to_markdown(data)
    print(md)
    if args.md:
        args.md.write_text(md)


if __name__ == "__main__":
    main()
