"""Dataset + DataModule: the batch contract, run boundaries, weights, stored splits, Hydra configs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from conftest import BagSpec, write_bag
from mammoth.data.batch import MODALITIES, validate_batch
from mammoth.data.datamodule import MammothDataModule
from mammoth.data.dataset import GoalConfig, MammothDataset, collate
from mammoth.data.preprocess import preprocess_bags
from mammoth.data.storage import load_or_make_split, open_dataset

CONF = Path(__file__).resolve().parents[2] / "conf" / "data"


def test_batches_follow_the_contract(dataset_dir: Path) -> None:
    dm = MammothDataModule(datasets=[{"path": str(dataset_dir), "weight": 1.0}], batch_size=6, num_workers=0,
                           max_points=50)
    dm.prepare_data()
    dm.setup("fit")
    n = 0
    for batch in dm.train_dataloader():
        validate_batch(batch, 4, 8)
        assert batch["lidar_points"].shape[0] <= 6 * 4 * 50
        assert torch.isfinite(batch["lidar_points"]).all() and torch.isfinite(batch["waypoints"]).all()
        assert ((batch["cost"] >= 0) & (batch["cost"] <= 1)).all()
        assert (batch["distance"] >= 0).all() and (batch["distance"] <= 20).all()
        # negatives carry no action label and the maximum distance
        assert (batch["distance"][~batch["action_valid"]] == 20).all()
        n += 1
    assert n > 0
    for batch in dm.val_dataloader():
        validate_batch(batch, 4, 8)


def test_lidar_frames_and_availability_come_from_the_data(dataset_dir: Path) -> None:
    stored = open_dataset(dataset_dir)
    ds = MammothDataset(stored, "train", [], context=4, horizon=8, max_points=10**6)
    items = [ds[i] for i in range(3)]
    batch = collate(items)
    counts = torch.bincount(batch["lidar_frame"], minlength=12)
    expect = [len(p) for it in items for p in it["lidar"]]
    assert counts.tolist() == expect
    # the first anchor of a run has no past frames: marked unavailable for every modality, zero-filled
    first = items[0]
    assert not first["available"][:, 0].any() and (first["rgb"][0] == 0).all()
    assert first["available"][:, -1].all()
    np.testing.assert_allclose(first["velocity"][-1], 1.0)


def test_context_never_crosses_a_run_boundary(tmp_path: Path, test_source) -> None:
    # forward 6 s, reverse 2 s, forward again: two runs in one bag
    def back(t: float) -> float:
        return t if t < 6 else (6 - (t - 6) if t < 8 else 4 + (t - 8))

    from mammoth.data.bags.writer import BagWriter

    bag2 = tmp_path / "r2.bag"
    with BagWriter(bag2, "ros1") as bw:
        for i in range(14 * 20 + 1):
            t = i / 20
            ns = int((100 + t) * 1e9)
            bw.write_odometry("/odom", ns, (back(t), 0, 0), (0, 0, 0, 1), (1, 0, 0), (0, 0, 0))
            if i % 2 == 0:
                bw.write_image("/camera/rgb/image_raw", ns, np.full((8, 8, 3), 50, np.uint8), "rgb8")
    ds_dir = preprocess_bags([bag2], test_source, tmp_path / "ds", workers=1, progress=False)
    stored = open_dataset(ds_dir)
    run = stored.shards[0].array("run_id")
    assert len(set(run[run >= 0].tolist())) == 2
    ds = MammothDataset(stored, "train", [], context=4, horizon=8)
    for i in range(len(ds)):
        k = int(ds.anchors[i][1])
        item = ds[i]
        for j in range(4):
            f = k - (3 - j)
            same = f >= 0 and run[f] == run[k]
            assert item["available"][0, j] == same


def test_weights_mix_datasets(tmp_path: Path, test_source) -> None:
    a = preprocess_bags([write_bag(tmp_path / "a.bag", spec=BagSpec(duration_s=12))], test_source, tmp_path / "A",
                        workers=1, progress=False)
    b = preprocess_bags([write_bag(tmp_path / "b.bag", spec=BagSpec(duration_s=4))], test_source, tmp_path / "B",
                        workers=1, progress=False)
    dm = MammothDataModule(datasets=[{"path": str(a), "weight": 1.0}, {"path": str(b), "weight": 3.0}],
                           batch_size=4, num_workers=0, samples_per_epoch=4000, val_fraction=0.0)
    dm.setup()
    idx = torch.tensor(list(iter(dm.train_dataloader().sampler)))
    n_a = len(dm.train_set.datasets[0])
    share_b = (idx >= n_a).float().mean().item()
    assert share_b == pytest.approx(0.75, abs=0.04)  # 3:1 by weight although B is much smaller


def _straight_then_turning_bag(path: Path) -> Path:
    """6 s straight along x at 1 m/s, then 6 s on a left arc at 0.5 rad/s (odometry and an RGB camera)."""
    from mammoth.data.bags.writer import BagWriter

    with BagWriter(path, "ros1") as bw:
        for i in range(12 * 20 + 1):
            t = i / 20
            if t <= 6:
                x, y, yaw = t, 0.0, 0.0
            else:
                yaw = 0.5 * (t - 6)
                x, y = 6 + 2 * np.sin(yaw), 2 * (1 - np.cos(yaw))
            ns = int((100 + t) * 1e9)
            bw.write_odometry("/odom", ns, (x, y, 0), (0, 0, np.sin(yaw / 2), np.cos(yaw / 2)), (1, 0, 0),
                              (0, 0, 0.5 if t > 6 else 0.0))
            if i % 2 == 0:
                bw.write_image("/camera/rgb/image_raw", ns, np.full((8, 8, 3), 50, np.uint8), "rgb8")
    return path


def test_turn_weighted_sampling_draws_turning_samples_more_often(tmp_path: Path, test_source) -> None:
    ds_dir = preprocess_bags([_straight_then_turning_bag(tmp_path / "turn.bag")], test_source, tmp_path / "ds",
                             workers=1, progress=False)
    other = preprocess_bags([write_bag(tmp_path / "s.bag", spec=BagSpec(duration_s=8))], test_source,
                            tmp_path / "S", workers=1, progress=False)
    entries = [{"path": str(ds_dir), "weight": 1.0}, {"path": str(other), "weight": 1.0}]
    plain = MammothDataModule(datasets=entries, batch_size=4, num_workers=0, val_fraction=0.0)
    turned = MammothDataModule(datasets=entries, batch_size=4, num_workers=0, val_fraction=0.0, turn_weight=3.0,
                               turn_scale_m=0.5)
    plain.setup()
    turned.setup()
    ds = turned.train_set.datasets[0]
    lateral = ds.label_lateral()
    # the label's own last waypoint, as the batch carries it
    np.testing.assert_allclose(lateral, [abs(float(ds[i]["waypoints"][-1, 1])) for i in range(len(ds))], atol=1e-6)
    assert lateral.max() > 0.5 and (lateral < 0.01).sum() > 10  # straight and turning samples both present
    w_plain, w_turn = plain._train_weights, turned._train_weights
    n0 = len(ds)
    # each dataset keeps its mixture weight; within the turning dataset the weights follow the formula
    assert w_turn[:n0].sum().item() == pytest.approx(w_plain[:n0].sum().item())
    assert w_turn[n0:].sum().item() == pytest.approx(w_plain[n0:].sum().item())
    expect = 1 + 3.0 * np.minimum(lateral / 0.5, 1.0)
    np.testing.assert_allclose(w_turn[:n0].numpy() / w_turn[:n0].numpy().min(), expect / expect.min(), rtol=1e-6)
    assert torch.allclose(w_plain[:n0], w_plain[0].expand(n0))
    with pytest.raises(ValueError, match="turn_weight"):
        MammothDataModule(datasets=entries, turn_weight=-1.0)


def test_split_is_fixed_by_seed_and_stored(tmp_path: Path, test_source) -> None:
    ds_dir = preprocess_bags([write_bag(tmp_path / f"{i}.bag", spec=BagSpec(duration_s=20)) for i in range(2)],
                             test_source, tmp_path / "ds", workers=1, progress=False)
    stored = open_dataset(ds_dir)
    manifest_split = json.loads((ds_dir / "manifest.json").read_text())["split"]
    assert load_or_make_split(stored, 0, 0.2) == manifest_split["val_blocks"]
    other = load_or_make_split(stored, 7, 0.3)
    assert (ds_dir / "splits" / "seed7_val0.3.json").is_file()
    assert load_or_make_split(open_dataset(ds_dir), 7, 0.3) == other
    tr = MammothDataset(stored, "train", other)
    va = MammothDataset(stored, "val", other)
    train_keys = {tuple(a) for a in tr.anchors.tolist()}
    val_keys = {tuple(a) for a in va.anchors.tolist()}
    assert train_keys.isdisjoint(val_keys) and len(va) > 0 and len(tr) > len(va)
    # the stored default split of even a small dataset is close to 80/20 of the anchors
    default = manifest_split["val_blocks"]
    share = len(MammothDataset(stored, "val", default)) / (len(MammothDataset(stored, "train", default)) +
                                                          len(MammothDataset(stored, "val", default)))
    assert 0.12 < share < 0.28


def test_evenly_spaced_covers_the_whole_range() -> None:
    from mammoth.data.datamodule import evenly_spaced

    assert evenly_spaced(10, 4) == [0, 2, 5, 7]
    assert evenly_spaced(3, 5) == [0, 1, 2]
    idx = evenly_spaced(749, 320)
    assert len(set(idx)) == 320 and idx[0] == 0 and idx[-1] >= 749 - 3  # reaches the last held-out world


def test_val_samples_spreads_validation_over_the_split(dataset_dir: Path) -> None:
    whole = MammothDataModule(datasets=[str(dataset_dir)], batch_size=4, num_workers=0, max_points=50)
    whole.setup("fit")
    n = len(whole.val_set)
    assert n >= 4
    part = MammothDataModule(datasets=[str(dataset_dir)], batch_size=4, num_workers=0, max_points=50,
                             val_samples=n // 2)
    part.setup("fit")
    assert len(part.val_set) == n // 2
    last = part.val_set[len(part.val_set) - 1]["waypoints"]  # the subset's last sample is near the split's end
    assert any(np.array_equal(last, whole.val_set[i]["waypoints"]) for i in range(n // 2, n))
    with pytest.raises(ValueError, match="val_samples"):
        MammothDataModule(datasets=[str(dataset_dir)], val_samples=0)


def test_goal_sampling_is_nomad_like(dataset_dir: Path) -> None:
    stored = open_dataset(dataset_dir)
    torch.manual_seed(0)
    ds = MammothDataset(stored, "train", [], goal=GoalConfig(0, 20, True))
    seen = [ds[i] for i in range(len(ds))]
    dist = np.array([s["distance"] for s in seen])
    neg = np.array([not s["action_valid"] for s in seen])
    assert neg.any() and (~neg).any()
    assert dist[~neg].max() <= 20 and (dist[neg] == 20).all()
    assert all(s["goal_available"] for s in seen)
    ds_nomine = MammothDataset(stored, "train", [], goal=GoalConfig(0, 5, False))
    assert all(ds_nomine[i]["action_valid"] for i in range(len(ds_nomine)))


def test_prepare_hook_supplies_paths(dataset_dir: Path) -> None:
    dm = MammothDataModule(prepare=lambda: [str(dataset_dir)], batch_size=4, num_workers=0)
    dm.prepare_data()
    dm.setup()
    validate_batch(next(iter(dm.train_dataloader())), 4, 8)


@pytest.mark.parametrize("name", ["bags", "gnm", "sim"])
def test_data_configs_instantiate(name: str, dataset_dir: Path, tmp_path: Path) -> None:
    from hydra.utils import instantiate

    cfg = OmegaConf.create({"model": {"context": 4, "horizon": 8}, "seed": 0,
                            "paths": {"data_dir": str(tmp_path), "cache_dir": str(tmp_path / "cache")},
                            "data": OmegaConf.load(CONF / f"{name}.yaml")})
    for key in ("batch_size", "num_workers", "context", "horizon"):
        assert key in cfg.data
    node = cfg.data
    if name == "sim":  # the simulator's hook is someone else's module: swap in a stand-in
        node.prepare._target_ = "builtins.list"
        node.prepare.pop("cache_dir")
        node.datasets = [str(dataset_dir)]
    else:
        node.datasets = [{"path": str(dataset_dir), "weight": 1.0}]
    node.num_workers = 0
    node.batch_size = 4
    dm = instantiate(node)
    assert isinstance(dm, MammothDataModule) and dm.context == 4 and dm.horizon == 8
    dm.prepare_data()
    dm.setup()
    validate_batch(next(iter(dm.train_dataloader())), 4, 8)


def test_modalities_order_matches_contract() -> None:
    assert MODALITIES == ("rgb", "thermal", "lidar", "velocity")


def test_dataset_pickles_without_memmaps_and_loads_in_workers(dataset_dir: Path) -> None:
    import pickle

    ds = MammothDataset(open_dataset(dataset_dir), "train", [], max_points=30)
    blob = pickle.dumps(ds)
    assert len(blob) < 200_000  # metadata and labels only: no image/point arrays travel to spawned workers
    clone = pickle.loads(blob)
    a, b = ds[3], clone[3]
    assert (a["rgb"] == b["rgb"]).all() and (a["waypoints"] == b["waypoints"]).all()
    assert [len(p) for p in a["lidar"]] == [len(p) for p in b["lidar"]]
    dm = MammothDataModule(datasets=[str(dataset_dir)], batch_size=4, num_workers=1, samples_per_epoch=8)
    dm.setup()
    for batch in dm.train_dataloader():
        validate_batch(batch, 4, 8)
