"""A pretrained pick_spoon base policy in a temporary runs cache (about 20 s to build)."""

from pathlib import Path

import pytest

from unisteer.adapt.pretrain import PretrainSpec, pretrain


@pytest.fixture(scope="session")
def exp_runs_dir(tmp_path_factory) -> Path:
    runs = tmp_path_factory.mktemp("exp_runs")
    pretrain(PretrainSpec("pick_spoon", n_demos=30, preset="cpu", seed=0), runs_dir=runs, progress=False)
    return runs
