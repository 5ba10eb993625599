"""A pretrained pick_spoon base policy shared by the adaptation tests (about 20 s to build)."""

from pathlib import Path

import pytest

from unisteer.adapt.config import AdaptConfig
from unisteer.adapt.pretrain import pretrain
from unisteer.policies import FlowMatchingPolicy


@pytest.fixture(scope="session")
def runs_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("runs")


@pytest.fixture(scope="session")
def base_policy_dir(runs_dir) -> Path:
    return pretrain(AdaptConfig(task="pick_spoon").pretrain_spec(), runs_dir=runs_dir, progress=False)


@pytest.fixture
def base_policy(base_policy_dir) -> FlowMatchingPolicy:
    return FlowMatchingPolicy.load(base_policy_dir)
