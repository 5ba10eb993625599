"""``unisteer export --format lerobot RUN_DIR --out DIR``."""

from __future__ import annotations

import argparse
from pathlib import Path

FORMATS = ("lerobot",)


def run_export(args: argparse.Namespace) -> int:
    from unisteer.data.export import export_lerobot, report_json

    print(report_json(export_lerobot(args.run_dir, args.out)))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "export",
        help="write a run's rollouts and demo buffer as a dataset",
        description="Write a UniSteer / DSRL run directory's rollouts (checkpoint.pt) and demo buffer "
        "(demo_buffer.journal) as a LeRobotDataset v3.0 (docs/export.md).",
    )
    p.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="an adaptation run directory")
    p.add_argument("--format", choices=FORMATS, default="lerobot")
    p.add_argument("--out", type=Path, required=True, help="the dataset directory to create (new or empty)")
    p.set_defaults(func=run_export)
