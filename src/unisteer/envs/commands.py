"""``unisteer demos``: record expert demonstrations into an episode store."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from unisteer.errors import nonneg_int, positive_int


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``demos`` sub-command."""
    from unisteer.envs.registry import TASKS

    p = subparsers.add_parser(
        "demos",
        help="record scripted-expert demonstrations (ID placements, demo conditions)",
        description="Record N successful expert episodes and append them to an episode store "
        "(one parquet file per episode + manifest.json; see docs/envs.md).",
    )
    p.add_argument("--task", required=True, choices=sorted(TASKS))
    p.add_argument(
        "--n", type=positive_int, default=30, help="number of successful episodes to add (default 30)"
    )
    p.add_argument("--out", type=Path, default=None, help="store directory (default runs/demos/<task>)")
    p.add_argument("--seed", type=nonneg_int, default=0, help="base seed; attempt k resets with seed + k")
    p.add_argument("--obs-mode", choices=("state", "image"), default="state", help="also store images")
    p.add_argument("--image-size", type=positive_int, default=84)
    p.add_argument("--shift", action="store_true", help="record under the deployment shift (default: off)")
    p.add_argument("--action-noise", type=float, default=0.0, help="expert position noise std (m)")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from unisteer.envs.demos import record_demos

    out = args.out if args.out is not None else Path("runs") / "demos" / args.task
    store = record_demos(
        args.task,
        args.n,
        out,
        seed=args.seed,
        obs_mode=args.obs_mode,
        image_size=args.image_size,
        shift=args.shift,
        progress=not args.no_progress,
        expert_kwargs={"action_noise": args.action_noise} if args.action_noise else None,
    )
    summary = {
        "store": str(out),
        "episodes": len(store.episodes),
        "attempts": store.manifest["attempts"],
        "failed_seeds": store.manifest.get("failed_seeds", []),
        "steps": sum(e["length"] for e in store.episodes),
    }
    print(json.dumps(summary))
    return 0
