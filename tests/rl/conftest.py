"""Fixtures for the RL tests. One torch thread: the machine's 2 cores are shared."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tests.rl.helpers import NOISE_SHAPE, OBS_DIM, fill_random
from unisteer.rl import ReplayBuffer

torch.set_num_threads(1)


@pytest.fixture
def buffer() -> ReplayBuffer:
    buf = ReplayBuffer(500, {"state": ((OBS_DIM,), np.float32)}, NOISE_SHAPE, seed=0)
    fill_random(buf, 300)
    return buf
