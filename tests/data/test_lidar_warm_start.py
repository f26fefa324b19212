"""The LiDAR warm start (lidar_warm_start, mammoth.training.warm_start): the readout is fitted on the run's
training split, cached by dataset and settings, and the policy's LiDAR encoder (and its EMA copy) start from
exactly its weights; rows whose weights come from elsewhere, or that have no PointPillars encoder, skip it."""

import json

import pytest
import torch
from hydra import compose, initialize_config_dir

import mammoth.training.warm_start as ws
from mammoth.evaluation.scan_ceiling import pillar_encoder_settings
from mammoth.models.builder import ConfigError
from mammoth.training.module import MammothModule
from mammoth.training.train import CONF_DIR

#: a thin PointPillars encoder and short fit, so the test runs in seconds (same code path as scale=cpu)
SMALL = ["model.encoders.lidar.backbone_channels=[8,16,32]", "model.encoders.lidar.pillar_channels=8",
         "model.encoders.lidar.pool_channels=8", "lidar_warm_start.steps=3", "lidar_warm_start.batch_size=8",
         "data.split_unit=shard", "data.val_fraction=0.5"]


class _Data:
    """What the warm start asks of a datamodule: the datasets it trains on."""

    def __init__(self, *paths):
        self.paths = paths

    def all_entries(self):
        return [{"path": str(p), "weight": 1.0} for p in self.paths]


def _cfg(tmp_path, *overrides):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose("config", overrides=["data=sim", f"paths.output_dir={tmp_path}", "lidar_warm_start.enabled=true",
                                            f"lidar_warm_start.cache_dir={tmp_path / 'readouts'}", *SMALL, *overrides])


def test_the_policy_starts_from_the_fitted_readout_which_is_cached(dataset_dir, tmp_path, monkeypatch):
    cfg = _cfg(tmp_path)
    out = ws.resolve_lidar_warm_start(cfg, _Data(dataset_dir))
    assert out is not None and out.is_file() and cfg.model.encoders.lidar.pretrained_path == str(out)
    summary = json.loads(out.with_name(out.name + ".json").read_text())
    assert summary["final"]["step"] == 3 and summary["samples"]["train"] > 0 and summary["samples"]["val"] > 0
    assert summary["split"] == {"seed": 0, "val_fraction": 0.5, "unit": "shard"}
    blob = torch.load(out, map_location="cpu", weights_only=True)
    module = MammothModule(cfg.model, cfg.loss, cfg.optim, cfg.ema, cfg.get("validation"))
    for policy in (module.policy, module.ema.shadow):  # the EMA copy starts from the same weights
        state = policy.encoders["lidar"].state_dict()
        for k, v in blob["state_dict"].items():
            if k.startswith("encoder."):
                assert torch.equal(state[k[len("encoder."):]], v), k
    # a second run with the same data and settings reuses the file instead of fitting again
    monkeypatch.setattr(ws, "fit_lidar_readout", lambda *a, **k: pytest.fail("refitted a cached readout"))
    again = _cfg(tmp_path)
    assert ws.resolve_lidar_warm_start(again, _Data(dataset_dir)) == out


def test_the_cache_key_follows_the_fit_the_split_and_the_encoder(dataset_dir, tmp_path):
    def key(*overrides):
        cfg = _cfg(tmp_path, *overrides)
        return ws.readout_key([dataset_dir], pillar_encoder_settings(cfg.model.encoders.lidar), ws.LidarWarmStart(
            **{k: v for k, v in cfg.lidar_warm_start.items()}), {"unit": cfg.data.split_unit, "seed": cfg.data.split_seed,
                                                                  "val_fraction": cfg.data.val_fraction}, 8, cfg.seed)

    base = key()
    assert key() == base and key("lidar_warm_start.dataset=null") == base
    for other in ("lidar_warm_start.steps=4", "data.val_fraction=0.4", "model.encoders.lidar.pillar_channels=16",
                  "seed=1"):
        assert key(other) != base, other


@pytest.mark.parametrize("overrides", [["lidar_warm_start.enabled=false"], ["experiment=nomad"],
                                       ["init_from=/some/run/last.ckpt"], ["ckpt_path=/some/run/last.ckpt"],
                                       ["model.encoders.lidar.pretrained_path=/weights/lidar.pt"]])
def test_rows_whose_lidar_weights_come_from_elsewhere_are_left_alone(tmp_path, overrides):
    cfg = _cfg(tmp_path, *overrides)
    before = cfg.model.encoders.get("lidar", {}).get("pretrained_path") if "lidar" in cfg.model.encoders else None
    assert ws.resolve_lidar_warm_start(cfg, _Data()) is None  # not even the datamodule is asked
    after = cfg.model.encoders.get("lidar", {}).get("pretrained_path") if "lidar" in cfg.model.encoders else None
    assert before == after


def test_several_datasets_are_fitted_together_and_keyed_by_all_of_them(dataset_dir, tmp_path, caplog):
    """A run on the expert's data plus a DAgger round fits its readout on both training splits; a one-dataset
    run keeps the key it had before several were allowed, so its cached readout is reused."""
    cfg = _cfg(tmp_path)
    data = _Data(dataset_dir, dataset_dir)
    data.all_entries = lambda: [{"path": str(dataset_dir), "weight": 1.0}, {"path": str(dataset_dir), "weight": 0.5}]
    with caplog.at_level("INFO", logger=ws.log.name):
        out = ws.resolve_lidar_warm_start(cfg, data)
    assert "alike" in caplog.text  # the datasets' training weights are not the readout's
    summary = json.loads(out.with_name(out.name + ".json").read_text())
    single = ws.resolve_lidar_warm_start(_cfg(tmp_path), _Data(dataset_dir))
    one = json.loads(single.with_name(single.name + ".json").read_text())
    assert summary["dataset"] == [str(dataset_dir.resolve())] * 2 and one["dataset"] == str(dataset_dir.resolve())
    assert summary["samples"]["train"] == 2 * one["samples"]["train"] and out != single
    picked = _cfg(tmp_path, f"lidar_warm_start.dataset={dataset_dir}")
    assert ws.resolve_lidar_warm_start(picked, data) == single  # lidar_warm_start.dataset: that one alone
    key = ws.readout_key([dataset_dir.resolve()], pillar_encoder_settings(cfg.model.encoders.lidar),
                         ws.LidarWarmStart(**{k: v for k, v in cfg.lidar_warm_start.items()}),
                         {"seed": 0, "val_fraction": 0.5, "unit": "shard"}, int(cfg.model.horizon), int(cfg.seed))
    assert single.name == f"lidar-{key}.pt"


def test_bad_settings_are_refused_by_name(dataset_dir, tmp_path):
    with pytest.raises(ConfigError, match="no dataset"):
        ws.resolve_lidar_warm_start(_cfg(tmp_path), _Data())
    with pytest.raises(ConfigError, match="no manifest.json"):
        ws.resolve_lidar_warm_start(_cfg(tmp_path, f"lidar_warm_start.dataset={tmp_path}"), _Data())
    with pytest.raises(ConfigError, match="lidar_warm_start.steps"):
        ws.resolve_lidar_warm_start(_cfg(tmp_path, "lidar_warm_start.steps=0"), _Data(dataset_dir))
    with pytest.raises(ConfigError, match="does not list"):
        ws.resolve_lidar_warm_start(_cfg(tmp_path), object())


def test_a_checkpoint_carries_the_weights_not_the_file_and_the_untrained_reference_ignores_it(dataset_dir, tmp_path):
    """The readout is read once, at the start of training: the module's saved config names no file, so its
    checkpoint loads after the readout cache is gone, and the untrained reference stays random."""
    import lightning as L

    from mammoth.evaluation.references import untrained_policy
    from mammoth.training.module import load_eval_policy

    cfg = _cfg(tmp_path)
    out = ws.resolve_lidar_warm_start(cfg, _Data(dataset_dir))
    module = MammothModule(cfg.model, cfg.loss, cfg.optim, cfg.ema, cfg.get("validation"))
    assert module.hparams["model"]["encoders"]["lidar"]["pretrained_path"] is None
    trainer = L.Trainer(logger=False, enable_checkpointing=False, enable_progress_bar=False, max_steps=0)
    trainer.strategy.connect(module)
    trainer.save_checkpoint(tmp_path / "warm.ckpt")
    weights = module.ema.shadow.encoders["lidar"].pfn.weight.detach().clone()
    out.unlink()
    assert torch.equal(load_eval_policy(tmp_path / "warm.ckpt").encoders["lidar"].pfn.weight, weights)
    fresh = untrained_policy(cfg.model, seed=0).encoders["lidar"].pfn.weight
    assert not torch.equal(fresh, weights)
