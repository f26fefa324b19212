"""Torch dataset over one stored dataset folder, and the collate function producing the batch contract.

A sample is anchored at a frame with valid waypoints. Its context is the ``context`` frames ending at
the anchor (``context_spacing`` frames apart, oldest first). **Context frames before the start of the
anchor's run (or outside the shard) are marked unavailable for every modality and zero-filled**, so
the policy masks them exactly like dropped modalities; samples are never excluded for that reason.

Goals are drawn at load time as NoMaD does: the goal offset is uniform over
``min_goal_distance..max_goal_distance`` frames ahead (limited to the run), plus, with negative mining,
one extra outcome "negative": a goal frame from another run, with ``action_valid`` False and distance
``max_goal_distance``.

Labels: costs are normalised with percentiles of the **training** frames of the split in use; a waypoint
whose IMU window was not covered (and every cost of a dataset without IMU) has ``cost_valid`` False and is
left out of the cost channel of the loss. ``action_scale`` is the dataset's platform step scale (max speed x
waypoint period, from the manifest). With ``include_depth`` a dataset must store depth (FlowNav's prior);
frames without it are marked in ``depth_available``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from mammoth.data.batch import MODALITIES
from mammoth.data.labels import LabelConfig, cost_statistics, normalise_cost
from mammoth.data.stats import point_drop, stored_action_normalisation
from mammoth.data.storage import StoredDataset, split_masks

#: LiDAR points kept per scan by default: the paper's (and the simulator's Livox pattern's) 48,000
DEFAULT_MAX_POINTS = 48000
#: ``frame_key`` = key_base + shard * FRAME_KEY_SHARD + frame: room for 2**24 frames per shard (a 4 Hz
#: bag of 48 days) and, with ``FRAME_KEY_DATASET`` per dataset, 2**16 shards per dataset
FRAME_KEY_SHARD = 1 << 24
FRAME_KEY_DATASET = 1 << 40

_MOD_INDEX = {m: i for i, m in enumerate(MODALITIES)}


@dataclass
class GoalConfig:
    """NoMaD-style goal sampling (``goal`` block of the data configs)."""

    #: goal offsets in frames ahead of the anchor, inclusive (NoMaD: 0..20)
    min_goal_distance: int = 0
    max_goal_distance: int = 20
    #: add the "negative" outcome: a goal image from a different run
    negative_mining: bool = True

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None) -> GoalConfig:
        return cls(**dict(data or {}))


class MammothDataset(Dataset):
    """Samples of one :class:`StoredDataset` restricted to the train or validation split."""

    def __init__(
        self,
        stored: StoredDataset,
        split: str,
        val_blocks: list[list[int]],
        *,
        context: int = 4,
        horizon: int = 8,
        context_spacing: int = 1,
        goal: GoalConfig | None = None,
        max_points: int = DEFAULT_MAX_POINTS,
        include_depth: bool = False,
        seed: int = 0,
    ) -> None:
        if split not in ("train", "val"):
            raise ValueError(f"split must be 'train' or 'val', got {split!r}")
        m = stored.manifest
        if horizon > int(m["num_waypoints"]):
            raise ValueError(f"{stored.root}: stores {m['num_waypoints']} waypoints, horizon {horizon} requested")
        self.stored, self.split = stored, split
        self.context, self.horizon, self.spacing = context, horizon, context_spacing
        self.goal = goal or GoalConfig()
        self.max_points, self.include_depth, self.seed = max_points, include_depth, seed
        self.epoch = 0
        self.key_base = 0  # added to every frame_key: the datamodule gives each dataset its own range
        self.size = int(m["image_size"])
        if include_depth and not any(sh.has("depth") for sh in stored.shards):
            raise ValueError(
                f"dataset {stored.root} ({stored.name}) has no depth (no shard stores depth.npy), but this row "
                "trains on the depth prior (data.include_depth=true, FlowNav): its depth token would see only "
                "zeros. Preprocess the dataset with a depth topic (topics.depth in the source config) or a "
                "depth_model, or leave this dataset out of the row")
        unknown = float(m.get("cost_unknown_value", 0.0))
        block = int((m.get("split") or {}).get("block_frames", 40))
        masks = split_masks(stored, val_blocks, block)
        valids = [np.asarray(shard.array("waypoint_valid")) for shard in stored.shards]
        raws = [np.asarray(shard.array("cost_raw")) for shard in stored.shards]
        # cost percentiles from the training frames of the split in use (both splits share them), so no
        # validation label shapes the training targets; GNM imports have none (cost unknown)
        train_raw = [r[v & ~mk] for r, v, mk in zip(raws, valids, masks)]
        # only the settings cost_statistics reads: other label keys differ between manifest versions
        stored_labels = ((m.get("preprocess") or {}).get("labels")) or {}
        labels = LabelConfig.from_dict({k: stored_labels[k] for k in ("cost_percentiles", "cost_band_hz", "cost_window_s")
                                        if k in stored_labels})
        stats = cost_statistics(np.concatenate([t.reshape(-1) for t in train_raw]) if train_raw else np.zeros(0), labels)
        self.cost_stats = stats
        self.action = stored_action_normalisation(m, [sh.array("waypoints") for sh in stored.shards], valids,
                                                  str(stored.root))
        self.action_scale = np.float32(self.action["step_m"])
        anchors, costs, cost_known, run_keys, pool_frames, pool_runs = [], [], [], [], [], []
        for si, shard in enumerate(stored.shards):
            valid = valids[si]
            in_split = masks[si] if split == "val" else ~masks[si]
            idx = np.nonzero(valid & in_split)[0]
            anchors.append(np.stack([np.full(len(idx), si), idx], axis=1))
            costs.append(normalise_cost(raws[si], stats, unknown))
            cost_known.append(np.isfinite(raws[si]) & (stats is not None))
            run = np.asarray(shard.array("run_id"))
            rk = np.where(run >= 0, si * (1 << 20) + run, -1)
            run_keys.append(rk)
            # negatives come from this split only, so validation images never serve as training goals
            usable = np.nonzero((rk >= 0) & in_split)[0]
            pool_frames.append(np.stack([np.full(len(usable), si), usable], axis=1))
            pool_runs.append(rk[usable])
        self.anchors = np.concatenate(anchors).astype(np.int64) if anchors else np.zeros((0, 2), np.int64)
        self.costs, self.cost_known = costs, cost_known
        self._all_frames = np.concatenate(pool_frames) if pool_frames else np.zeros((0, 2), np.int64)
        self._all_runs = np.concatenate(pool_runs) if pool_runs else np.zeros(0, np.int64)
        self._run_keys = run_keys
        self._n_runs = len(np.unique(self._all_runs))

    def __len__(self) -> int:
        return len(self.anchors)

    def displacement_moments(self) -> tuple[np.ndarray, np.ndarray, int]:
        """Sum and sum of squares per axis (x, y) of the label displacements of this split's anchors, divided
        by the platform step and clipped to +-1 as :class:`~mammoth.models.actions.ActionCodec` encodes them,
        and their count (for ``model.action.standardise``)."""
        total, squares, count = np.zeros(2), np.zeros(2), 0
        for si, shard in enumerate(self.stored.shards):
            idx = self.anchors[self.anchors[:, 0] == si, 1]
            if not len(idx):
                continue
            w = np.asarray(shard.array("waypoints"))[idx, : self.horizon].astype(np.float64)
            d = np.clip(np.diff(w, axis=1, prepend=np.zeros_like(w[:, :1])) / float(self.action_scale), -1.0, 1.0)
            total += d.sum(axis=(0, 1))
            squares += (d ** 2).sum(axis=(0, 1))
            count += d.shape[0] * d.shape[1]
        return total, squares, count

    # ------------------------------------------------------------------------------------------ helpers
    def _rng(self, index: int) -> np.random.Generator:
        if self.split == "val":
            return np.random.default_rng([self.seed, index])
        # (seed, epoch, index): goals and point subsets differ across epochs yet do not depend on which
        # worker reads a sample, so a run resumed mid-epoch sees exactly the samples it would have seen.
        # ``epoch`` is set by mammoth.data.sampling.EpochKeyedDataset.
        return np.random.default_rng([self.seed, self.epoch, index])

    def _image(self, si: int, name: str, i: int, channels: int) -> np.ndarray:
        shard = self.stored.shards[si]
        if not shard.has(name):
            return np.zeros((channels, self.size, self.size), np.uint8)
        return np.ascontiguousarray(shard.array(name)[i].transpose(2, 0, 1))

    def neighbour_groups(self, size: int) -> np.ndarray:
        """``[G, size]`` rows of anchor indices ``(s, k), (s, k + spacing), ...``: anchors of this split and of
        one run whose context windows overlap in ``context - 1`` frames (for ``data.frame_groups``). Every
        anchor with enough successors starts a row."""
        if size < 1:
            raise ValueError(f"group size {size} must be >= 1")
        rows = []
        for si, shard in enumerate(self.stored.shards):
            at = np.full(shard.num_frames + (size - 1) * self.spacing + 1, -1, np.int64)
            mine = np.nonzero(self.anchors[:, 0] == si)[0]
            at[self.anchors[mine, 1]] = mine
            k = self.anchors[mine, 1]
            run = np.append(self._run_keys[si], np.full(len(at) - shard.num_frames, -2))
            members = np.stack([at[k + j * self.spacing] for j in range(size)], axis=1)
            same_run = np.stack([run[k + j * self.spacing] == run[k] for j in range(size)], axis=1)
            rows.append(members[(members >= 0).all(1) & same_run.all(1)])
        return np.concatenate(rows) if rows else np.zeros((0, size), np.int64)

    def frame_key(self, si: int, i: int) -> int:
        """The id of frame ``i`` of shard ``si`` in the batch's ``frame_key`` (unique over the datamodule's
        datasets once each has its ``key_base``)."""
        return self.key_base + si * FRAME_KEY_SHARD + i

    def _points(self, si: int, i: int) -> np.ndarray:
        shard = self.stored.shards[si]
        off = shard.array("point_offsets")
        a, b = int(off[i]), int(off[i + 1])
        pts = shard.array("points")
        n = b - a
        if n > self.max_points:
            # evenly strided subset (random phase when training): keeps the scan's spatial coverage,
            # reads one contiguous range and costs no sort, unlike a random choice without replacement. The
            # phase depends on the frame and epoch only, so a frame two samples share is the same scan in both.
            phase = float(np.random.default_rng([self.seed, self.epoch, si, i]).random()) \
                if self.split == "train" else 0.0
            sel = ((np.arange(self.max_points) + phase) * (n / self.max_points)).astype(np.int64)
            # gather whole 16-byte points as one complex128 each: ~15x faster than 2-D fancy indexing
            rows = np.ascontiguousarray(pts[a:b]).view(np.complex128).reshape(-1) if not pts.flags.c_contiguous \
                else pts[a:b].view(np.complex128).reshape(-1)
            return rows[np.minimum(sel, n - 1)].view(np.float32).reshape(-1, 4)
        return np.array(pts[a:b], np.float32)

    # ------------------------------------------------------------------------------------------ item
    def __getitem__(self, index: int) -> dict[str, Any]:
        si, k = (int(v) for v in self.anchors[index])
        shard = self.stored.shards[si]
        rng = self._rng(index)
        run = self._run_keys[si]
        n = shard.num_frames
        K, S = self.context, self.size
        avail_all = shard.array("available")
        rgb = np.zeros((K, 3, S, S), np.uint8)
        thermal = np.zeros((K, 1, S, S), np.uint8)
        depth = np.zeros((K, 1, S, S), np.uint8) if self.include_depth else None
        velocity = np.zeros((K, 1), np.float32)
        available = np.zeros((len(MODALITIES), K), bool)
        depth_ok = np.zeros(K, bool)
        points: list[np.ndarray] = []
        keys = np.full(K, -1, np.int64)
        vel_all = shard.array("velocity")
        for j in range(K):
            i = k - (K - 1 - j) * self.spacing
            if i < 0 or i >= n or run[i] != run[k]:
                points.append(np.zeros((0, 4), np.float32))
                continue
            av = np.asarray(avail_all[i])
            available[:, j] = av
            keys[j] = self.frame_key(si, i)
            if av[_MOD_INDEX["rgb"]]:
                rgb[j] = self._image(si, "rgb", i, 3)
            if av[_MOD_INDEX["thermal"]]:
                thermal[j] = self._image(si, "thermal", i, 1)
            if depth is not None and shard.has("depth") and bool(shard.array("depth_available")[i]):
                depth[j] = self._image(si, "depth", i, 1)
                depth_ok[j] = True
            points.append(self._points(si, i) if av[_MOD_INDEX["lidar"]] else np.zeros((0, 4), np.float32))
            if av[_MOD_INDEX["velocity"]]:
                velocity[j, 0] = float(vel_all[i])
        available[_MOD_INDEX["lidar"]] &= np.array([len(p) > 0 for p in points])

        goal_rgb, goal_ok, distance, action_valid = self._goal(si, k, run, rng)
        item = {
            "rgb": rgb,
            "thermal": thermal,
            "lidar": points,
            "velocity": velocity,
            "available": available,
            "frame_key": keys,
            "goal_rgb": goal_rgb,
            "goal_available": goal_ok,
            "waypoints": np.asarray(shard.array("waypoints")[k, : self.horizon], np.float32),
            "cost": self.costs[si][k, : self.horizon].astype(np.float32),
            "cost_valid": np.asarray(self.cost_known[si][k, : self.horizon], bool),
            "action_scale": self.action_scale,
            "distance": np.float32(distance),
            "action_valid": action_valid,
        }
        if depth is not None:
            item["depth"] = depth
            item["depth_available"] = depth_ok
        return item

    def summary(self) -> dict[str, Any]:
        """What this split holds, for the training log: samples, known-cost share, LiDAR points the
        ``max_points`` cap drops, and the waypoint normalisation."""
        known = [ck[self.anchors[self.anchors[:, 0] == si, 1], : self.horizon] for si, ck in enumerate(self.cost_known)]
        total = sum(k.size for k in known)
        offsets = [np.asarray(sh.array("point_offsets")) for sh in self.stored.shards]
        return {"samples": len(self), "cost_valid_share": sum(int(k.sum()) for k in known) / total if total else 0.0,
                "points": point_drop(offsets, self.max_points), "action": self.action}

    def label_lateral(self) -> np.ndarray:
        """Per sample, the lateral offset (m, robot frame) of its last label waypoint: how far the expert's
        plan turns away from straight ahead (for turn-weighted sampling)."""
        out = np.zeros(len(self), np.float32)
        for si, shard in enumerate(self.stored.shards):
            rows = np.nonzero(self.anchors[:, 0] == si)[0]
            if len(rows):
                wp = np.asarray(shard.array("waypoints"))
                out[rows] = np.abs(wp[self.anchors[rows, 1], self.horizon - 1, 1])
        return out

    def _has_other_run(self, run_key: int) -> bool:
        # runs are disjoint, so with two or more runs there is always another one
        return self._n_runs >= 2

    def _negative(self, run_key: int, rng: np.random.Generator) -> tuple[int, int]:
        """A random usable frame from another run (rejection sampling, exhaustive fallback)."""
        for _ in range(16):
            j = int(rng.integers(len(self._all_runs)))
            if self._all_runs[j] != run_key:
                break
        else:
            cand = np.nonzero(self._all_runs != run_key)[0]
            j = int(cand[int(rng.integers(len(cand)))])
        return int(self._all_frames[j][0]), int(self._all_frames[j][1])

    def _goal(self, si: int, k: int, run: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, bool, float, bool]:
        g = self.goal
        n = len(run)
        end = k
        while end + 1 < n and end + 1 - k <= g.max_goal_distance and run[end + 1] == run[k]:
            end += 1
        lo, hi = g.min_goal_distance, min(g.max_goal_distance, end - k)
        n_pos = max(0, hi - lo + 1)
        can_negative = g.negative_mining and self._has_other_run(run[k])
        outcomes = n_pos + (1 if can_negative else 0)
        if outcomes == 0:
            return np.zeros((3, self.size, self.size), np.uint8), False, 0.0, True
        pick = int(rng.integers(outcomes))
        if pick < n_pos:
            gs, gi, distance, action_valid = si, k + lo + pick, float(lo + pick), True
        else:
            gs, gi = self._negative(run[k], rng)
            distance, action_valid = float(g.max_goal_distance), False
        ok = bool(self.stored.shards[gs].has("rgb") and self.stored.shards[gs].array("available")[gi, 0])
        img = self._image(gs, "rgb", gi, 3) if ok else np.zeros((3, self.size, self.size), np.uint8)
        return img, ok, distance, action_valid


def _stack(arrays: Sequence[np.ndarray], shared: bool) -> torch.Tensor:
    """Stack equally shaped arrays into one tensor, allocated in shared memory inside loader workers
    (as torch's default collate does) so handing the batch to the main process copies nothing."""
    first = np.asarray(arrays[0])
    shape = (len(arrays), *first.shape)
    out = torch.empty(shape, dtype=_TORCH_DTYPES[first.dtype])
    if shared:
        out.share_memory_()
    np.stack(arrays, out=out.numpy())
    return out


def _cat(arrays: Sequence[np.ndarray], shared: bool) -> torch.Tensor:
    total = sum(len(a) for a in arrays)
    out = torch.empty((total, 4), dtype=torch.float32)
    if shared:
        out.share_memory_()
    if total:
        np.concatenate(arrays, out=out.numpy())
    return out


_TORCH_DTYPES = {np.dtype(np.uint8): torch.uint8, np.dtype(np.float32): torch.float32,
                 np.dtype(np.bool_): torch.bool, np.dtype(np.int64): torch.int64}


def collate(items: Sequence[Mapping[str, Any]]) -> dict[str, torch.Tensor]:
    """Stack samples into the batch contract of :mod:`mammoth.data.batch` (LiDAR flattened)."""
    shared = torch.utils.data.get_worker_info() is not None
    B = len(items)
    K = items[0]["rgb"].shape[0]
    pts = [np.asarray(p, np.float32) for it in items for p in it["lidar"]]
    counts = np.fromiter((len(p) for p in pts), np.int64, count=len(pts))
    frame = torch.from_numpy(np.repeat(np.arange(B * K, dtype=np.int64), counts))

    def stack(key: str) -> torch.Tensor:
        return _stack([it[key] for it in items], shared)

    batch = {
        "rgb": stack("rgb"),
        "thermal": stack("thermal"),
        "lidar_points": _cat(pts, shared),
        "lidar_frame": frame,
        "velocity": stack("velocity"),
        "available": stack("available"),
        "goal_rgb": stack("goal_rgb"),
        "goal_available": torch.tensor([bool(it["goal_available"]) for it in items], dtype=torch.bool),
        "waypoints": stack("waypoints"),
        "cost": stack("cost"),
        "cost_valid": stack("cost_valid"),
        "action_scale": torch.tensor([float(it["action_scale"]) for it in items], dtype=torch.float32),
        "distance": torch.tensor([float(it["distance"]) for it in items], dtype=torch.float32),
        "action_valid": torch.tensor([bool(it["action_valid"]) for it in items], dtype=torch.bool),
    }
    if all("frame_key" in it for it in items):
        batch["frame_key"] = stack("frame_key")
    if all("depth" in it for it in items):
        batch["depth"] = stack("depth")
        if all("depth_available" in it for it in items):
            batch["depth_available"] = stack("depth_available")
    return batch
