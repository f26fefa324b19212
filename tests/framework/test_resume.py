"""A training process killed mid-epoch resumes to the same weights as an uninterrupted run."""

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from .helpers import REPO, small_model_overrides

BASE = [
    "data=synthetic", "data.train_size=24", "data.batch_size=4", "data.points_per_scan=32", "logger=none",
    "trainer.max_epochs=2", "trainer.limit_val_batches=1", "deterministic=true", "callbacks.last.every_n_train_steps=1",
    "callbacks.lr_monitor=null", *small_model_overrides(),
]


def run(out: Path, *extra: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}", OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, str(REPO / "train.py"), *BASE, f"paths.output_dir={out}", *extra],
                          cwd=out.parent, env=env, capture_output=True, text=True, timeout=600)


def weights(ckpt: Path) -> dict[str, torch.Tensor]:
    state = torch.load(ckpt, map_location="cpu", weights_only=False)["state_dict"]
    return {k: v for k, v in state.items() if k.startswith(("policy.", "ema."))}


@pytest.mark.slow
@pytest.mark.parametrize(
    "sig,extra,saved_step",
    [
        # SIGKILL cannot be caught: the run relies on the checkpoint written after every step.
        ("SIGKILL", ["+callbacks.killer.at=end"], 8),
        # SIGTERM (pre-emption) arrives during step 9 with no periodic checkpoint due: the run saves, then exits 143.
        ("SIGTERM", ["+callbacks.killer.at=start", "callbacks.last.every_n_train_steps=1000"], 9),
    ],
)
def test_killed_run_resumes_to_the_same_weights(tmp_path, sig, extra, saved_step):
    full = run(tmp_path / "full")
    assert full.returncode == 0, full.stderr[-2000:]
    # 6 batches per epoch: step 8 is in the middle of the second epoch.
    killed = run(tmp_path / "killed", "+callbacks.killer._target_=tests.framework.killer.SignalAtStep",
                 "+callbacks.killer.step=8", f"+callbacks.killer.signal_name={sig}", *extra)
    assert killed.returncode == (-9 if sig == "SIGKILL" else 143), killed.stderr[-2000:]
    last = tmp_path / "killed" / "checkpoints" / "last.ckpt"
    assert torch.load(last, map_location="cpu", weights_only=False)["global_step"] == saved_step
    assert not list(last.parent.glob(".*tmp*")), "a temporary checkpoint was left behind"
    resumed = run(tmp_path / "killed", f"ckpt_path={last}")
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    a = weights(tmp_path / "full" / "checkpoints" / "last.ckpt")
    b = weights(last)
    assert torch.load(last, map_location="cpu", weights_only=False)["global_step"] == 12
    assert a.keys() == b.keys()
    worst = max((a[k].float() - b[k].float()).abs().max().item() for k in a)
    assert worst < 1e-6, worst
