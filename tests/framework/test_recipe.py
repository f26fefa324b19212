"""The CPU recipe (scale=cpu) and its demo cut (scale=demo) train through the real entry point on data the
simulator records for them: a few steps, on a tiny version of the recipe's data (same generation, DART
recovery, held-out validation worlds and step budget code path)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf

from .helpers import REPO, compose_config

TINY_DATA = ["data.prepare.minutes=0.4", "data.prepare.worlds=2", "data.prepare.lidar_points=500",
             "data.prepare.rgb_width=64", "data.prepare.rgb_height=48", "data.prepare.thermal_width=64",
             "data.prepare.thermal_height=48", "+data.prepare.overrides={world.half_extent: 10.0}",
             "+data.prepare.workers=1", "data.batch_size=2", "data.val_fraction=0.5"]


@pytest.mark.parametrize("scale", ["cpu", "demo"])
def test_recipe_config_is_the_recipe(scale):
    cfg = compose_config(["data=sim", f"scale={scale}"])
    assert cfg.data.prepare.recovery == "dart" and cfg.data.split_unit == "shard"
    assert cfg.data.context_spacing == 2  # 0.5 s between context frames = the 2 Hz deployed step
    assert cfg.trainer.max_steps > 0 and cfg.trainer.max_time is not None
    assert cfg.model.fusion.type == "moe" and cfg.model.fusion.num_experts == 16  # the paper's architecture
    assert cfg.data.max_points == cfg.data.prepare.lidar_points  # scans are not cut further
    assert cfg.data.turn_weight > 0
    if scale == "cpu":  # labels the current scan explains, and the LiDAR encoder fitted to them before training
        assert cfg.data.prepare.expert_goals == "reactive_left" and cfg.data.prepare.labels == "plan"
        assert cfg.model.action.standardise and cfg.lidar_warm_start.enabled and cfg.callbacks.head_stage.enabled
        assert cfg.optim.schedule_clock == "steps_or_time"  # a slower host still finishes its schedule
        # the goal encoder fitted to the distance first, then kept as fitted (report/cpu/alpha_run/PREREG.md)
        assert cfg.goal_warm_start.enabled and list(cfg.model.frozen) == ["goal_encoder"] and cfg.loss.alpha == 0.01
    else:  # the demo keeps the settings its 30-minute budget was measured with
        assert cfg.data.prepare.expert_goals == "ahead" and not cfg.lidar_warm_start.enabled
        assert not cfg.goal_warm_start.enabled and list(cfg.model.frozen) == [] and cfg.loss.alpha == 1e-4


@pytest.mark.slow
def test_cpu_recipe_trains_a_few_steps_through_the_cli(tmp_path):
    env = dict(os.environ, MAMMOTH_ROOT=str(tmp_path), OMP_NUM_THREADS="1", MUJOCO_GL="egl")
    out = tmp_path / "run"
    args = ["scale=cpu", *TINY_DATA, "trainer.max_steps=3", "trainer.val_check_interval=3",
            "trainer.limit_val_batches=2", "logger=csv", f"hydra.run.dir={out}", "callbacks.head_stage.enabled=true", "callbacks.head_stage.steps=5",
            "lidar_warm_start.steps=3", "lidar_warm_start.batch_size=4", "goal_warm_start.enabled=true",
            "goal_warm_start.steps=2", "goal_warm_start.eval_every=2", "goal_warm_start.eval_batches=1"]
    r = subprocess.run([sys.executable, str(REPO / "train.py"), *args], cwd=tmp_path, env=env, capture_output=True,
                       text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    metrics = json.loads((out / "metrics.json").read_text())
    assert "val/ade" in metrics and "val/cos_sim" in metrics  # validated on the held-out world
    assert "val/explore_ade" in metrics and "val/explore_lateral_r" in metrics  # and with the goal masked
    assert "val/explore_lateral_r_lidar_velocity" in metrics  # and with only the recipe's sensor subsets
    assert {"val/goal_shift_r", "val/goal_shift_m", "val/goal_mean_lateral_r"} <= set(metrics)  # does the goal steer
    assert list((out / "checkpoints").glob("best-explore-*.ckpt"))
    assert (out / "checkpoints" / "last.ckpt").is_file()
    # the recipe's last stage trained the heads on the frozen encoders' contexts and rewrote last.ckpt with it
    stage = json.loads((out / "head_stage.json").read_text())
    assert stage["standardised"] and stage["train_contexts"] > 0 and "after" in stage
    ckpt = torch.load(out / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)
    assert ckpt["head_stage"]["settings"]["steps"] == 5
    # on a finished run the command refuses to run it twice, and with --force keeps the original checkpoint
    stage_cmd = [sys.executable, "-m", "mammoth.training.head_stage", str(out), "--steps", "2", "--train-batches", "1"]
    r = subprocess.run(stage_cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode != 0 and "already went through the head stage" in r.stderr
    r = subprocess.run([*stage_cmd, "--force"], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "held-out goal-masked lateral r" in r.stdout
    assert (out / "checkpoints" / "last-pre-head-stage.ckpt").is_file()
    # the context probe reads the run back: ridge readout of the turn and the heads' figures, as JSON
    r = subprocess.run([sys.executable, "-m", "mammoth.evaluation.context_probe", str(out), "--train-batches", "2"],
                       cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    probe = json.loads((out / "context_probe.json").read_text())
    assert set(probe["ridge"]) == {"1", "10", "100"} and {"chosen", "mean", "plan"} <= set(probe["heads"])
    assert probe["samples"]["train"] > 0 and probe["samples"]["val"] > 0 and "held-out turn r" in r.stdout
    # the distance probe reads it back too: the head beside readouts of the context, the goal token and pixels
    r = subprocess.run([sys.executable, "-m", "mammoth.evaluation.distance_probe", str(out), "--train-batches", "2",
                        "--mlp-epochs", "2"], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    dist = json.loads((out / "distance_probe.json").read_text())
    assert {"head", "context", "goal_token", "pixels"} <= set(dist) and dist["samples"]["val"] > 0
    assert "held-out distance r" in r.stdout and "pixel reference" in r.stdout
    # the goal probe reads it back on its own held-out samples and on another run's (here: the same run's)
    r = subprocess.run([sys.executable, "-m", "mammoth.evaluation.goal_probe", str(out), "--data-from", str(out),
                        "--batches", "2"], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    goal = json.loads((out / "goal_probe_on_run.json").read_text())
    assert {"goal_shift_r", "goal_shift_m", "explore_mean_lateral_r"} <= set(goal) and goal["batches"] == 2
    assert "goal_shift_r" in r.stdout
    # and the loss balance: each term's gradient on each part of the policy, as the run's loss weighs it
    r = subprocess.run([sys.executable, "-m", "mammoth.training.loss_balance", str(out), "--batches", "1"],
                       cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    balance = json.loads((out / "loss_balance.json").read_text())
    assert {"dist", "diff", "plan"} <= set(balance["weighted"]) and balance["weights"]["plan"] == 1.0
    assert balance["weighted"]["plan"]["fusion"] > 0 and "weighted gradient norm" in r.stdout
    # the retention check puts the trained LiDAR encoder beside the readout it started from, on the run's scans
    r = subprocess.run([sys.executable, "-m", "mammoth.evaluation.lidar_retention", str(out), "--train-rows", "8"],
                       cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    kept = json.loads((out / "lidar_retention.json").read_text())
    assert set(kept["encoders"]) == {"readout", "trained_ema", "trained_live", "untrained"}
    assert kept["encoders"]["readout"]["drift_median"] == 0.0 and kept["samples"]["val"] > 0
    assert kept["readout"] == OmegaConf.load(out / "config.yaml").model.encoders.lidar.pretrained_path
    assert "readout head" in r.stdout
    data = list((tmp_path / ".cache" / "mammoth").glob("sim-*/meta.json"))
    meta = json.loads(data[0].read_text())
    assert meta["settings"]["recovery"] == "dart" and meta["anchors"] > 0
    assert meta["settings"]["overrides"]["expert.reactive.side"] == "left"
    # the LiDAR encoder started from a readout fitted on this data, which the run's config names
    readout = OmegaConf.load(out / "config.yaml").model.encoders.lidar.pretrained_path
    assert readout and Path(readout).is_file() and Path(readout).parent.parent == data[0].parent
    # and its goal encoder from one fitted on the distance, which the config names and the checkpoint does not
    goal = OmegaConf.load(out / "config.yaml").model.goal.pretrained_path
    assert goal and Path(goal).is_file() and Path(goal).name.startswith("goal-")
    assert json.loads(Path(goal + ".json").read_text())["final"]["step"] == 2
    assert ckpt["hyper_parameters"]["model"]["goal"]["pretrained_path"] is None
    split = list((tmp_path / ".cache" / "mammoth").glob("sim-*/dataset/splits/*_shard.json"))
    assert split, "validation did not hold out whole worlds"


def test_fine_tuning_rows_get_the_papers_share_of_a_step_budget():
    from mammoth.training.train import apply_finetune_budget

    base, ft = compose_config(["experiment=nomad", "scale=cpu"]), compose_config(["experiment=nomad_ft", "scale=cpu"])
    apply_finetune_budget(base)
    apply_finetune_budget(ft)
    budget = compose_config(["experiment=nomad", "scale=cpu"]).trainer.max_steps
    assert base.trainer.max_steps == budget and ft.trainer.max_steps == round(budget / 6)  # 5 epochs after 30
    paper = compose_config(["experiment=nomad_ft", "scale=paper"])
    apply_finetune_budget(paper)  # epochs, not a step budget: the experiment's own 5 epochs stand
    assert paper.trainer.max_epochs == 5 and paper.trainer.max_steps == -1
    from mammoth.models.builder import ConfigError
    from mammoth.training.config_checks import validate_config

    with pytest.raises(ConfigError, match="finetune_share"):
        validate_config(compose_config(["experiment=nomad", "scale=cpu", "finetune_share=1.5"]))
