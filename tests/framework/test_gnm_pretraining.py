"""Table I's NoMaD pair end to end on a fresh clone with no dataset at hand: `experiment=nomad` builds the GNM-format
stand-in corpus and trains a couple of steps on it, then `experiment=nomad_ft` starts from that checkpoint and
fine-tunes a couple of steps on the robot (simulator) data."""

import json
import os
import subprocess
import sys

import pytest
import yaml

from .helpers import REPO, small_model_overrides

#: a few seconds of driving in one small world for each dataset (the robot data's and the stand-in's)
TINY_DATA = ["++data.prepare.minutes=0.25", "++data.prepare.worlds=1", "++data.prepare.rgb_width=64",
             "++data.prepare.rgb_height=48", "++data.prepare.overrides={world.half_extent: 10.0}",
             "++data.prepare.biomes=[clear_trail]", "++data.prepare.workers=1", "++data.prepare.progress=false",
             "data.batch_size=2", "data.val_fraction=0.3"]
TINY_TRAIN = ["trainer.max_steps=2", "trainer.val_check_interval=2", "trainer.limit_val_batches=1", "logger=csv"]


def _train(args, root, out):
    env = dict(os.environ, MAMMOTH_ROOT=str(root), OMP_NUM_THREADS="1", MUJOCO_GL="egl")
    r = subprocess.run([sys.executable, str(REPO / "train.py"), *args, f"hydra.run.dir={out}"], cwd=root, env=env,
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    return r


@pytest.mark.slow
def test_nomad_trains_on_the_gnm_stand_in_and_nomad_ft_fine_tunes_it_on_the_robot_data(tmp_path):
    common = [*TINY_DATA, *TINY_TRAIN, *small_model_overrides()]
    base = tmp_path / "runs" / "nomad"
    _train(["experiment=nomad", *common], tmp_path, base)
    ckpt = base / "checkpoints" / "last.ckpt"
    assert ckpt.is_file() and "val/ade" in json.loads((base / "metrics.json").read_text())
    cfg = yaml.safe_load((base / "config.yaml").read_text())
    assert cfg["data"]["prepare"]["_target_"].endswith("ensure_gnm_standin") and cfg["model"]["modalities"] == ["rgb"]
    cache = tmp_path / ".cache" / "mammoth"
    assert [p.name[:4] for p in cache.iterdir()] == ["gnm-"]  # GNM-format data only, no robot data made
    manifest = json.loads(next(cache.glob("gnm-*/dataset/manifest.json")).read_text())
    assert manifest["kind"] == "gnm" and manifest["cost_available"] is False

    ft = tmp_path / "runs" / "nomad_ft"
    r = _train(["experiment=nomad_ft", f"init_from={ckpt}", *common], tmp_path, ft)
    assert f"initialised policy weights from {ckpt}" in r.stderr + r.stdout
    assert (ft / "checkpoints" / "last.ckpt").is_file() and "val/ade" in json.loads((ft / "metrics.json").read_text())
    cfg = yaml.safe_load((ft / "config.yaml").read_text())
    assert cfg["data"]["prepare"]["_target_"].endswith("ensure_embedded_dataset") and cfg["init_from"] == str(ckpt)
    assert sorted(p.name[:4] for p in cache.iterdir()) == ["gnm-", "sim-"]  # fine-tuned on the robot data
