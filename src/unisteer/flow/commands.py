"""``unisteer bench inversion``: the inversion benchmark from the command line."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from unisteer.errors import positive_int, writable_file


def add_inversion_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quick", action="store_true", help="small sizes (about a minute on 2 cores)")
    p.add_argument("--json", dest="json_path", type=writable_file, default=None,
                   help="write the figures as JSON here")
    p.add_argument("--md", dest="md_path", type=writable_file, default=None,
                   help="write the Markdown tables here")
    p.add_argument("--cache", type=Path, default=Path("runs/cache"), help="trained-policy cache")
    p.add_argument("--threads", type=positive_int, default=1, help="torch threads (default 1: one core)")
    p.add_argument("--no-progress", action="store_true")


def run_inversion(args: argparse.Namespace) -> int:
    from unisteer.flow import benchmark

    torch.set_num_threads(args.threads)
    cfg = benchmark.QUICK if args.quick else benchmark.FULL
    result = benchmark.run(cfg, cache_dir=args.cache, progress=not args.no_progress)
    result["command"] = "unisteer bench inversion" + (" --quick" if args.quick else "")
    m = result["machine"]
    header = (
        f"Command: `{result['command']}` ({result['wall_seconds']:.0f} s). Machine: {m['platform']}, "
        f"{m['processor']}, torch {m['torch']}, {m['threads']} thread(s); 2 cores, no GPU. Timings are the "
        "fastest of repeated identical solves.\n"
    )
    md = header + "\n" + benchmark.to_markdown(result)
    print(md)
    if args.json_path is not None:
        args.json_path.parent.mkdir(parents=True, exist_ok=True)
        args.json_path.write_text(json.dumps(result, indent=2))
    if args.md_path is not None:
        args.md_path.parent.mkdir(parents=True, exist_ok=True)
        args.md_path.write_text(md + "\n")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    bench = sub.add_parser("bench", help="run a benchmark (prints Markdown, optional JSON)")
    which = bench.add_subparsers(dest="benchmark", required=True, metavar="BENCHMARK")
    inv = which.add_parser("inversion", help="action-to-noise inversion: solvers x M x regimes (Table 3)")
    add_inversion_args(inv)
    inv.set_defaults(func=run_inversion)
