"""LightningDataModule mixing preprocessed datasets with weights and a fixed, stored 80/20 split."""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
from torch.utils.data import ConcatDataset, DataLoader, Dataset, Subset

from mammoth.data.dataset import DEFAULT_MAX_POINTS, FRAME_KEY_DATASET, GoalConfig, MammothDataset, collate
from mammoth.data.sampling import EpochKeyedDataset, EpochSeededSampler, ResumableDataLoader
from mammoth.data.stats import CLIP_WARNING_SHARE
from mammoth.data.storage import SPLIT_UNITS, load_or_make_split, open_dataset

log = logging.getLogger("mammoth.data")


def _plain(value: Any) -> Any:
    """OmegaConf containers -> plain Python (Hydra passes DictConfig/ListConfig)."""
    try:
        from omegaconf import DictConfig, ListConfig, OmegaConf

        if isinstance(value, (DictConfig, ListConfig)):
            return OmegaConf.to_container(value, resolve=True)
    except ImportError:  # pragma: no cover - omegaconf ships with hydra
        pass
    return value


def _as_entries(value: Any) -> list[dict[str, Any]]:
    """Normalise dataset specs: a path, a list of paths, or a list of ``{path, weight}``."""
    value = _plain(value)
    if value is None:
        return []
    if isinstance(value, (str, Path)):
        value = [value]
    if isinstance(value, Mapping):
        value = [value]
    out = []
    for entry in value:
        entry = _plain(entry)
        if isinstance(entry, (str, Path)):
            out.append({"path": str(entry), "weight": 1.0})
        elif isinstance(entry, Mapping) and "path" in entry:
            out.append({"path": str(entry["path"]), "weight": float(entry.get("weight", 1.0))})
        else:
            raise ValueError(f"dataset entry {entry!r} must be a path or a mapping with 'path' (and 'weight')")
    return out


#: ``data.prepare`` keys a recipe scale sets for generated (simulator) data
GENERATION_SETTINGS = frozenset({"minutes", "worlds", "recovery", "expert_goals", "labels", "lidar_points", "rgb_width",
                                 "rgb_height", "thermal_width", "thermal_height", "night_share", "biomes", "seed"})


def evenly_spaced(size: int, count: int) -> list[int]:
    """``count`` distinct indices of ``range(size)`` spread evenly over it (all of them if ``count >= size``)."""
    if count >= size:
        return list(range(size))
    return [int(i * size // count) for i in range(count)]


class MammothDataModule(L.LightningDataModule):
    """Batches from one or more preprocessed datasets, following :mod:`mammoth.data.batch`.

    Args:
        datasets: list of ``{path, weight}`` (or plain paths); each dataset is drawn with probability
            proportional to its weight, whatever its size.
        batch_size, num_workers: DataLoader settings.
        context, horizon: frames of context per sample and waypoints per label.
        context_spacing: frames between context frames.
        goal: NoMaD goal sampling (:class:`GoalConfig` fields).
        split_seed, val_fraction: per-dataset split; stored in the dataset folder so it stays fixed.
        split_unit: ``block`` (10 s blocks of every bag, the paper's 80/20) or ``shard`` (whole bags held out:
            validation on worlds or drives never trained on).
        max_points: LiDAR points kept per scan (evenly strided subset, random phase when training); the
            paper's 48,000 by default, a recipe may lower it (the log says how many points it drops).
        include_depth: add the optional ``depth`` and ``depth_available`` keys; every dataset must store
            depth (FlowNav's prior), else setup fails naming it.
        samples_per_epoch: training samples per epoch (default: the size of all training splits).
        turn_weight: turn-weighted sampling (0 = off, the paper's uniform draw): a training sample whose last
            label waypoint lies ``y`` metres to the side is drawn ``1 + turn_weight * min(|y| / turn_scale_m, 1)``
            times as often (within its dataset, whose mixture weight is unchanged), so the few anchors where
            the expert turns for an obstacle are not drowned by straight driving.
        turn_scale_m: lateral offset at which the turn weight saturates.
        frame_groups: build training batches from groups of this many neighbouring anchors of one run (1 =
            independent draws, the paper's). Their context windows share ``context - 1`` frames, which the
            policy encodes once (``model.dedup_frames``): a batch of 16 in groups of 4 encodes 28 frames
            instead of 64, at the price of 4 independent draws per batch instead of 16.
        val_samples: validate on this many held-out samples evenly spaced over the whole split (None = all).
            The validation split is read in order, one world after another, so ``trainer.limit_val_batches``
            alone would validate on the first held-out worlds only.
        prepare: optional hook run in ``prepare_data()`` that returns dataset paths (added with weight
            1): a callable, or a Hydra node with ``_target_`` (instantiated then).
        verify: check dataset checksums when opening.
    """

    def __init__(
        self,
        datasets: Sequence[Any] | None = None,
        batch_size: int = 100,
        num_workers: int = 4,
        context: int = 4,
        horizon: int = 8,
        context_spacing: int = 1,
        goal: Mapping[str, Any] | GoalConfig | None = None,
        split_seed: int = 0,
        val_fraction: float = 0.2,
        split_unit: str = "block",
        max_points: int = DEFAULT_MAX_POINTS,
        include_depth: bool = False,
        samples_per_epoch: int | None = None,
        turn_weight: float = 0.0,
        turn_scale_m: float = 1.0,
        val_samples: int | None = None,
        frame_groups: int = 1,
        prepare: Any = None,
        verify: bool = True,
        pin_memory: bool = False,
        persistent_workers: bool = False,
        drop_last: bool = True,
        seed: int = 0,
    ) -> None:
        super().__init__()
        self.seed = int(seed)
        self.entries = _as_entries(datasets)
        self.batch_size, self.num_workers = int(batch_size), int(num_workers)
        self.context, self.horizon, self.context_spacing = int(context), int(horizon), int(context_spacing)
        goal = _plain(goal)
        self.goal = goal if isinstance(goal, GoalConfig) else GoalConfig.from_dict(goal)
        self.split_seed, self.val_fraction = int(split_seed), float(val_fraction)
        if split_unit not in SPLIT_UNITS:
            raise ValueError(f"data.split_unit={split_unit!r}; allowed {list(SPLIT_UNITS)}")
        self.split_unit = split_unit
        self.max_points, self.include_depth = int(max_points), bool(include_depth)
        self.samples_per_epoch = samples_per_epoch
        if turn_weight < 0 or turn_scale_m <= 0:
            raise ValueError(f"data.turn_weight={turn_weight} must be >= 0 and data.turn_scale_m={turn_scale_m} > 0")
        self.turn_weight, self.turn_scale_m = float(turn_weight), float(turn_scale_m)
        if val_samples is not None and int(val_samples) < 1:
            raise ValueError(f"data.val_samples={val_samples} must be >= 1 (or null for the whole split)")
        self.val_samples = None if val_samples is None else int(val_samples)
        if int(frame_groups) < 1 or int(batch_size) % int(frame_groups):
            raise ValueError(f"data.frame_groups={frame_groups} must be >= 1 and divide data.batch_size={batch_size}")
        self.frame_groups = int(frame_groups)
        self._train_groups: torch.Tensor | None = None
        self.prepare = prepare
        self.verify = verify
        self.pin_memory, self.persistent_workers, self.drop_last = pin_memory, persistent_workers, drop_last
        self._prepared: list[dict[str, Any]] | None = None
        self.train_set: ConcatDataset | None = None
        self.val_set: Dataset | None = None
        self._train_weights: torch.Tensor | None = None
        self._action: list[dict[str, Any]] = []

    # ------------------------------------------------------------------------------------ hook
    def _run_prepare(self) -> list[dict[str, Any]]:
        if self.prepare is None:
            return []
        hook = _plain(self.prepare)
        if callable(hook):
            result = hook()
        elif isinstance(hook, Mapping) and "_target_" in hook:
            from hydra.utils import instantiate

            result = instantiate(hook)
            if callable(result):  # a `_partial_: true` node
                result = result()
        elif isinstance(hook, Mapping) and set(hook) <= GENERATION_SETTINGS:
            # a recipe scale (conf/scale/*.yaml) sizes the simulator data it generates; a data config with
            # nothing to generate (data=gnm, data=bags: prepare null) keeps its own datasets
            log.info("data.prepare: this data config generates nothing; the scale's generation settings %s do "
                     "not apply", sorted(hook))
            return []
        elif isinstance(hook, (str, Path, list, tuple)):
            result = hook  # already resolved to dataset paths (e.g. instantiated eagerly by Hydra)
        else:
            raise ValueError(f"data.prepare must be callable or a node with _target_, got {hook!r}")
        return _as_entries(result)

    def prepare_data(self) -> None:
        """Run the ``prepare`` hook (e.g. build the embedded simulator dataset)."""
        self._prepared = self._run_prepare()

    def all_entries(self) -> list[dict[str, Any]]:
        """Configured datasets plus those the prepare hook returned."""
        if self._prepared is None:
            # setup() without prepare_data() (other ranks, or direct use): hooks must be idempotent
            self._prepared = self._run_prepare()
        return self.entries + self._prepared

    # ------------------------------------------------------------------------------------ setup
    def setup(self, stage: str | None = None) -> None:
        """Open, verify and split every dataset."""
        if self.train_set is not None:
            return
        entries = self.all_entries()
        if not entries:
            raise ValueError("MammothDataModule: no datasets configured (data.datasets is empty, no prepare hook)")
        trains, vals, weights = [], [], []
        for n_ds, e in enumerate(entries):
            path = Path(e["path"])
            if not path.exists():
                raise FileNotFoundError(f"dataset {path} does not exist; run `mammoth-data preprocess` first")
            stored = open_dataset(path, verify=self.verify)
            val_blocks = load_or_make_split(stored, self.split_seed, self.val_fraction, self.split_unit)
            kw = {"context": self.context, "horizon": self.horizon, "context_spacing": self.context_spacing,
                  "goal": self.goal, "max_points": self.max_points, "include_depth": self.include_depth,
                  "seed": self.split_seed}
            tr = MammothDataset(stored, "train", val_blocks, **kw)
            va = MammothDataset(stored, "val", val_blocks, **kw)
            tr.key_base = va.key_base = n_ds * FRAME_KEY_DATASET  # frame keys never collide across datasets
            log.info("dataset %s: %d train / %d val samples (weight %g)", path, len(tr), len(va), e["weight"])
            self._report(path, tr)
            if len(tr) == 0:
                log.warning("dataset %s has no training samples", path)
                continue
            trains.append(tr)
            vals.append(va)
            self._action.append({"name": stored.name, "path": str(path), **tr.action})
            weights.append(self._sample_weights(tr, float(e["weight"])))
        if not trains:
            raise ValueError("MammothDataModule: none of the datasets has training samples")
        self.train_set = ConcatDataset(trains)
        self.val_set = ConcatDataset([v for v in vals if len(v)]) if any(len(v) for v in vals) else None
        if self.val_set is not None and self.val_samples is not None and self.val_samples < len(self.val_set):
            self.val_set = Subset(self.val_set, evenly_spaced(len(self.val_set), self.val_samples))
        self._train_weights = torch.cat(weights)
        if self.frame_groups > 1:
            self._train_groups, self._train_weights = self._groups(trains, self._train_weights)

    def _groups(self, trains: list[MammothDataset], weights: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Rows of ``frame_groups`` neighbouring anchors over all training splits (global indices) and their
        draw weights: each row the mean of its members', rescaled so every dataset keeps its mixture weight."""
        rows, row_w, offset = [], [], 0
        for tr in trains:
            local = torch.as_tensor(tr.neighbour_groups(self.frame_groups), dtype=torch.long)
            w = weights[offset: offset + len(tr)]
            if len(local) == 0:
                raise ValueError(f"dataset {tr.stored.root}: no run has {self.frame_groups} consecutive anchors "
                                 "for data.frame_groups; lower it")
            gw = w[local].mean(1)
            rows.append(local + offset)
            row_w.append(gw / gw.sum() * w.sum())
            offset += len(tr)
        groups = torch.cat(rows)
        log.info("frame groups: %d rows of %d neighbouring anchors (a batch of %d holds %d independent draws)",
                 len(groups), self.frame_groups, self.batch_size, self.batch_size // self.frame_groups)
        return groups, torch.cat(row_w)

    def _sample_weights(self, train: MammothDataset, dataset_weight: float) -> torch.Tensor:
        """Sampling weights of one training split, summing to ``dataset_weight`` (uniform, or turn-weighted)."""
        w = np.ones(len(train))
        if self.turn_weight > 0:
            lateral = train.label_lateral()
            w = 1.0 + self.turn_weight * np.minimum(lateral / self.turn_scale_m, 1.0)
            log.info("turn-weighted sampling: %.1f%% of samples turn >= %.2f m and get %.1f%% of the draws",
                     100 * np.mean(lateral >= self.turn_scale_m), self.turn_scale_m,
                     100 * w[lateral >= self.turn_scale_m].sum() / w.sum())
        return torch.as_tensor(w / w.sum() * dataset_weight, dtype=torch.double)

    def _report(self, path: Path, train: MammothDataset) -> None:
        """Log what the training split holds: known-cost share, points dropped by the cap, label clipping."""
        s = train.summary()
        a, pts = s["action"], s["points"]
        log.info("dataset %s: %.1f%% of training waypoint costs are known (the rest leave the cost loss)",
                 path, 100 * s["cost_valid_share"])
        log.info("dataset %s: waypoints normalised by %.3f m per step (max speed %.2f m/s, %s, x %.3f s); "
                 "label speed median %.2f, max %.2f m/s", path, a["step_m"], a["max_speed_mps"], a["origin"],
                 a["sample_period_s"], a["label_speed_p50_mps"], a["label_speed_max_mps"])
        if a["clip_fraction"] > 0:
            level = logging.WARNING if a["clip_fraction"] > CLIP_WARNING_SHARE else logging.INFO
            log.log(level, "dataset %s: %.3f%% of waypoint steps are faster than max speed %.2f m/s and are clipped "
                    "to +-1 (fastest %.2f m/s); if that is many, raise max_speed_mps in its source config and re-run "
                    "preprocessing", path, 100 * a["clip_fraction"], a["max_speed_mps"], a["label_speed_max_mps"])
        log.info("dataset %s: LiDAR scans hold up to %d points (mean %.0f); data.max_points=%d drops %.1f%% of "
                 "points (%.1f%% of scans subsampled)", path, pts["max"], pts["mean"], self.max_points,
                 100 * pts["dropped_fraction"], 100 * pts["capped_scans"])

    def action_normalisation(self) -> list[dict[str, Any]]:
        """Per training dataset (in order): its name and waypoint normalisation (``step_m``, max speed, origin,
        clip share), from the manifests. Opens the datasets (runs ``prepare``) on first use."""
        self.setup("fit")
        return [dict(a) for a in self._action]

    def displacement_statistics(self) -> dict[str, list[float]]:
        """Mean (``center``) and standard deviation (``spread``) per axis of the normalised label displacements
        over every training anchor (``model.action.standardise``). Opens the datasets on first use."""
        self.setup("fit")
        assert self.train_set is not None
        total, squares, count = np.zeros(2), np.zeros(2), 0
        for ds in self.train_set.datasets:
            t, q, n = ds.displacement_moments()
            total, squares, count = total + t, squares + q, count + n
        if count == 0:
            raise ValueError("MammothDataModule: no training label to standardise the displacements with")
        mean = total / count
        std = np.sqrt(np.maximum(squares / count - mean ** 2, 0.0))
        return {"center": [float(v) for v in mean], "spread": [float(max(v, 1e-3)) for v in std]}

    # ------------------------------------------------------------------------------------ loaders
    def _loader(self, dataset: Any, sampler: Any = None, drop_last: bool = False, resumable: bool = False) -> DataLoader:
        cls = ResumableDataLoader if resumable else DataLoader
        return cls(
            dataset,
            batch_size=self.batch_size,
            sampler=sampler,
            num_workers=self.num_workers,
            collate_fn=collate,
            pin_memory=self.pin_memory,
            persistent_workers=self.persistent_workers and self.num_workers > 0,
            drop_last=drop_last,
        )

    def train_dataloader(self) -> DataLoader:
        """Weighted mixture of the training splits (sampled with replacement)."""
        self.setup("fit")
        assert self.train_set is not None and self._train_weights is not None
        n = int(self.samples_per_epoch or len(self.train_set))
        # Epoch-seeded weighted sampling, split by DDP rank, resumable mid-epoch (mammoth.data.sampling).
        if self.frame_groups > 1:  # whole groups per epoch, and batches of whole groups (batch_size divides)
            n = max(self.frame_groups, n // self.frame_groups * self.frame_groups)
        sampler = EpochSeededSampler(len(self.train_set), self.seed, weights=self._train_weights, num_samples=n,
                                     encode_epoch=True, groups=self._train_groups)
        drop = self.drop_last and n >= self.batch_size
        return self._loader(EpochKeyedDataset(self.train_set), sampler, drop_last=drop, resumable=True)

    def val_dataloader(self) -> DataLoader | list:
        """All validation splits in order."""
        self.setup("validate")
        return self._loader(self.val_set) if self.val_set is not None else []

    def test_dataloader(self) -> DataLoader | list:
        """The held-out 20% (the paper's train/test split)."""
        return self.val_dataloader()


HookType = Callable[[], Any]
