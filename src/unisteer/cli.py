"""The ``unisteer`` command.

Each command lives next to the code it drives, in a module that exposes
``register(subparsers)``; that function adds its sub-parser and sets ``func`` to a callable
``func(args) -> int``. This file only lists those modules.
"""

from __future__ import annotations

import argparse
import importlib
import sys

COMMAND_MODULES: tuple[str, ...] = (
    "unisteer.flow.commands",  # bench inversion
    "unisteer.envs.commands",  # demos
    "unisteer.eval.commands",  # eval
    "unisteer.adapt.commands",  # pretrain, adapt
    "unisteer.demo",  # demo
    "unisteer.experiments.commands",  # experiment paper
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="unisteer",
        description="Human-guided noise-space adaptation of frozen flow-matching robot policies.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
