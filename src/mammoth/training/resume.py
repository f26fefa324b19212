"""Exact resumption of killed training runs.

Lightning restores the weights, optimiser, scheduler, EMA (it lives in the module) and loop counters, but
not where the data loader was inside an epoch, nor the random state that modality dropout and diffusion
noise draw from. Three pieces close that gap:

* :class:`EpochSeededSampler` draws its order from ``(seed, epoch)`` only and can skip what was consumed,
  and :class:`ResumableDataLoader` exposes that position to Lightning's loader checkpointing;
* :class:`ResumeState` (a callback) counts consumed samples and stores the RNG states in every checkpoint,
  restoring them before the first new batch;
* :class:`AtomicLastCheckpoint` writes ``last.ckpt`` every N steps, at epoch end and when SIGTERM arrives
  (pre-empting schedulers such as SLURM send it), to a temporary name first, so a SIGKILL during the write
  leaves the previous checkpoint intact.
"""

from __future__ import annotations

import logging
import os
import random
from pathlib import Path
from typing import Any, Iterator, Sequence

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Sampler

log = logging.getLogger(__name__)


class EpochSeededSampler(Sampler[int]):
    """Shuffled (or weighted, with replacement) indices whose order depends only on ``seed`` and the epoch.

    It also counts the samples the training loop has consumed this epoch (:class:`ResumeState` reports each
    finished batch), which is the position a resumed run skips to.

    Args:
        size: dataset length.
        seed: base seed.
        weights: optional per-index sampling weights (then ``num_samples`` draws with replacement).
        num_samples: samples per epoch (default ``size``).
        encode_epoch: yield ``epoch * size + index`` for an :class:`EpochKeyedDataset`.
    """

    def __init__(self, size: int, seed: int, weights: Sequence[float] | torch.Tensor | None = None,
                 num_samples: int | None = None, encode_epoch: bool = False) -> None:
        if size <= 0:
            raise ValueError("EpochSeededSampler needs a non-empty dataset")
        self.size, self.seed = int(size), int(seed)
        self.weights = None if weights is None else torch.as_tensor(weights, dtype=torch.double)
        self.num_samples = int(num_samples or size)
        self.epoch = 0
        self.consumed = 0
        self._skip = 0
        self.encode_epoch = encode_epoch

    def set_epoch(self, epoch: int) -> None:
        """Called by Lightning at the start of each epoch."""
        self.epoch = int(epoch)

    def skip_next(self, count: int) -> None:
        """Drop the first ``count`` indices of the next iteration (already consumed before a restart)."""
        self._skip = int(count)

    def order(self, epoch: int) -> torch.Tensor:
        g = torch.Generator().manual_seed(self.seed * 1_000_003 + epoch)
        if self.weights is not None:
            return torch.multinomial(self.weights, self.num_samples, replacement=True, generator=g)
        return torch.randperm(self.size, generator=g)[: self.num_samples]

    def __iter__(self) -> Iterator[int]:
        order = self.order(self.epoch)[self._skip :]
        self.consumed, self._skip = self._skip, 0
        if self.encode_epoch:
            order = order + self.epoch * self.size
        return iter(order.tolist())

    def __len__(self) -> int:
        return self.num_samples


class EpochKeyedDataset(torch.utils.data.Dataset):
    """Lets per-sample randomness depend on ``(seed, epoch, index)`` only, never on a worker's RNG stream.

    Paired with ``EpochSeededSampler(..., encode_epoch=True)``, which yields ``epoch * len + index``: the
    wrapper splits the key and sets ``epoch`` on the wrapped dataset(s) before reading the sample, so a run
    resumed mid-epoch draws the same goals and point subsets as the uninterrupted run.
    """

    def __init__(self, base: torch.utils.data.Dataset) -> None:
        self.base = base
        self.children = list(getattr(base, "datasets", [base]))

    def __len__(self) -> int:
        return len(self.base)

    def __getitem__(self, key: int):
        epoch, index = divmod(int(key), len(self.base))
        for child in self.children:
            child.epoch = epoch
        return self.base[index]


class ResumableDataLoader(DataLoader):
    """A DataLoader over an :class:`EpochSeededSampler` that Lightning saves and restores mid-epoch.

    Lightning stores ``state_dict()`` in every checkpoint and calls ``load_state_dict`` before it creates
    the iterator of a resumed run, so the epoch continues with the first batch not yet trained on.
    """

    def __init__(self, dataset, sampler: EpochSeededSampler, **kwargs: Any) -> None:
        if not isinstance(sampler, EpochSeededSampler):
            raise TypeError("ResumableDataLoader needs an EpochSeededSampler")
        super().__init__(dataset, sampler=sampler, **kwargs)

    def state_dict(self) -> dict[str, int]:
        return {"epoch": self.sampler.epoch, "consumed": self.sampler.consumed}

    def load_state_dict(self, state: dict[str, int]) -> None:
        self.sampler.set_epoch(state["epoch"])
        self.sampler.skip_next(state["consumed"])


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


class ResumeState(L.Callback):
    """Counts consumed samples for the sampler and saves/restores the RNG states (see module docstring)."""

    def __init__(self) -> None:
        self._rng_to_restore: dict[str, Any] | None = None

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx: int) -> None:
        sampler = _find_sampler(trainer)
        if sampler is not None:
            sampler.consumed += trainer.train_dataloader.batch_size or 1

    def on_save_checkpoint(self, trainer: L.Trainer, pl_module: L.LightningModule, checkpoint: dict) -> None:
        checkpoint["mammoth_rng"] = _rng_state()

    def on_load_checkpoint(self, trainer: L.Trainer, pl_module: L.LightningModule, checkpoint: dict) -> None:
        self._rng_to_restore = checkpoint.get("mammoth_rng")

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx: int) -> None:
        # Restored at the first batch: creating the data iterator and the sanity checks draw from the RNG.
        if self._rng_to_restore is not None:
            _set_rng_state(self._rng_to_restore)
            self._rng_to_restore = None


class AtomicLastCheckpoint(L.Callback):
    """Keeps ``dirpath/last.ckpt`` current: every ``every_n_train_steps``, at each epoch end and on SIGTERM."""

    def __init__(self, dirpath: str, every_n_train_steps: int = 100, filename: str = "last.ckpt") -> None:
        self.path = Path(dirpath) / filename
        self.every = int(every_n_train_steps)

    def save(self, trainer: L.Trainer) -> None:
        if trainer.sanity_checking or trainer.fast_dev_run:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(f".{self.path.name}.tmp")
        trainer.save_checkpoint(tmp)
        if trainer.is_global_zero:
            os.replace(tmp, self.path)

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
