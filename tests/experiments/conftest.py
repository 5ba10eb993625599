"""The pick_spoon base policy the experiment runs ask for, pretrained once into a temporary runs
cache (about 20 s)."""

from pathlib import Path

import pytest

from unisteer.adapt.config import AdaptConfig
from unisteer.adapt.pretrain import pretrain


@pytest.fixture(scope="session")
def exp_runs_dir(tmp_path_factory) -> Path:
    runs = tmp_path_factory.mktemp("exp_runs")
    pretrain(AdaptConfig(task="pick_spoon").pretrain_spec(), runs_dir=runs, progress=False)
    return runs
