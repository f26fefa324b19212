"""W&B: the offline flag decodes, group falls back, a resumed run continues its W&B run, media are logged."""

from pathlib import Path

import pytest
import torch

from mammoth.training.wandb_run import (
    CHECKPOINT_KEY,
    decode_offline,
    log_folder_media,
    log_table,
    saved_run_id,
    wandb_logger_kwargs,
)

from .helpers import compose_config, small_model_overrides


@pytest.mark.parametrize("env,expected", [("false", False), ("true", True), (None, True), ("0", False)])
def test_offline_flag_is_a_real_bool(monkeypatch, env, expected):
    if env is None:
        monkeypatch.delenv("MAMMOTH_WANDB_OFFLINE", raising=False)
    else:
        monkeypatch.setenv("MAMMOTH_WANDB_OFFLINE", env)
    cfg = compose_config(["logger=wandb"])
    if env in ("false", "true", None):  # the resolved config itself, not only our reading of it
        assert cfg.logger.offline is expected
    assert wandb_logger_kwargs(cfg)["offline"] is expected


def test_offline_flag_refuses_nonsense():
    with pytest.raises(Exception, match="MAMMOTH_WANDB_OFFLINE"):
        decode_offline("maybe")


def test_group_falls_back_to_experiment_then_table():
    assert wandb_logger_kwargs(compose_config(["logger=wandb"]))["group"] == "mammoth"
    assert wandb_logger_kwargs(compose_config(["logger=wandb", "experiment=nomad"]))["group"] == "nomad"
    assert wandb_logger_kwargs(compose_config(["logger=wandb", "table=table4"]))["group"] == "table4"


class _Run:
    def __init__(self) -> None:
        self.logged: dict = {}

    def log(self, data: dict) -> None:
        self.logged.update(data)


def test_pictures_and_tables_become_wandb_media(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import wandb

    for name in ("world0/map.png", "world1/strip.png", "expert_load.png"):
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        plt.figure(figsize=(1, 1))
        plt.savefig(tmp_path / name)
        plt.close()
    run = _Run()
    assert log_folder_media(run, tmp_path) == ["expert_load", "world0/map", "world1/strip"]
    assert all(isinstance(v, wandb.Image) for v in run.logged.values())
    assert log_table(run, "per_world", [{"world": 0, "cr": 0.5}, {"world": 1, "cr": 0.0, "sites": [1, 2]}])
    table = run.logged["per_world"]
    assert isinstance(table, wandb.Table) and table.columns == ["world", "cr", "sites"] and len(table.data) == 2


def test_resumed_run_continues_the_same_wandb_run(tmp_path, monkeypatch):
    import wandb

    from mammoth.training.train import run

    monkeypatch.setenv("MAMMOTH_WANDB_OFFLINE", "true")
    monkeypatch.setenv("WANDB_SILENT", "true")
    base = ["logger=wandb", "data.train_size=8", "data.val_size=4", "data.batch_size=4", "data.points_per_scan=32",
            "trainer.limit_val_batches=1", "trainer.enable_progress_bar=false", "callbacks.last.every_n_train_steps=1",
            *small_model_overrides()]
    out = tmp_path / "run"
    run(compose_config([*base, "trainer.max_steps=2"], tmp=str(out)))
    last = out / "checkpoints" / "last.ckpt"
    first = saved_run_id(last)
    assert first, f"no {CHECKPOINT_KEY} in {last}"
    assert wandb.run is None, "the W&B run must be finished so the next job starts (or resumes) its own"
    run(compose_config([*base, "trainer.max_steps=4", f"ckpt_path={last}"], tmp=str(out)))
    ckpt = torch.load(last, map_location="cpu", weights_only=False)
    assert ckpt["global_step"] == 4
    assert saved_run_id(last) == first
    runs = sorted(p.name for p in Path(out, "wandb").glob("offline-run-*"))
    assert len(runs) == 2 and all(r.endswith(first) for r in runs), runs
