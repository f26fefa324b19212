"""DDP on CPU (gloo, 2 processes): trains, skips a step whose loss is non-finite on one rank only, checkpoints,
is killed, resumes to the uninterrupted run's weights, and matches a 1-process run with the same global batch."""

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from mammoth.data.sampling import EpochSeededSampler

from .helpers import REPO, small_model_overrides

#: 16 samples, global batch 8: 2 steps per epoch, 2 epochs. No modality or goal dropout, so the runs differ only
#: in their diffusion noise draws (each DDP rank has its own stream, the 1-process run one for all 8 samples).
BASE = ["data=synthetic", "data.train_size=16", "data.val_size=8", "data.points_per_scan=32", "logger=none",
        "trainer.max_epochs=2", "trainer.limit_val_batches=1", "deterministic=true", "trainer.enable_progress_bar=false",
        "callbacks.last.every_n_train_steps=1000", "callbacks.lr_monitor=null", "masking=none", "model.masking.goal_p=0.0",
        *small_model_overrides()]
#: Relative distance allowed between the 2-process and the 1-process weights after 4 steps, measured as
#: |w_ddp - w_1| / |w_1 - w_init| over all policy weights (the noise draws and the per-rank BatchNorm
#: statistics differ: SyncBatchNorm is GPU-only).
TOLERANCE = 0.5


def train(out: Path, world: int, *extra: str) -> subprocess.CompletedProcess:
    trainer = ["trainer=ddp_cpu", f"trainer.devices={world}"] if world > 1 else ["trainer=cpu"]
    nan = ["+callbacks.nan._target_=tests.framework.ddp_helpers.NonFiniteOnRank", "+callbacks.nan.step=1",
           f"+callbacks.nan.rank={world - 1}"]
    env = dict(os.environ, PYTHONPATH=f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}", OMP_NUM_THREADS="1")
    out.mkdir(parents=True, exist_ok=True)
    return subprocess.run([sys.executable, str(REPO / "train.py"), *BASE, *trainer, f"data.batch_size={8 // world}",
                           f"paths.output_dir={out}", f"hydra.run.dir={out}", *nan, *extra],
                          cwd=out, env=env, capture_output=True, text=True, timeout=900)


def policy(ckpt: Path, prefix: str = "policy.") -> dict[str, torch.Tensor]:
    state = torch.load(ckpt, map_location="cpu", weights_only=False)["state_dict"]
    return {k: v.float() for k, v in state.items() if k.startswith(prefix) and v.is_floating_point()}


def test_rank_shards_make_the_one_process_batches():
    one = EpochSeededSampler(37, seed=5, encode_epoch=False)
    two = [EpochSeededSampler(37, seed=5, num_replicas=2, rank=r) for r in (0, 1)]
    for s in (one, *two):
        s.set_epoch(3)
    full, shards = list(one), [list(s) for s in two]
    assert len(shards[0]) == len(shards[1]) == len(two[0]) == 19  # padded by wrapping: equal lengths
    for k in range(4):  # step k of batch 4 per rank == step k of batch 8 on one process
        assert sorted(shards[0][4 * k:4 * k + 4] + shards[1][4 * k:4 * k + 4]) == sorted(full[8 * k:8 * k + 8])
    two[1].skip_next(6)  # resume: each rank skips its own consumed count
    assert list(two[1]) == shards[1][6:]


@pytest.mark.slow
def test_ddp_trains_resumes_and_matches_one_process(tmp_path):
    one = train(tmp_path / "one", 1, "+callbacks.init._target_=tests.framework.ddp_helpers.SaveInitialWeights",
                f"+callbacks.init.path={tmp_path / 'one' / 'init.ckpt'}")
    assert one.returncode == 0, one.stderr[-3000:]
    full = train(tmp_path / "ddp", 2)
    assert full.returncode == 0, full.stderr[-3000:]
    # The NaN on rank 1 skipped the step on both ranks (Hydra's job log per rank; rank 1's has the suffix).
    assert "on another rank" in (tmp_path / "ddp" / "train.log").read_text()
    assert "on this rank" in (tmp_path / "ddp" / "train_ddp_process_1.log").read_text()
    killed = train(tmp_path / "killed", 2, "+callbacks.killer._target_=tests.framework.killer.SignalAtStep",
                   "+callbacks.killer.step=3", "+callbacks.killer.signal_name=SIGKILL",
                   "callbacks.last.every_n_train_steps=3")  # last.ckpt at step 3, then the kill
    last = tmp_path / "killed" / "checkpoints" / "last.ckpt"
    assert killed.returncode == -9, killed.stderr[-3000:]
    assert torch.load(last, map_location="cpu", weights_only=False)["global_step"] == 3
    resumed = train(tmp_path / "killed", 2, f"ckpt_path={last}")
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    ckpts = {n: tmp_path / n / "checkpoints" / "last.ckpt" for n in ("one", "ddp", "killed")}
    steps = {n: torch.load(p, map_location="cpu", weights_only=False)["global_step"] for n, p in ckpts.items()}
    assert steps == {"one": 4, "ddp": 4, "killed": 4}, steps
    # Exact resume under DDP: every rank's data position and RNG stream continue where they stopped.
    a, b = policy(ckpts["ddp"], ""), policy(ckpts["killed"], "")
    assert a.keys() == b.keys()
    worst = max((a[k] - b[k]).abs().max().item() for k in a)
    assert worst < 1e-6, worst
    # Same global batch on one process: same data per step, same init, same schedule; only the noise differs.
    init, w1, w2 = policy(tmp_path / "one" / "init.ckpt"), policy(ckpts["one"]), policy(ckpts["ddp"])
    d12 = sum(((w1[k] - w2[k]) ** 2).sum() for k in w1).sqrt().item()
    moved = sum(((w1[k] - init[k]) ** 2).sum() for k in w1).sqrt().item()
    print(f"|w_ddp - w_1| = {d12:.4g}, |w_1 - w_init| = {moved:.4g}, ratio {d12 / moved:.3f}")
    assert d12 / moved < TOLERANCE, (d12, moved)
