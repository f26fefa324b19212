"""Shared test set-up: headless MuJoCo, and a few threads so two xdist workers share 2 cores fairly."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("WANDB_MODE", "offline")
os.environ.setdefault("WANDB_SILENT", "true")

import torch

torch.set_num_threads(max(1, (os.cpu_count() or 2) // 2))
