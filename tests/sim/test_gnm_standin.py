"""The GNM-format stand-in corpus (mammoth.sim.gnm_export) that pretrains the NoMaD / FlowNav rows: generated on a
fresh cache dir from simulator driving in worlds of their own split, written as GNM trajectory folders, imported
with the GNM importer (RGB only, cost unknown), cached by its settings and resumed after an interruption; the
rows' configs train on it and their -FT rows on the robot data."""

import json
import os
import pickle
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

# imported at collection, before any test opens an EGL context (see tests/sim/test_depth_topic.py)
from mammoth.data.datamodule import MammothDataModule
from mammoth.data.dataset import MammothDataset
from mammoth.data.storage import load_or_make_split, open_dataset
from mammoth.sim.config import load_config
from mammoth.sim.gnm_export import GNM_SPLIT, check_split_disjoint, ensure_gnm_standin, gnm_standin_key
from mammoth.sim.recorder import plan_dataset
from mammoth.training.config_checks import validate_config
from mammoth.training.train import CONF_DIR

#: a few seconds of driving in one small world
TINY = {"rgb_width": 64, "rgb_height": 48, "overrides": {"world.half_extent": 10.0}, "biomes": ["clear_trail"],
        "workers": 1, "progress": False}
SECONDS = 12.0


def _compose(overrides: list[str]):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose("config", overrides=["paths.output_dir=/tmp/mammoth-test", *overrides])


def _prepare(cfg) -> dict:
    return OmegaConf.to_container(cfg.data.prepare, resolve=True)


def test_plain_rows_train_on_gnm_format_data_and_ft_rows_on_the_robot_data():
    for exp, depth in (("nomad", False), ("flownav", True)):
        cfg = _compose([f"experiment={exp}"])
        p = _prepare(cfg)
        assert p["_target_"] == "mammoth.sim.gnm_export.ensure_gnm_standin" and list(cfg.data.datasets) == []
        assert p["depth"] is depth and bool(cfg.data.include_depth) is depth
        assert cfg.data.context_spacing == 2  # 0.5 s at GNM's 4 Hz, as on the robot data
        ft = _compose([f"experiment={exp}_ft"])
        assert _prepare(ft)["_target_"] == "mammoth.sim.embedded.ensure_embedded_dataset"
        assert ft.finetune and bool(ft.data.include_depth) is depth
        assert OmegaConf.to_container(ft.model, resolve=True) == OmegaConf.to_container(cfg.model, resolve=True)
    assert list(_compose(["experiment=nomad"]).model.modalities) == ["rgb"]


def test_ft_rows_refuse_to_run_without_their_base_checkpoint():
    from mammoth.models.builder import ConfigError

    for exp in ("nomad_ft", "flownav_ft"):
        with pytest.raises(ConfigError, match="init_from"):
            validate_config(_compose([f"experiment={exp}"]))


@pytest.mark.parametrize("scale", ["cpu", "demo"])
def test_a_scale_sizes_the_stand_in_like_the_robot_data(scale):
    """The recipe scales set data.prepare for the robot data; the stand-in takes its size (minutes, worlds, camera)
    and accepts the rest without it entering the cache key."""
    gnm, sim = _prepare(_compose(["experiment=nomad", f"scale={scale}"])), _prepare(_compose([f"scale={scale}"]))
    assert (gnm["minutes"], gnm["worlds"]) == (sim["minutes"], sim["worlds"])
    kw = {k: v for k, v in gnm.items() if k not in ("_target_", "_partial_", "cache_dir")}
    plain = {k: v for k, v in kw.items() if k not in ("recovery", "labels", "lidar_points", "thermal_width",
                                                     "thermal_height")}
    assert gnm_standin_key(**kw) == gnm_standin_key(**plain)
    assert gnm_standin_key(**kw) != gnm_standin_key(**{**kw, "rgb_width": 64})
    assert gnm_standin_key(**kw) != gnm_standin_key(**{**kw, "depth": True})
    # the driver's goal choice is shared with the robot data and keys the stand-in too
    assert gnm["expert_goals"] == sim["expert_goals"] == {"cpu": "reactive_left", "demo": "ahead"}[scale]
    assert gnm_standin_key(**kw) != gnm_standin_key(**{**kw, "expert_goals": "random"})
    with pytest.raises(TypeError, match="unknown settings"):
        gnm_standin_key(**kw, lidar_point=6000)


def test_stand_in_worlds_are_disjoint_from_robot_data_and_test_worlds():
    cfg = load_config()
    check_split_disjoint(cfg)
    gnm = {j["seed"] for j in plan_dataset(40.0, 24, 0, GNM_SPLIT)}
    train = {j["seed"] for s in range(3) for j in plan_dataset(40.0, 24, s, "train")}
    test = {j["seed"] for j in plan_dataset(10.0, 50, 0, "test")}
    assert len(gnm) == 24 and not gnm & train and not gnm & test
    bad = OmegaConf.merge(cfg, {"splits": {GNM_SPLIT: {"seed_start": 99000, "seed_end": 200000}}})
    with pytest.raises(ValueError, match="overlap splits.train"):
        check_split_disjoint(bad)


def test_stand_in_is_generated_in_gnm_format_imported_rgb_only_and_cached(tmp_path, monkeypatch):
    out = ensure_gnm_standin(tmp_path, SECONDS / 60, 1, **TINY)
    root = Path(out[0]).parent
    assert root.name == f"gnm-{gnm_standin_key(SECONDS / 60, 1, **TINY)}" and (root / "DONE").is_file()
    # GNM trajectory folders: 0.jpg ... (T-1).jpg and traj_data.pkl with position (T,2), yaw (T,); no depth
    trajs = sorted(p.parent for p in (root / "gnm").rglob("traj_data.pkl"))
    assert trajs and not list((root / "gnm").rglob("*.png"))
    for t in trajs:
        with open(t / "traj_data.pkl", "rb") as fh:
            d = pickle.load(fh)
        n = len(d["yaw"])
        assert d["position"].shape == (n, 2) and sorted(p.name for p in t.glob("*.jpg")) == sorted(
            f"{i}.jpg" for i in range(n))
        step = np.linalg.norm(np.diff(d["position"], axis=0), axis=1)
        assert step.max() <= 2 * 1.2 / 4.0  # 4 Hz frames, never across a reset jump
    meta = json.loads((root / "meta.json").read_text())
    assert 4.0 * SECONDS - 2 <= meta["frames"] <= 4.0 * SECONDS + 1  # GNM's 4 Hz
    seeds = meta["world_seeds"]
    gs = load_config().splits[GNM_SPLIT]
    assert all(int(gs.seed_start) <= s <= int(gs.seed_end) for s in seeds)
    # imported: RGB only, cost unknown, normalised by the simulator's max speed
    m = json.loads((Path(out[0]) / "manifest.json").read_text())
    assert m["kind"] == "gnm" and m["cost_available"] is False and m["cost_valid_share"] == 0.0
    assert m["label_stats"]["action"]["step_m"] == pytest.approx(1.2 * 0.25)
    ds = open_dataset(out[0])
    for sh in ds.shards:
        assert sh.array("available")[:, 0].all() and not sh.array("available")[:, 1:].any()
        assert not sh.has("depth") and sh.array("point_offsets")[-1] == 0
    val = load_or_make_split(ds, 0, 0.2, "block")
    item = MammothDataset(ds, "train", val, context=4, horizon=8, context_spacing=2)[0]
    assert not item["cost_valid"].any()
    # served from the cache on the next call: nothing is recorded again (no timing: the host may be loaded)
    stamp = (root / "DONE").stat().st_mtime_ns
    import mammoth.sim.recorder as recorder

    monkeypatch.setattr(recorder, "record_dataset", lambda *a, **k: pytest.fail("recorded a cached stand-in again"))
    assert ensure_gnm_standin(tmp_path, SECONDS / 60, 1, **TINY) == out
    assert (root / "DONE").stat().st_mtime_ns == stamp
    # an RGB-only corpus cannot feed the depth prior: FlowNav's check refuses it
    with pytest.raises(ValueError, match="has no depth"):
        MammothDataset(ds, "train", val, include_depth=True)


def test_interrupted_generation_resumes_keeping_finished_bags_and_folders(tmp_path):
    out = ensure_gnm_standin(tmp_path, 2 * 8.0 / 60, 2, **TINY)
    root = Path(out[0]).parent
    bags = sorted((root / "bags").glob("*.bag"))
    exported = sorted(p for p in (root / "gnm").iterdir() if p.is_dir())
    assert len(bags) == 2 and len(exported) == 2
    kept_bag, redo_bag = bags
    kept_stamp = kept_bag.stat().st_mtime_ns
    kept_folder = exported[0] / "keep-marker"
    kept_folder.write_text("")
    # as if killed while exporting the second bag: not published, its folder half written under a temp name
    (root / "DONE").unlink()
    (exported[1]).rename(root / "gnm" / f".tmp-{exported[1].name}")
    assert ensure_gnm_standin(tmp_path, 2 * 8.0 / 60, 2, **TINY) == out
    assert kept_bag.stat().st_mtime_ns == kept_stamp and kept_folder.is_file()  # neither recorded nor exported again
    assert exported[1].is_dir() and not list((root / "gnm").glob(".tmp-*")) and (root / "DONE").is_file()
    assert redo_bag.is_file()


def test_flownav_stand_in_carries_the_depth_camera(tmp_path):
    out = ensure_gnm_standin(tmp_path, SECONDS / 60, 1, depth=True, **TINY)
    root = Path(out[0]).parent
    assert root.name != f"gnm-{gnm_standin_key(SECONDS / 60, 1, **TINY)}"  # its own corpus
    folder = sorted(p.parent for p in (root / "gnm").rglob("traj_data.pkl"))[0]
    assert len(list((folder / "depth").glob("*.png"))) == len(list(folder.glob("*.jpg")))
    ds = open_dataset(out[0])
    assert all(sh.has("depth") and sh.array("depth_available").all() for sh in ds.shards)
    depth = ds.shards[0].array("depth")
    assert depth.shape[1:] == (96, 96, 1) and depth.std() > 5  # a real depth image, not a constant
    dm = MammothDataModule(datasets=[], prepare=lambda: out, batch_size=2, num_workers=0, include_depth=True, context=4,
                           horizon=8, context_spacing=2, val_fraction=0.2)
    dm.setup()
    batch = next(iter(dm.train_dataloader()))
    assert batch["depth_available"].all() and float(batch["depth"].float().std()) > 0


def test_a_scale_on_a_data_config_that_generates_nothing(tmp_path):
    """`experiment=nomad data=gnm scale=cpu` (a user's own GNM import with the cpu recipe): the scale's
    generation sizes land in gnm.yaml's empty prepare and must be ignored, not fail as a hook without _target_."""
    from hydra.utils import instantiate

    cfg = _compose(["experiment=nomad", "data=gnm", "scale=cpu", f"paths.data_dir={tmp_path}"])
    assert "_target_" not in cfg.data.prepare and cfg.data.prepare.minutes == 40.0
    dm = instantiate(cfg.data, _recursive_=False)
    dm.prepare_data()
    assert dm.all_entries() == [{"path": f"{tmp_path}/gnm", "weight": 1.0}]
    dm.prepare = {"minutes": 1.0, "typo_target": "x"}  # anything else is still an error
    with pytest.raises(ValueError, match="data.prepare must be callable"):
        dm.prepare_data()


def test_night_worlds_cover_every_biome():
    """With three biomes and a night every third world, a plain biome cycle put every night world in the
    same biome (the cpu recipe's data had forests only by day); the shifted cycle spreads them."""
    biomes = ["cluttered_forest", "leafy_no_trail", "clear_trail"]
    jobs = plan_dataset(40.0, 24, 0, "train", night_share=0.34, biomes=biomes)
    night = [j["biome"] for j in jobs if j["night"]]
    day = [j["biome"] for j in jobs if not j["night"]]
    assert len(night) == 8 and set(night) == set(biomes) and set(day) == set(biomes)
    assert max(night.count(b) for b in biomes) - min(night.count(b) for b in biomes) <= 1
    assert [j["biome"] for j in jobs].count(biomes[0]) == 8
    small = plan_dataset(2.0, 3, 0, "train", night_share=0.34, biomes=biomes)  # the embedded default
    assert [(j["biome"], j["night"]) for j in small] == [(b, i == 2) for i, b in enumerate(biomes)]
