"""Every experiment trains and validates one step through the real entry point; bad configs fail fast."""

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from mammoth.training.module import MammothModule

from .helpers import REPO, compose_config

EXPERIMENTS = sorted(
    str(p.relative_to(REPO / "conf" / "experiment").with_suffix("")) for p in (REPO / "conf" / "experiment").rglob("*.yaml")
)
FAST = ["data=synthetic", "trainer.fast_dev_run=true", "logger=none", "data.batch_size=2", "data.points_per_scan=64"]


def train(args, tmp_path, check=True):
    env = dict(os.environ, MAMMOTH_ROOT=str(tmp_path), OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, str(REPO / "train.py"), *args], cwd=tmp_path, env=env,
                          capture_output=True, text=True, check=False, timeout=600)


@pytest.fixture(scope="module")
def nomad_checkpoints(tmp_path_factory):
    """Checkpoints for the *_ft rows (stand-ins for released weights) written by the real module class."""
    out = {}
    d = tmp_path_factory.mktemp("ckpt")
    for exp in ("nomad", "flownav"):
        cfg = compose_config([f"experiment={exp}"])
        module = MammothModule(cfg.model, cfg.loss, cfg.optim, cfg.ema)
        path = d / f"{exp}.ckpt"
        torch.save({"state_dict": module.state_dict()}, path)
        out[exp] = path
    return out


@pytest.mark.slow
@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_experiment_runs_one_train_and_val_step(experiment, tmp_path, nomad_checkpoints):
    args = [f"experiment={experiment}", *FAST]
    if experiment.endswith("_ft"):
        args.append(f"init_from={nomad_checkpoints[experiment.removesuffix('_ft')]}")
    if experiment == "ablation/pretrained":
        # The real loading code reads a local file; make one in torchvision's format (no download).
        from torchvision.models import efficientnet_b0

        weights = tmp_path / "efficientnet_b0.pth"
        torch.save(efficientnet_b0(weights=None).state_dict(), weights)
        args.append(f"model.encoders.rgb.pretrained_path={weights}")
        args.append(f"model.encoders.thermal.pretrained_path={weights}")
    proc = train(args, tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    metrics = list(Path(tmp_path, "outputs").rglob("metrics.json"))
    assert metrics, "the run wrote no metrics.json"
    assert "val/ade" in metrics[0].read_text()


@pytest.mark.parametrize(
    "override,needle",
    [
        ("model.fusion.top_k=20", "model.fusion.top_k"),
        ("model.modalities=[rgb,sonar]", "unknown modality 'sonar'"),
        ("model.masking.joint_p=1.5", "model.masking.joint_p"),
        ("model.ranking=cost heuristic=off", "model.ranking=cost"),
        ("loss.alpha=-1", "loss.alpha"),
        ("experiment=nomad_ft", "init_from"),
        ("ckpt_path=/nonexistent.ckpt", "ckpt_path"),
    ],
)
def test_bad_config_fails_before_training_naming_the_key(override, needle, tmp_path):
    proc = train([*FAST, *override.split()], tmp_path)
    assert proc.returncode != 0
    assert needle in proc.stderr, proc.stderr[-2000:]
    assert "Epoch 0" not in proc.stderr
