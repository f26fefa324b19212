"""The goal warm start (goal_warm_start, mammoth.training.goal_warm_start): the goal encoder is fitted on the
distance labels of the run's training loader, cached by data and settings, and the policy's goal encoder (and
its EMA copy) start from exactly its weights; the checkpoint's config names no file; rows whose weights come
from elsewhere, or that have no goal encoder, skip it."""

import json

import pytest
import torch
from hydra import compose, initialize_config_dir

import mammoth.training.goal_warm_start as gws
from mammoth.models.encoders.image import EfficientNetEncoder, PretrainedWeightsError
from mammoth.training.module import MammothModule
from mammoth.training.train import CONF_DIR

SMALL = ["model.embed_dim=32", "model.fusion.hidden=64", "model.fusion.depth=1", "model.fusion.heads=2",
         "model.head.down_dims=[16,32,64]", "model.head.step_embed_dim=32",
         "model.encoders.lidar.backbone_channels=[8,16,32]", "model.encoders.lidar.pillar_channels=8",
         "model.encoders.velocity.hidden=32"]


def _batch(n: int, seed: int) -> dict[str, torch.Tensor]:
    """Goal images that differ from the current frame in proportion to the distance (a learnable signal);
    every fourth sample has no goal image."""
    g = torch.Generator().manual_seed(seed)
    rgb = torch.rand(n, 4, 3, 32, 32, generator=g) * 0.5
    distance = torch.randint(0, 21, (n,), generator=g).float()
    goal = (rgb[:, -1] + distance.view(-1, 1, 1, 1) / 40).clamp(0, 1)
    available = torch.arange(n) % 4 != 3
    return {"rgb": rgb, "goal_rgb": goal, "distance": distance, "goal_available": available}


class _Data:
    """What the goal warm start asks of a datamodule: its datasets, and training and held-out batches."""

    def __init__(self, path, batches: int = 4):
        self.path, self.batches, self.setups = path, batches, 0

    def all_entries(self):
        return [{"path": str(self.path), "weight": 1.0}]

    def setup(self, stage):
        self.setups += 1

    def train_dataloader(self):
        return [_batch(16, s) for s in range(self.batches)]

    def val_dataloader(self):
        return [_batch(16, 100 + s) for s in range(2)]


def _cfg(tmp_path, *overrides):
    small_goal = [] if "encoder/goal=none" in overrides else ["model.goal.image_size=32"]
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose("config", overrides=["data=sim", f"paths.output_dir={tmp_path}", "goal_warm_start.enabled=true",
                                            "goal_warm_start.steps=4", "goal_warm_start.eval_every=2",
                                            f"goal_warm_start.cache_dir={tmp_path / 'readouts'}", *SMALL, *small_goal,
                                            *overrides])


def test_the_policy_starts_from_the_fitted_goal_encoder_which_is_cached(dataset_dir, tmp_path, monkeypatch):
    cfg = _cfg(tmp_path)
    torch.manual_seed(7)
    before = torch.rand(1)
    torch.manual_seed(7)
    out = gws.resolve_goal_warm_start(cfg, _Data(dataset_dir), progress=False)
    assert torch.rand(1) == before  # the fit left the run's random stream alone
    assert out is not None and out.is_file() and cfg.model.goal.pretrained_path == str(out)
    summary = json.loads(out.with_name(out.name + ".json").read_text())
    assert [row["step"] for row in summary["curve"]] == [2, 4] and summary["held_out_samples"] == 24
    blob = torch.load(out, map_location="cpu", weights_only=True)
    module = MammothModule(cfg.model, cfg.loss, cfg.optim, cfg.ema, cfg.get("validation"))
    for policy in (module.policy, module.ema.shadow):  # the EMA copy starts from the same weights
        state = policy.goal_encoder.state_dict()
        assert all(torch.equal(state[k], v) for k, v in blob["state_dict"].items())
    assert module.hparams.model["goal"]["pretrained_path"] is None  # a checkpoint does not need the file
    # a second run with the same data and settings reuses the file instead of fitting again
    monkeypatch.setattr(gws, "fit_goal_encoder", lambda *a, **k: pytest.fail("refitted a cached goal encoder"))
    again = _cfg(tmp_path)
    assert gws.resolve_goal_warm_start(again, _Data(dataset_dir)) == out


def test_the_fit_learns_a_distance_the_images_show(tmp_path):
    """Goal images brighter in proportion to the distance: 60 steps take the held-out r well above 0 (a
    label wired to the wrong samples, or a frozen encoder, stays near 0)."""
    settings = gws.GoalWarmStart(enabled=True, steps=60, eval_every=60, eval_batches=2, lr=3e-3)
    cfg = _cfg(tmp_path)
    goal = {k: v for k, v in cfg.model.goal.items()}
    summary = gws.fit_goal_encoder(goal, 32, _Data(tmp_path, batches=8).train_dataloader(),
                                   _Data(tmp_path).val_dataloader(), settings, 0, tmp_path / "goal.pt", progress=False)
    assert summary["final"]["val_r"] > 0.5, summary["final"]


def test_the_cache_key_follows_the_data_the_fit_and_the_encoder(dataset_dir, tmp_path):
    def key(*overrides):
        cfg = _cfg(tmp_path, *overrides)
        return gws.goal_key([dataset_dir], dict(cfg.data), dict(cfg.model.goal),
                            gws.GoalWarmStart(**dict(cfg.goal_warm_start)), cfg.model.embed_dim, cfg.seed)

    base = key()
    assert key() == base and key(f"goal_warm_start.cache_dir={tmp_path / 'elsewhere'}") == base
    for other in ("goal_warm_start.steps=5", "data.goal.max_goal_distance=10", "model.goal.image_size=48", "seed=1"):
        assert key(other) != base, other


@pytest.mark.parametrize("overrides", [["goal_warm_start.enabled=false"], ["encoder/goal=none"],
                                       ["init_from=/some/run/last.ckpt"], ["ckpt_path=/some/run/last.ckpt"],
                                       ["model.goal.pretrained_path=/weights/goal.pt"]])
def test_rows_whose_goal_weights_come_from_elsewhere_are_left_alone(tmp_path, overrides):
    cfg = _cfg(tmp_path, *overrides)
    before = (cfg.model.get("goal") or {}).get("pretrained_path")
    assert gws.resolve_goal_warm_start(cfg, object()) is None  # not even the datamodule is asked
    assert (cfg.model.get("goal") or {}).get("pretrained_path") == before


def test_a_fitted_encoder_of_another_shape_is_refused_by_name(tmp_path):
    settings = gws.GoalWarmStart(enabled=True, steps=1, eval_every=1, eval_batches=1)
    goal = {"_target_": "mammoth.models.encoders.image.EfficientNetEncoder", "in_channels": 6, "embed_dim": 32,
            "image_size": 32, "pretrained_path": None}
    out = tmp_path / "goal.pt"
    gws.fit_goal_encoder(goal, 32, _Data(tmp_path).train_dataloader(), _Data(tmp_path).val_dataloader(), settings, 0,
                         out, progress=False)
    assert EfficientNetEncoder(6, 32, str(out), image_size=32).proj.out_features == 32
    with pytest.raises(PretrainedWeightsError, match="goal.pt: a fitted encoder of 6 channels and 32-d tokens"):
        EfficientNetEncoder(6, 48, str(out), image_size=32)


@pytest.mark.parametrize("bad", [{"steps": 0}, {"eval_batches": 0}, {"lr": 0.0}])
def test_bad_settings_are_refused_by_name(bad):
    from mammoth.models.builder import ConfigError

    with pytest.raises(ConfigError, match=f"goal_warm_start.{next(iter(bad))}="):
        gws.GoalWarmStart(**bad)
