"""``unisteer demo``: the main job on the built-in default (what ``make demo`` runs).

A short UniSteer adaptation of the default base (the shipped generalist warmed up on pick_spoon)
with the simulated human: records the 30 demonstrations and warms the generalist up on a first run
(cached under ``runs/``), adapts for 4 000 env steps under the deployment shift and prints the
before/after table of :func:`unisteer.adapt.commands.result_table` (both evaluation modes, 95 %
intervals). It evaluates before and after only (``eval_every_rounds`` set past the last round;
a ``--set eval_every_rounds=N`` of the user's wins): the table reads nothing in between, and the
evaluations draw on their own environments and generators, so skipping them changes no update
(``tests/adapt/test_eval_modes.py`` checks the round records are identical).
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

from unisteer.errors import positive_int

DEMO_SETS = ("eval_every_rounds=1000000",)
"""The demo's own overrides, before the user's ``--set`` items (a later item wins)."""


def run_demo(args: argparse.Namespace) -> int:
    from unisteer.adapt.commands import build_config, run_adapt

    out = Path(args.runs) / "demo" / f"{args.task}-unisteer"
    sets = [*DEMO_SETS, *(args.set or [])]
    ns = argparse.Namespace(task=args.task, method="unisteer", seed=0, budget=args.budget, set=sets,
                            out=out, runs=args.runs, resume=False, no_progress=False, tensorboard=False,
                            threads=args.threads, obs_mode="state")
    build_config(ns)  # a bad --set fails here, before the previous demo run is removed
    if out.exists():
        shutil.rmtree(out)  # the demo reruns the adaptation; demos and base policy stay cached
    return run_adapt(ns)


def register(sub: argparse._SubParsersAction) -> None:
    from unisteer.envs.registry import TASKS

    p = sub.add_parser("demo", help="a short UniSteer adaptation with the simulated human (make demo)")
    p.add_argument("--task", default="pick_spoon", choices=sorted(TASKS))
    p.add_argument("--budget", type=positive_int, default=4000, help="interaction budget in env steps")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="AdaptConfig override (see adapt)")
    p.add_argument("--runs", type=Path, default=Path("runs"), help="cache of demos and base policies")
    p.add_argument("--threads", type=positive_int, default=1)
    p.set_defaults(func=run_demo)
