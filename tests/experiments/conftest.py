"""The pick_spoon base policy the experiment runs ask for, pretrained once into a temporary runs
cache (about 20 s)."""

import os
from pathlib import Path

import pytest

from unisteer.adapt.config import AdaptConfig
from unisteer.adapt.pretrain import pretrain


@pytest.fixture(scope="session")
def exp_runs_dir(tmp_path_factory) -> Path:
    runs = tmp_path_factory.mktemp("exp_runs")
    pretrain(AdaptConfig(task="pick_spoon", base="task").pretrain_spec(), runs_dir=runs, progress=False)
    return runs


TINY_ARGS = [
    "experiment", "paper", "--preset", "quick", "--tasks", "pick_spoon", "--methods", "unisteer,dsrl",
    "--seeds", "0", "--budget", "100", "--tables", "1,3", "--set", "burst_updates=0", "--set", "base=task",
    "--no-progress",
    "--runs", "runs",
]  # fmt: skip
"""A two-run plan (UniSteer and DSRL, seed 0, 100 env steps, Tables 1 and 3), run from a folder
holding ``runs`` (the cache) and the experiment folder, with paths relative to it."""


@pytest.fixture(scope="session")
def tiny_experiment(tmp_path_factory, exp_runs_dir) -> Path:
    """A folder with ``runs -> exp_runs_dir`` and ``exp/``, the tiny plan run there on the local
    process pool (``--jobs 2``; about 20 s), its report in ``exp/results``."""
    from unisteer.cli import main

    root = tmp_path_factory.mktemp("tiny")
    (root / "runs").symlink_to(exp_runs_dir, target_is_directory=True)
    cwd = os.getcwd()
    os.chdir(root)
    try:
        assert main([*TINY_ARGS, "--out", "exp", "--jobs", "2"]) == 0
    finally:
        os.chdir(cwd)
    return root


def timeless(obj):
    """``obj`` (parsed JSON) without wall-clock fields (keys naming seconds, ``finished_at``) and
    without the ``crc32`` of a metrics record (it covers the clock fields)."""
    if isinstance(obj, dict):
        drop = ("finished_at", "crc32")
        return {k: timeless(v) for k, v in obj.items() if "seconds" not in k and k not in drop}
    if isinstance(obj, list):
        return [timeless(v) for v in obj]
    return obj
