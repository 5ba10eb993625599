"""Suite-wide settings: one torch thread (the suite runs on 2 cores; small nets are fastest so)."""

import os

import torch

os.environ.setdefault("MUJOCO_GL", "egl")
torch.set_num_threads(1)
