"""Helpers for framework tests: compose the real Hydra config and make small batches."""

from __future__ import annotations

from pathlib import Path

import torch
from hydra import compose, initialize_config_dir
from omegaconf import DictConfig

from mammoth.data.dataset import collate
from mammoth.data.synthetic import SyntheticNavigationDataset
from mammoth.training.train import CONF_DIR

REPO = Path(CONF_DIR).parent


def compose_config(overrides: list[str] | None = None, tmp: str = "/tmp/mammoth-test") -> DictConfig:
    """The composed training config for ``overrides`` (plus the synthetic data and a fixed output dir)."""
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose("config", overrides=["data=synthetic", f"paths.output_dir={tmp}", *(overrides or [])])


def small_model_overrides() -> list[str]:
    """Shrink the model so property tests run in milliseconds (same code paths)."""
    return [
        "model.embed_dim=32", "model.fusion.hidden=64", "model.fusion.depth=2", "model.fusion.heads=2",
        "model.head.down_dims=[16,32,64]", "model.head.step_embed_dim=32", "model.encoders.lidar.backbone_channels=[8,16,32]",
        "model.encoders.lidar.pillar_channels=8", "model.encoders.velocity.hidden=32",
    ]


def synthetic_batch(size: int = 4, seed: int = 0, context: int = 4, horizon: int = 8, **kw) -> dict[str, torch.Tensor]:
    ds = SyntheticNavigationDataset(size, context, horizon, seed=seed, include_depth=True, points_per_scan=64, **kw)
    return collate([ds[i] for i in range(size)])
