"""Suite-wide settings: one torch thread (the suite runs on 2 cores; small nets are fastest so), and
the tests marked ``slow`` collected first: `make test` runs the suite on pytest-xdist workers, and
a long test started last would run alone at the end."""

import os

import torch

os.environ.setdefault("MUJOCO_GL", "egl")
torch.set_num_threads(1)


def pytest_collection_modifyitems(config, items):  # noqa: ARG001 -- pytest's hook signature
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)  # stable: slow ones first
