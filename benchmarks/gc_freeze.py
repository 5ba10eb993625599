"""What ``AsyncOptions.freeze_gc`` changes, measured in one process: the time of a full garbage
collection over a built run before and after ``gc.freeze()``, and the learner's update rate with
and without the freeze, alternated so that drift hits both alike.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/gc_freeze.py --out docs/results/async/gc_freeze.json

A pick_spoon UniSteer run with the learner settings of benchmarks/async_learner.py (``PINNED``,
without the burst) collects a few hundred control steps of rows (synchronous loop, no
evaluation); then ``--repeats`` times each way: ``--steps`` SAC steps and as many SFT steps,
timed. Writes a JSON and prints a table.
"""

from __future__ import annotations

import argparse
import gc
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from async_learner import PINNED
from machine import cpu_times, machine_info, machine_line, steal_fraction
from unisteer.adapt.config import AdaptConfig
from unisteer.adapt.loop import Adaptation
from unisteer.adapt.pretrain import pretrain
from unisteer.policies import FlowMatchingPolicy


def full_collection_ms() -> float:
    start = time.perf_counter()
    gc.collect()
    return (time.perf_counter() - start) * 1e3


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--budget", type=int, default=600, help="control steps collected before timing")
    p.add_argument("--steps", type=int, default=60, help="SAC steps (and as many SFT steps) per timing")
    p.add_argument("--repeats", type=int, default=4)
    p.add_argument("--runs", type=Path, default=Path("runs"))
    p.add_argument("--out", type=Path, default=Path("docs/results/async/gc_freeze.json"))
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    cfg = AdaptConfig(task="pick_spoon", method="unisteer", total_env_steps=args.budget,
                      eval_every_rounds=1000,
                      **{**PINNED, "burst_updates": 0})
    policy = FlowMatchingPolicy.load(pretrain(cfg.pretrain_spec(), runs_dir=args.runs, progress=False))
    cpu0 = cpu_times()
    with tempfile.TemporaryDirectory(prefix="gc-freeze-") as tmp:
        run = Adaptation(cfg, Path(tmp) / "run", policy=policy, progress=False)
        run._evaluate = lambda t0, base=False: {}  # rows only, no 20-trial protocol
        run.run()
        objects = len(gc.get_objects())
        unfrozen = [full_collection_ms() for _ in range(3)]
        gc.freeze()
        frozen = [full_collection_ms() for _ in range(3)]
        gc.unfreeze()
        rates: dict[str, list[float]] = {"no_freeze": [], "freeze": []}
        for _ in range(args.repeats):
            for name in rates:
                gc.collect()
                if name == "freeze":
                    gc.freeze()
                start = time.perf_counter()
                for _ in range(args.steps):
                    run._rl_step()
                for _ in range(args.steps):
                    run._sft_step()
                rates[name].append(2 * args.steps / (time.perf_counter() - start))
                if name == "freeze":
                    gc.unfreeze()
        rows = (len(run.rl_buffer), len(run.demo_buffer))
        run.close()
    machine = machine_info(1)
    result = {
        "command": "python benchmarks/gc_freeze.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "machine": machine, "cpu_steal": steal_fraction(cpu0, cpu_times()),
        "objects": objects, "rl_rows": rows[0], "demo_rows": rows[1],
        "full_collection_ms": {"no_freeze": unfrozen, "freeze": frozen},
        "update_steps_per_s": rates,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"Machine: {machine_line(machine)}; CPU steal {100 * (result['cpu_steal'] or 0):.1f} %")
    print(f"{objects} objects tracked after the run; {rows[0]} RL rows, {rows[1]} demo rows")
    print("| | full collection ms (3 calls) | update steps / s (each repeat) | mean |")
    print("|---|---|---|---|")
    for name, label in (("no_freeze", "not frozen"), ("freeze", "gc.freeze()")):
        ms = ", ".join(f"{x:.1f}" for x in result["full_collection_ms"][name])
        ups = ", ".join(f"{x:.1f}" for x in rates[name])
        print(f"| {label} | {ms} | {ups} | {np.mean(rates[name]):.1f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
