"""Training-set order that resumes exactly, on one process or split across DDP ranks.

* :class:`EpochSeededSampler` draws the epoch's global order from ``(seed, epoch)`` only, gives each rank the
  strided shard ``order[rank::world]`` (so with ``world`` ranks of batch ``b`` the union of one step's batches
  is the 1-process batch ``b * world`` of the same step), and skips what was consumed before a restart;
* :class:`EpochKeyedDataset` makes per-sample randomness depend on ``(seed, epoch, index)`` only;
* :class:`ResumableDataLoader` exposes the sampler's position to Lightning's loader checkpointing.

The sampler splits by rank itself, so Lightning must not wrap it in a ``DistributedSamplerWrapper``:
``conf/trainer/cpu.yaml`` (the base of every trainer config) sets ``use_distributed_sampler: false``.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from typing import Any

import torch
from torch.utils.data import DataLoader, Sampler


def distributed_world() -> tuple[int, int]:
    """``(world_size, rank)`` of the initialised default process group, else ``(1, 0)``."""
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        return torch.distributed.get_world_size(), torch.distributed.get_rank()
    return 1, 0


class EpochSeededSampler(Sampler[int]):
    """Shuffled (or weighted, with replacement) indices whose order depends only on ``seed`` and the epoch.

    It also counts the samples this rank's training loop has consumed this epoch (:class:`ResumeState`
    reports each finished batch), which is the position a resumed run skips to. Every rank yields the same
    number of indices (the global order is padded by wrapping around), so no rank runs out of batches first.

    Args:
        size: dataset length.
        seed: base seed.
        weights: optional per-index sampling weights (then ``num_samples`` draws with replacement).
        num_samples: samples per epoch over all ranks (default ``size``).
        encode_epoch: yield ``epoch * size + index`` for an :class:`EpochKeyedDataset`.
        num_replicas, rank: the DDP split; None reads the initialised process group when iterating (1, 0
            without one), since Lightning creates the group after the datamodule.
        groups: optional ``[G, g]`` dataset indices: the order is then made of whole rows (``weights``, if
            given, weigh rows: ``[G]``), each yielded as ``g`` consecutive indices and kept together on one
            rank, so a batch of a multiple of ``g`` holds whole groups (``data.frame_groups``: neighbouring
            anchors whose context windows share frames).
    """

    def __init__(self, size: int, seed: int, weights: Sequence[float] | torch.Tensor | None = None,
                 num_samples: int | None = None, encode_epoch: bool = False, num_replicas: int | None = None,
                 rank: int | None = None, groups: torch.Tensor | None = None) -> None:
        if size <= 0:
            raise ValueError("EpochSeededSampler needs a non-empty dataset")
        if (num_replicas is None) != (rank is None):
            raise ValueError("EpochSeededSampler: give num_replicas and rank together (or neither)")
        if num_replicas is not None and not 0 <= int(rank) < int(num_replicas):  # type: ignore[arg-type]
            raise ValueError(f"EpochSeededSampler: rank {rank} outside [0, {num_replicas})")
        self.size, self.seed = int(size), int(seed)
        self.weights = None if weights is None else torch.as_tensor(weights, dtype=torch.double)
        self.groups = None if groups is None else torch.as_tensor(groups, dtype=torch.long)
        self.group = 1 if self.groups is None else int(self.groups.shape[1])
        if self.groups is not None:
            if self.groups.dim() != 2 or len(self.groups) == 0:
                raise ValueError(f"EpochSeededSampler: groups must be a non-empty [G, g] table, got {tuple(self.groups.shape)}")
            if self.weights is not None and len(self.weights) != len(self.groups):
                raise ValueError(f"EpochSeededSampler: {len(self.weights)} weights for {len(self.groups)} groups")
        self.num_samples = int(num_samples or size)
        if self.num_samples % self.group:
            raise ValueError(f"EpochSeededSampler: {self.num_samples} samples per epoch is not a multiple of the "
                             f"group size {self.group}")
        self.num_replicas, self.rank = num_replicas, rank
        self.epoch = 0
        self.consumed = 0  # indices of this rank's shard already trained on this epoch
        self._skip = 0
        self.encode_epoch = encode_epoch

    def world(self) -> tuple[int, int]:
        """``(num_replicas, rank)`` in effect."""
        if self.num_replicas is not None:
            return int(self.num_replicas), int(self.rank)  # type: ignore[arg-type]
        return distributed_world()

    def set_epoch(self, epoch: int) -> None:
        """Called by Lightning at the start of each epoch."""
        self.epoch = int(epoch)

    def skip_next(self, count: int) -> None:
        """Drop the first ``count`` indices of this rank's next iteration (consumed before a restart)."""
        self._skip = int(count)

    def order(self, epoch: int) -> torch.Tensor:
        """The epoch's global order (every rank computes the same one), before sharding."""
        g = torch.Generator().manual_seed(self.seed * 1_000_003 + epoch)
        rows = self.num_samples // self.group
        population = self.size if self.groups is None else len(self.groups)
        if self.weights is not None:
            picked = torch.multinomial(self.weights, rows, replacement=True, generator=g)
        else:
            reps = math.ceil(rows / population)  # more rows than groups: several shuffled passes
            picked = torch.cat([torch.randperm(population, generator=g) for _ in range(reps)])[:rows]
        return picked if self.groups is None else self.groups[picked].reshape(-1)

    def shard(self, epoch: int) -> torch.Tensor:
        """This rank's indices for ``epoch``: ``order[rank::world]`` of the order padded to a multiple of world."""
        world, rank = self.world()
        rows = self.order(epoch).view(-1, self.group)  # a group stays on one rank
        total = math.ceil(len(rows) / world) * world
        if total > len(rows):  # wrap around so every rank has the same length (DistributedSampler does too)
            rows = torch.cat([rows, rows[: total - len(rows)]])
        return rows[rank::world].reshape(-1)

    def __iter__(self) -> Iterator[int]:
        order = self.shard(self.epoch)[self._skip :]
        self.consumed, self._skip = self._skip, 0
        if self.encode_epoch:
            order = order + self.epoch * self.size
        return iter(order.tolist())

    def __len__(self) -> int:
        return math.ceil(self.num_samples // self.group / self.world()[0]) * self.group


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
    the iterator of a resumed run, so the epoch continues with the first batch not yet trained on. The
    position is per rank; every rank has consumed the same count, so rank 0's checkpoint serves all.
    """

    def __init__(self, dataset, sampler: EpochSeededSampler, **kwargs: Any) -> None:
        if not isinstance(sampler, EpochSeededSampler):
            inner = getattr(getattr(sampler, "dataset", None), "_sampler", None)
            if isinstance(inner, EpochSeededSampler):  # Lightning's DistributedSamplerWrapper around ours
                raise TypeError("ResumableDataLoader: Lightning wrapped the EpochSeededSampler in a distributed "
                                "sampler; it splits by rank itself, so set trainer.use_distributed_sampler=false")
            raise TypeError(f"ResumableDataLoader needs an EpochSeededSampler, got {type(sampler).__name__}")
        super().__init__(dataset, sampler=sampler, **kwargs)

    def state_dict(self) -> dict[str, int]:
        return {"epoch": self.sampler.epoch, "consumed": self.sampler.consumed}

    def load_state_dict(self, state: dict[str, int]) -> None:
        self.sampler.set_epoch(state["epoch"])
        self.sampler.skip_next(state["consumed"])
