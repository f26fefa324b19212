"""Issue 14, data side: per-platform waypoint normalisation (ATV speeds are not clipped), cost_valid and the
known-cost share, cost percentiles from the training split only, FlowNav refusing data without depth, the
LiDAR point cap and its drop log."""

from __future__ import annotations

import dataclasses
import json
import logging
import re
from pathlib import Path

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from conftest import BagSpec, write_bag
from mammoth.data.batch import validate_batch
from mammoth.data.datamodule import MammothDataModule
from mammoth.data.dataset import MammothDataset, collate
from mammoth.data.labels import LabelConfig, cost_statistics
from mammoth.data.preprocess import preprocess_bags
from mammoth.data.sources import load_source
from mammoth.data.storage import open_dataset, split_masks
from mammoth.models.actions import ActionCodec

CONF = Path(__file__).resolve().parents[2] / "conf"


@pytest.fixture(scope="module")
def atv_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Eight seconds of straight driving at 7 m/s (TartanDrive-like ATV speed), no IMU."""
    root = tmp_path_factory.mktemp("atv")
    return write_bag(root / "atv.bag", spec=BagSpec(duration_s=8.0, speed=7.0, imu=False, thermal=None, lidar=None))


def _atv_dataset(root: Path, bag: Path, source, max_speed: float | None) -> Path:
    src = dataclasses.replace(source, max_speed_mps=max_speed)
    return preprocess_bags([bag], src, root / f"ds-{max_speed}", workers=1, progress=False)


def test_atv_speed_trajectories_are_normalised_by_the_platform_not_clipped(tmp_path, atv_bag, test_source) -> None:
    ds_dir = _atv_dataset(tmp_path, atv_bag, test_source, 8.0)
    action = json.loads((ds_dir / "manifest.json").read_text())["label_stats"]["action"]
    assert action["origin"] == "source" and action["step_m"] == pytest.approx(8.0 * 0.25)
    assert action["clip_fraction"] == 0.0 and action["label_speed_max_mps"] == pytest.approx(7.0, rel=1e-3)
    ds = MammothDataset(open_dataset(ds_dir), "train", [])
    batch = collate([ds[i] for i in range(4)])
    assert torch.allclose(batch["action_scale"], torch.full((4,), 2.0))
    codec = ActionCodec(action["step_m"], heuristic=True)
    z, clipped = codec.encode_with_clip(batch["waypoints"], batch["cost"], batch["action_scale"])
    assert float(clipped) == 0.0 and float(z[..., 0].max()) == pytest.approx(7.0 / 8.0, rel=1e-3)
    wp, _ = codec.decode(z)
    # 8 waypoints at 1.75 m: a 14 m trajectory (the old fixed 0.5 m step capped every trajectory at 4 m)
    torch.testing.assert_close(wp, batch["waypoints"], atol=1e-4, rtol=0)
    assert float(wp[:, -1, 0].min()) == pytest.approx(14.0, rel=1e-3)


def test_labels_faster_than_the_platform_max_speed_warn(tmp_path, atv_bag, test_source, caplog) -> None:
    with caplog.at_level(logging.WARNING, logger="mammoth.data"):
        ds_dir = _atv_dataset(tmp_path, atv_bag, test_source, 2.0)
    action = json.loads((ds_dir / "manifest.json").read_text())["label_stats"]["action"]
    assert action["clip_fraction"] > 0.4  # every forward step (x) is 3.5x too long
    assert "will be clipped" in caplog.text and "raise max_speed_mps" in caplog.text
    caplog.clear()
    dm = MammothDataModule(datasets=[str(ds_dir)], batch_size=2, num_workers=0)
    with caplog.at_level(logging.WARNING, logger="mammoth.data"):
        dm.setup("fit")
    assert f"dataset {ds_dir}" in caplog.text and "are clipped" in caplog.text


def test_max_speed_is_measured_when_the_source_gives_none(tmp_path, atv_bag, test_source) -> None:
    ds_dir = _atv_dataset(tmp_path, atv_bag, test_source, None)
    action = json.loads((ds_dir / "manifest.json").read_text())["label_stats"]["action"]
    assert action["origin"] == "measured" and action["max_speed_mps"] == pytest.approx(7.0, rel=1e-3)
    assert action["clip_fraction"] == 0.0


def test_manifest_without_normalisation_still_loads_with_a_warning(tmp_path, atv_bag, test_source, caplog) -> None:
    ds_dir = _atv_dataset(tmp_path, atv_bag, test_source, 8.0)
    mpath = ds_dir / "manifest.json"
    m = json.loads(mpath.read_text())
    del m["label_stats"]["action"], m["source"]["max_speed_mps"]  # as written before this change
    mpath.write_text(json.dumps(m))
    with caplog.at_level(logging.WARNING, logger="mammoth.data"):
        ds = MammothDataset(open_dataset(ds_dir), "train", [])
    assert "predates per-platform waypoint normalisation" in caplog.text and str(ds_dir) in caplog.text
    assert ds.action["origin"] == "measured" and float(ds.action_scale) == pytest.approx(7.0 * 0.25, rel=1e-3)


def test_sim_platform_max_speed_is_the_simulator_s() -> None:
    from mammoth.sim.config import load_config

    sim = load_source("sim")
    assert sim.max_speed_mps == pytest.approx(float(load_config().env.max_speed))
    # and the codec's default decode scale is that speed at the 4 Hz dataset rate
    assert OmegaConf.load(CONF / "config.yaml").model.action.step_m == pytest.approx(sim.max_speed_mps / 4.0)


# ------------------------------------------------------------------------------------------ cost validity
def test_unknown_costs_are_flagged_and_reported(tmp_path, atv_bag, test_source, caplog) -> None:
    no_imu = _atv_dataset(tmp_path, atv_bag, test_source, 8.0)
    assert json.loads((no_imu / "manifest.json").read_text())["cost_valid_share"] == 0.0
    ds = MammothDataset(open_dataset(no_imu), "train", [])
    batch = collate([ds[i] for i in range(4)])
    validate_batch(batch, 4, 8)
    assert not batch["cost_valid"].any() and (batch["cost"] == 0).all()
    dm = MammothDataModule(datasets=[str(no_imu)], batch_size=2, num_workers=0)
    with caplog.at_level(logging.INFO, logger="mammoth.data"):
        dm.setup("fit")
    assert "0.0% of training waypoint costs are known" in caplog.text


def test_covered_costs_are_valid(dataset_dir: Path) -> None:
    m = json.loads((dataset_dir / "manifest.json").read_text())
    assert m["cost_valid_share"] > 0.9
    ds = MammothDataset(open_dataset(dataset_dir), "train", [])
    batch = collate([ds[i] for i in range(6)])
    assert batch["cost_valid"].dtype == torch.bool and batch["cost_valid"].float().mean() > 0.9
    assert ds.summary()["cost_valid_share"] > 0.9


def test_cost_percentiles_come_from_the_training_split_only(dataset_dir: Path) -> None:
    stored = open_dataset(dataset_dir)
    # validation = the whole second bag (3x the vibration): it must not shape the training targets
    block = int(stored.manifest["split"]["block_frames"])
    val_blocks = [[1, b] for b in range(-(-stored.shards[1].num_frames // block))]
    train = MammothDataset(stored, "train", val_blocks)
    val = MammothDataset(stored, "val", val_blocks)
    masks = split_masks(stored, val_blocks, block)
    raw_train = np.concatenate([np.asarray(sh.array("cost_raw"))[np.asarray(sh.array("waypoint_valid")) & ~mk]
                                for sh, mk in zip(stored.shards, masks)])
    expect = cost_statistics(raw_train.reshape(-1), LabelConfig())
    raw_all = np.concatenate([np.asarray(sh.array("cost_raw")).reshape(-1) for sh in stored.shards])
    every = cost_statistics(raw_all, LabelConfig())
    assert train.cost_stats == expect and val.cost_stats == expect  # both splits use the training statistics
    assert abs(expect["log10_high"] - every["log10_high"]) > 0.3  # all-frame statistics would differ
    # the manifest's own statistics are those of its default split's training frames
    assert stored.manifest["label_stats"]["cost"]["split"]["part"] == "train"


# ------------------------------------------------------------------------------------------ depth
def test_depth_prior_rows_refuse_a_dataset_without_depth(dataset_dir: Path) -> None:
    with pytest.raises(ValueError, match=re.escape(f"dataset {dataset_dir}") + ".*has no depth"):
        MammothDataset(open_dataset(dataset_dir), "train", [], include_depth=True)
    dm = MammothDataModule(datasets=[str(dataset_dir)], batch_size=2, num_workers=0, include_depth=True)
    with pytest.raises(ValueError, match="has no depth"):
        dm.setup("fit")


def test_flownav_config_needs_the_depth_key() -> None:
    from hydra import compose, initialize_config_dir

    from mammoth.models.builder import ConfigError
    from mammoth.training.config_checks import validate_config

    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("config", overrides=["experiment=flownav", "data=synthetic", "data.include_depth=false",
                                          "paths.output_dir=/tmp/mammoth-test"])
    with pytest.raises(ConfigError, match="include_depth"):
        validate_config(cfg)


# ------------------------------------------------------------------------------------------ LiDAR points
@pytest.mark.parametrize("name", ["sim", "bags", "gnm"])
def test_data_configs_keep_the_paper_s_48000_points(name: str) -> None:
    assert OmegaConf.load(CONF / "data" / f"{name}.yaml").max_points == 48000
    assert MammothDataModule().max_points == 48000


def test_points_dropped_by_the_cap_are_logged(dataset_dir: Path, caplog) -> None:
    dm = MammothDataModule(datasets=[str(dataset_dir)], batch_size=2, num_workers=0, max_points=50)
    with caplog.at_level(logging.INFO, logger="mammoth.data"):
        dm.setup("fit")
    # every synthetic scan keeps all 200 points in range; a cap of 50 drops three quarters
    assert "up to 200 points" in caplog.text and "data.max_points=50 drops 75.0% of points" in caplog.text


def test_standardised_codec_round_trips_and_bounds_its_samples() -> None:
    codec = ActionCodec(0.3, heuristic=True, center=(0.8, 0.0), spread=(0.1, 0.1))
    t = torch.arange(1, 9, dtype=torch.float32)
    wp = torch.stack([0.24 * t, 0.01 * t ** 2], dim=-1)[None]  # a left turn at 0.8 of the top speed
    cost = torch.full((1, 8), 0.25)
    z = codec.encode(wp, cost)
    # each axis now varies by units: the forward step at the center is 0, the lateral one 0.01 m (2t-1)/0.03
    torch.testing.assert_close(z[0, :, 0], torch.zeros(8), atol=1e-5, rtol=0)
    torch.testing.assert_close(z[0, :, 1], 0.01 * (2 * t - 1) / 0.03, atol=1e-4, rtol=0)
    back, c = codec.decode(z)
    torch.testing.assert_close(back, wp, atol=1e-5, rtol=0)
    torch.testing.assert_close(c, cost)
    lo, hi = codec.z_bounds
    assert lo == pytest.approx([-18.0, -10.0, -1.0]) and hi == pytest.approx([2.0, 10.0, 1.0])
    # a sample beyond the bounds decodes to at most the top speed per step, as unstandardised ones do
    far, _ = codec.decode(torch.full((1, 8, 3), 50.0))
    torch.testing.assert_close(far[0, -1], torch.tensor([2.4, 2.4]))
    assert not ActionCodec(0.3, heuristic=False).standardised and codec.standardised
    with pytest.raises(ValueError, match="spread"):
        ActionCodec(0.3, heuristic=False, spread=(0.1, 0.0))


def test_heads_clip_samples_to_the_codecs_per_channel_range() -> None:
    from mammoth.models.heads.generative import DDPMHead, FlowMatchingHead

    lo, hi = [-18.0, -10.0, -1.0], [2.0, 10.0, 1.0]
    for head in (DDPMHead(3, 8, 16, down_dims=(16, 32, 64), step_embed_dim=16),
                 FlowMatchingHead(3, 8, 16, down_dims=(16, 32, 64), step_embed_dim=16)):
        x = torch.tensor([[-30.0, -30.0, -30.0], [30.0, 30.0, 30.0], [0.5, 5.0, 0.5]])
        torch.testing.assert_close(head.clip(x)[2], torch.tensor([0.5, 1.0, 0.5]))  # default: [-1, 1]
        head.set_sample_range(lo, hi)
        torch.testing.assert_close(head.clip(x), torch.tensor([lo, hi, [0.5, 5.0, 0.5]]))
        with pytest.raises(ValueError, match="3 values"):
            head.set_sample_range([-1.0], [1.0])


def test_displacement_statistics_are_the_training_labels_moments(dataset_dir: Path) -> None:
    dm = MammothDataModule([str(dataset_dir)], batch_size=4, num_workers=0, context=4, horizon=8, val_fraction=0.25)
    stats = dm.displacement_statistics()
    ds = dm.train_set.datasets[0]
    d = []
    for i in range(len(ds)):
        w = np.asarray(ds[i]["waypoints"], np.float64)
        d.append(np.clip(np.diff(w, axis=0, prepend=np.zeros((1, 2))) / float(ds.action_scale), -1, 1))
    d = np.concatenate(d)
    np.testing.assert_allclose(stats["center"], d.mean(axis=0), atol=1e-4)
    np.testing.assert_allclose(stats["spread"], np.maximum(d.std(axis=0), 1e-3), atol=1e-4)

