"""Batches of neighbouring anchors (data.frame_groups) and the frame keys that let the policy encode a shared
context frame once."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from mammoth.data.datamodule import MammothDataModule
from mammoth.data.sampling import EpochSeededSampler


def _module(dataset_dir: Path, **kw) -> MammothDataModule:
    dm = MammothDataModule(datasets=[str(dataset_dir)], num_workers=0, max_points=50, context_spacing=2, **kw)
    dm.setup("fit")
    return dm


def test_neighbour_groups_share_context_frames(dataset_dir: Path) -> None:
    dm = _module(dataset_dir, batch_size=4)
    ds = dm.train_set.datasets[0]
    rows = ds.neighbour_groups(3)
    assert len(rows) > 0 and rows.shape[1] == 3
    for row in rows[:: max(1, len(rows) // 10)]:
        items = [ds[int(i)] for i in row]
        (s0, k0), (s1, k1) = ds.anchors[row[0]], ds.anchors[row[1]]
        assert s0 == s1 and k1 - k0 == ds.spacing  # successive anchors, one context spacing apart
        for a, b in zip(items, items[1:]):
            shared = a["frame_key"][1:]
            assert np.array_equal(shared, b["frame_key"][:-1])  # windows overlap in context - 1 frames
            for j in range(ds.context - 1):
                if shared[j] >= 0:  # the same frame is the same data in both samples
                    assert np.array_equal(a["rgb"][j + 1], b["rgb"][j])
                    assert np.array_equal(a["lidar"][j + 1], b["lidar"][j])


def test_frame_keys_are_unique_per_frame_across_datasets(dataset_dir: Path) -> None:
    dm = MammothDataModule(datasets=[str(dataset_dir), str(dataset_dir)], num_workers=0, max_points=50,
                           batch_size=4)
    dm.setup("fit")
    a, b = dm.train_set.datasets
    assert a.frame_key(0, 5) != b.frame_key(0, 5) and a.frame_key(0, 5) != a.frame_key(1, 5)


def test_grouped_batches_hold_whole_groups(dataset_dir: Path) -> None:
    dm = _module(dataset_dir, batch_size=4, frame_groups=2)
    loader = dm.train_dataloader()
    n = 0
    for batch in loader:
        keys = batch["frame_key"]
        for g in range(0, keys.shape[0], 2):  # each pair of samples: the second's window is the first's + 1 frame
            assert torch.equal(keys[g, 1:], keys[g + 1, :-1])
        n += 1
    assert n > 0 and len(loader.sampler) % 2 == 0
    with pytest.raises(ValueError, match="frame_groups"):
        MammothDataModule(datasets=[str(dataset_dir)], batch_size=5, frame_groups=2)


def test_grouped_sampler_keeps_groups_on_one_rank_and_resumes() -> None:
    groups = torch.arange(40).view(10, 4)
    full = EpochSeededSampler(40, seed=3, num_samples=24, groups=groups)
    order = list(full)
    assert len(order) == len(full) == 24
    rows = torch.tensor(order).view(-1, 4)
    assert all(int(r[0]) % 4 == 0 and torch.equal(r, torch.arange(int(r[0]), int(r[0]) + 4)) for r in rows)
    ranks = [list(EpochSeededSampler(40, seed=3, num_samples=24, groups=groups, num_replicas=2, rank=r))
             for r in range(2)]
    assert sorted(ranks[0] + ranks[1]) == sorted(order)
    assert all(len(r) % 4 == 0 for r in ranks)
    resumed = EpochSeededSampler(40, seed=3, num_samples=24, groups=groups)
    resumed.skip_next(8)
    assert list(resumed) == order[8:]
    weighted = EpochSeededSampler(40, seed=3, num_samples=400, groups=groups,
                                  weights=torch.tensor([0.0] * 9 + [1.0]))
    assert set(weighted) == set(range(36, 40))  # weights pick rows
    with pytest.raises(ValueError, match="multiple of the group size"):
        EpochSeededSampler(40, seed=0, num_samples=10, groups=groups)
    with pytest.raises(ValueError, match="weights for"):
        EpochSeededSampler(40, seed=0, num_samples=8, groups=groups, weights=torch.ones(40))
