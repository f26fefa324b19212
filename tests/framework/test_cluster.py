"""Cluster launch: a Hydra multirun through submitit, the SLURM launcher config and its pre-emption signal,
and an Optuna search space whose every choice composes into a valid config."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from hydra import compose, initialize_config_dir

from mammoth.training.config_checks import validate_config
from mammoth.training.train import CONF_DIR

from .helpers import REPO, compose_config, small_model_overrides

SMALL = ["data=synthetic", "data.train_size=8", "data.val_size=4", "data.batch_size=4", "data.points_per_scan=32",
         "logger=none", "callbacks.lr_monitor=null", "trainer.enable_progress_bar=false", *small_model_overrides()]


def _env() -> dict[str, str]:
    return dict(os.environ, PYTHONPATH=f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}", OMP_NUM_THREADS="1")


@pytest.mark.slow
def test_two_job_multirun_through_the_submitit_local_launcher(tmp_path):
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher", reason="pip install 'mammoth[slurm]'")
    sweep = tmp_path / "sweep"
    proc = subprocess.run([sys.executable, str(REPO / "train.py"), "-m", "hydra/launcher=submitit_local",
                           f"hydra.sweep.dir={sweep}", "hydra.launcher.timeout_min=10", "seed=0,1",
                           "trainer.max_epochs=1", "trainer.limit_val_batches=1", *SMALL, "data.train_size=4"],
                          cwd=tmp_path, env=_env(), capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    jobs = sorted(p for p in sweep.iterdir() if p.is_dir() and not p.name.startswith("."))
    assert [p.name for p in jobs] == ["0_mammoth", "1_mammoth"], jobs
    seeds = [yaml.safe_load((p / "config.yaml").read_text())["seed"] for p in jobs]
    assert seeds == [0, 1]
    assert all("val/ade" in json.loads((p / "metrics.json").read_text()) for p in jobs)
    assert list((sweep / ".submitit").glob("*/*_result.pkl")), "the jobs did not run through submitit"


def test_slurm_launcher_config_composes_with_the_preemption_signal():
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher", reason="pip install 'mammoth[slurm]'")
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose("config", overrides=["hydra/launcher=mammoth_slurm", "data=synthetic"], return_hydra_config=True)
    launcher = cfg.hydra.launcher
    assert launcher._target_.endswith("SlurmLauncher")
    assert launcher.signal_delay_s >= 60 and launcher.timeout_min == 1440
    assert "SIGUSR2" in cfg.preemption_signals  # submitit's sbatch --signal=USR2@<signal_delay_s>


@pytest.mark.slow
def test_sigusr2_stops_training_like_sigterm(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, str(REPO / "train.py"), *SMALL, f"paths.output_dir={out}",
                           "trainer.max_epochs=3", "callbacks.last.every_n_train_steps=1000",
                           "+callbacks.killer._target_=tests.framework.killer.SignalAtStep", "+callbacks.killer.step=2",
                           "+callbacks.killer.signal_name=SIGUSR2", "+callbacks.killer.at=start"],
                          cwd=tmp_path, env=_env(), capture_output=True, text=True, timeout=600)
    assert proc.returncode == 143, proc.stderr[-3000:]
    import torch

    assert torch.load(out / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)["global_step"] == 3


def test_optuna_search_space_names_real_axes():
    space = yaml.safe_load(Path(CONF_DIR, "hydra", "sweeper", "mammoth_optuna.yaml").read_text())
    assert space["direction"] == "minimize"
    for key, spec in space["params"].items():
        assert spec.startswith("choice(") and spec.endswith(")"), spec
        for choice in (c.strip().strip('"') for c in spec[len("choice("):-1].split(",")):
            validate_config(compose_config([f"{key}={choice}"]))  # composes and passes the config checks
