"""``unisteer demo``: the main job on the built-in default (what ``make demo`` runs).

Until the adaptation loop lands this is the quick inversion benchmark.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def run_demo(args: argparse.Namespace) -> int:
    from unisteer.flow.commands import run_inversion

    ns = argparse.Namespace(quick=True, json_path=None, md_path=None, cache=args.cache, threads=args.threads,
                            no_progress=False)
    return run_inversion(ns)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="run the main job on the built-in default (make demo)")
    p.add_argument("--cache", type=Path, default=Path("runs/cache"), help="reusable artefacts")
    p.add_argument("--threads", type=int, default=2)
    p.set_defaults(func=run_demo)
