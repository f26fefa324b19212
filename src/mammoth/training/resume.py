"""Exact resumption of killed training runs.

Lightning restores the weights, optimiser, scheduler, EMA (it lives in the module) and loop counters, but
not where the data loader was inside an epoch, nor the random state that modality dropout and diffusion
noise draw from. Three pieces close that gap:

* :class:`~mammoth.data.sampling.EpochSeededSampler` draws its order from ``(seed, epoch)`` only, splits it by
  DDP rank and can skip what was consumed, and :class:`~mammoth.data.sampling.ResumableDataLoader` exposes
  that position to Lightning's loader checkpointing;
* :class:`ResumeState` (a callback) counts consumed samples and stores the RNG states of every rank in every
  checkpoint, restoring each rank's own before the first new batch; with several ranks it first reseeds
  each rank differently (``seed + rank``), so their halves of a global batch draw independent masks and noise;
* :class:`AtomicLastCheckpoint` writes ``last.ckpt`` every N steps, at epoch end and when SIGTERM arrives
  (pre-empting schedulers such as SLURM send it), to a temporary name first, so a SIGKILL during the write
  leaves the previous checkpoint intact.
"""

from __future__ import annotations

import logging
import os
import random
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch

# The sampler and loader are data concerns (mammoth.data.sampling); imported here for the callbacks and for
# code that imported them from this module before they moved.
from mammoth.data.sampling import EpochKeyedDataset, EpochSeededSampler, ResumableDataLoader

__all__ = ["AtomicLastCheckpoint", "EpochKeyedDataset", "EpochSeededSampler", "ResumableDataLoader", "ResumeState"]

log = logging.getLogger(__name__)


def _find_sampler(trainer: L.Trainer) -> EpochSeededSampler | None:
    loader = trainer.train_dataloader
    loaders = loader if isinstance(loader, (list, tuple)) else [loader]
    for dl in loaders:
        for s in (getattr(dl, "sampler", None), getattr(getattr(dl, "batch_sampler", None), "sampler", None)):
            if isinstance(s, EpochSeededSampler):
                return s
    return None


def _rng_state() -> dict[str, Any]:
    """RNG states as tensors and plain numbers, so checkpoints stay loadable with ``weights_only=True``."""
    _, keys, pos, has_gauss, cached = np.random.get_state()
    return {
        "torch": torch.get_rng_state(),
        "numpy": {"keys": torch.from_numpy(keys.astype(np.int64)), "pos": int(pos), "has_gauss": int(has_gauss),
                  "cached": float(cached)},
        "python": list(random.getstate()[1]),
    }


def _set_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state(("MT19937", n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["cached"]))
    random.setstate((3, tuple(state["python"]), None))


def _all_gather_objects(obj: Any) -> list[Any]:
    """``obj`` of every rank (a one-element list without a process group)."""
    if not (torch.distributed.is_available() and torch.distributed.is_initialized()):
        return [obj]
    out: list[Any] = [None] * torch.distributed.get_world_size()
    torch.distributed.all_gather_object(out, obj)
    return out


class ResumeState(L.Callback):
    """Counts consumed samples for the sampler and saves/restores the RNG states (see module docstring)."""

    def __init__(self) -> None:
        self._rng_to_restore: dict[str, Any] | None = None

    def setup(self, trainer: L.Trainer, pl_module: L.LightningModule, stage: str) -> None:
        # After the model was built with the same seed on every rank (DDP also broadcasts rank 0's weights):
        # without this, every rank would draw the same dropout masks and noise for its share of the batch.
        if stage == "fit" and trainer.world_size > 1:
            base = int(os.environ.get("PL_GLOBAL_SEED", 0))
            L.seed_everything(base + trainer.global_rank, workers=True, verbose=False)

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx: int) -> None:
        sampler = _find_sampler(trainer)
        if sampler is not None:
            sampler.consumed += trainer.train_dataloader.batch_size or 1

    def on_save_checkpoint(self, trainer: L.Trainer, pl_module: L.LightningModule, checkpoint: dict) -> None:
        # Every rank runs this hook when a checkpoint is saved (rank 0 then writes the file): gather all states.
        states = _all_gather_objects(_rng_state())
        checkpoint["mammoth_rng"] = states[0]
        if len(states) > 1:
            checkpoint["mammoth_rng_ranks"] = states

    def on_load_checkpoint(self, trainer: L.Trainer, pl_module: L.LightningModule, checkpoint: dict) -> None:
        ranks = checkpoint.get("mammoth_rng_ranks")
        if ranks is not None and len(ranks) != trainer.world_size:
            log.warning("checkpoint saved by %d ranks, resumed on %d: RNG streams restart from rank 0's state",
                        len(ranks), trainer.world_size)
            ranks = None
        self._rng_to_restore = ranks[trainer.global_rank] if ranks else checkpoint.get("mammoth_rng")

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx: int) -> None:
        # Restored at the first batch: creating the data iterator and the sanity checks draw from the RNG.
        if self._rng_to_restore is not None:
            _set_rng_state(self._rng_to_restore)
            self._rng_to_restore = None


def save_checkpoint_atomically(trainer: L.Trainer, path: Path) -> None:
    """``trainer.save_checkpoint`` to a temporary name, then renamed over ``path`` (by rank 0), so a kill
    during the write leaves the previous file intact."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    trainer.save_checkpoint(tmp)
    if trainer.is_global_zero:
        os.replace(tmp, path)


class AtomicLastCheckpoint(L.Callback):
    """Keeps ``dirpath/last.ckpt`` current: every ``every_n_train_steps``, at each epoch end and on SIGTERM."""

    def __init__(self, dirpath: str, every_n_train_steps: int = 100, filename: str = "last.ckpt") -> None:
        self.path = Path(dirpath) / filename
        self.every = int(every_n_train_steps)

    def save(self, trainer: L.Trainer) -> None:
        if trainer.sanity_checking or trainer.fast_dev_run:
            return
        save_checkpoint_atomically(trainer, self.path)

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx: int) -> None:
        if trainer.received_sigterm:
            if not trainer.should_stop:
                log.warning("SIGTERM received: saving %s and stopping; resume with ckpt_path=%s", self.path, self.path)
                self.save(trainer)
                trainer.should_stop = True
        elif self.every > 0 and trainer.global_step % self.every == 0:
            self.save(trainer)

    def on_train_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if not trainer.received_sigterm:  # a pre-empted epoch is not finished: keep the mid-epoch checkpoint
            self.save(trainer)
