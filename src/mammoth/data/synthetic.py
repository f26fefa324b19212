"""SYNTHETIC data for tests and smoke checks only: random tensors that follow the batch contract.

Nothing here comes from a robot or the simulator; it exists so framework tests run in seconds. It is never
the default datamodule (that is the simulator's embedded data, ``data=sim``); select it with
``data=synthetic``. The waypoints are circular arcs whose curvature is written into the image brightness, so
a model can fit it a little, which makes loss-goes-down checks meaningful.
"""

from __future__ import annotations

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from mammoth.data.batch import MODALITIES
from mammoth.data.dataset import collate
from mammoth.data.sampling import EpochSeededSampler, ResumableDataLoader

#: step scale of the synthetic "platform" (m per waypoint step mapping to +-1), like the simulator's 1.2 m/s x 0.25 s
SYNTHETIC_ACTION_SCALE = 0.3


class SyntheticNavigationDataset(Dataset):
    """``size`` deterministic random samples (seeded per index)."""

    def __init__(
        self,
        size: int,
        context: int,
        horizon: int,
        image_size: int = 96,
        points_per_scan: int = 256,
        thermal_available: float = 1.0,
        include_depth: bool = False,
        seed: int = 0,
        step_m: float = 0.2,
        action_scale: float = SYNTHETIC_ACTION_SCALE,
        cost_valid: float = 0.8,
    ) -> None:
        self.size, self.k, self.t, self.hw = size, context, horizon, image_size
        self.points, self.thermal_available, self.include_depth = points_per_scan, thermal_available, include_depth
        self.seed, self.step_m, self.action_scale, self.cost_valid = seed, step_m, action_scale, cost_valid

    def __len__(self) -> int:
        return self.size

    def __getitem__(self, i: int) -> dict:
        rng = np.random.default_rng(self.seed * 1_000_003 + i)
        k, t, hw = self.k, self.t, self.hw
        curvature = rng.uniform(-0.5, 0.5)
        s = self.step_m * np.arange(1, t + 1)
        heading = curvature * s
        waypoints = np.stack([np.sin(heading) / curvature if abs(curvature) > 1e-6 else s,
                              (1 - np.cos(heading)) / curvature if abs(curvature) > 1e-6 else 0 * s], -1)
        level = int(128 + 200 * curvature)
        rgb = np.clip(rng.integers(0, 60, (k, 3, hw, hw)) + level, 0, 255).astype(np.uint8)
        thermal = rng.integers(0, 256, (k, 1, hw, hw), dtype=np.uint8)
        lidar = [np.concatenate([rng.uniform([0, -17, -1], [25, 17, 1], (self.points, 3)),
                                 rng.uniform(0, 1, (self.points, 1))], 1).astype(np.float32) for _ in range(k)]
        available = np.ones((len(MODALITIES), k), dtype=bool)
        available[MODALITIES.index("thermal")] = rng.uniform() < self.thermal_available
        sample = {
            "rgb": torch.from_numpy(rgb),
            "thermal": torch.from_numpy(thermal),
            "lidar": [torch.from_numpy(p) for p in lidar],
            "velocity": torch.full((k, 1), 0.8 + 0.1 * rng.standard_normal(), dtype=torch.float32),
            "available": torch.from_numpy(available),
            "goal_rgb": torch.from_numpy(rng.integers(0, 256, (3, hw, hw), dtype=np.uint8)),
            "goal_available": torch.tensor(bool(rng.uniform() < 0.8)),
            "waypoints": torch.from_numpy(waypoints.astype(np.float32)),
            "cost": torch.from_numpy(rng.uniform(0, 1, t).astype(np.float32)),
            "distance": torch.tensor(float(rng.integers(0, 21)), dtype=torch.float32),
            "action_valid": torch.tensor(bool(rng.uniform() < 0.9)),
        }
        if self.include_depth:
            sample["depth"] = torch.from_numpy(rng.integers(0, 256, (k, 1, hw, hw), dtype=np.uint8))
            sample["depth_available"] = torch.ones(k, dtype=torch.bool)
        # drawn last so the fields above keep the values they had before these keys existed
        sample["cost_valid"] = torch.full((t,), bool(rng.uniform() < self.cost_valid))
        sample["action_scale"] = torch.tensor(self.action_scale, dtype=torch.float32)
        return sample


class SyntheticDataModule(L.LightningDataModule):
    """SYNTHETIC datamodule for tests (see module docstring)."""

    def __init__(
        self,
        context: int,
        horizon: int,
        batch_size: int = 4,
        num_workers: int = 0,
        train_size: int = 16,
        val_size: int = 8,
        image_size: int = 96,
        points_per_scan: int = 256,
        thermal_available: float = 1.0,
        include_depth: bool = False,
        seed: int = 0,
    ) -> None:
        super().__init__()
        kw = dict(context=context, horizon=horizon, image_size=image_size, points_per_scan=points_per_scan,
                  thermal_available=thermal_available, include_depth=include_depth)
        self.train_set = SyntheticNavigationDataset(train_size, seed=seed, **kw)
        self.val_set = SyntheticNavigationDataset(val_size, seed=seed + 1, **kw)
        self.batch_size, self.num_workers, self.seed = batch_size, num_workers, seed

    def action_normalisation(self) -> list[dict]:
        """The synthetic platform's waypoint normalisation (same shape as MammothDataModule's)."""
        return [{"name": "synthetic", "step_m": self.train_set.action_scale, "origin": "synthetic"}]

    def train_dataloader(self) -> DataLoader:
        sampler = EpochSeededSampler(len(self.train_set), self.seed)  # resumable mid-epoch
        return ResumableDataLoader(self.train_set, sampler, batch_size=self.batch_size, num_workers=self.num_workers, collate_fn=collate)

    def val_dataloader(self) -> DataLoader:
        return DataLoader(self.val_set, self.batch_size, shuffle=False, num_workers=self.num_workers, collate_fn=collate)
