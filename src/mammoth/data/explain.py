"""How much of a dataset's turning can its LiDAR scans explain? (``mammoth-data explain``)

In exploration mode (goal masked) a policy can learn only the turns its sensors show. Before spending an
hour of training, this probe asks the data directly: a ridge regression from a bird's-eye histogram of the
anchor scan's raised points (what stands in the way) to the lateral offset of the last label waypoint,
fitted on the training split and scored on the held-out split. It reports the share of labels that turn
more than ``turn_threshold_m``, the direction agreement on those (0.5 is chance) and the correlation.

Low agreement says the histogram does not explain the turns. The likely cause is labels that turn for
reasons no scan shows (a goal the sensors cannot see, a random cost field, a random choice of side in front
of an obstacle), which no encoder or schedule fixes; a learned encoder may see more than this histogram, so
the figure is a quick first check, not a bound.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mammoth.data.storage import StoredDataset, load_or_make_split, open_dataset, split_masks


@dataclass(frozen=True)
class ProbeConfig:
    """Histogram and probe settings (vehicle frame: x forward, y left, z up, metres)."""

    x_range: tuple[float, float] = (0.0, 8.0)    # what the 2 s label horizon can drive into
    y_range: tuple[float, float] = (-4.0, 4.0)
    cell_m: float = 0.5
    min_height_m: float = 0.25                   # points above this count as standing in the way
    ridge: float = 100.0
    turn_threshold_m: float = 0.3                # |lateral offset of the last waypoint| that counts as a turn
    horizon: int = 8                             # label waypoints (the last one is probed)


def obstacle_histogram(points: np.ndarray, cfg: ProbeConfig) -> np.ndarray:
    """``points [P, >=3]`` -> flattened ``log1p`` counts of raised points per BEV cell, x-major
    (``[nx * ny]``; cell ``(i, j)`` covers ``x_range[0] + i * cell_m`` and ``y_range[0] + j * cell_m``)."""
    nx = int(round((cfg.x_range[1] - cfg.x_range[0]) / cfg.cell_m))
    ny = int(round((cfg.y_range[1] - cfg.y_range[0]) / cfg.cell_m))
    p = np.asarray(points, np.float64)
    raised = p[np.isfinite(p[:, :3]).all(1) & (p[:, 2] > cfg.min_height_m)] if len(p) else p
    hist, _, _ = np.histogram2d(raised[:, 0], raised[:, 1], bins=[nx, ny], range=[cfg.x_range, cfg.y_range]) \
        if len(raised) else (np.zeros((nx, ny)), None, None)
    return np.log1p(hist).ravel()


def turn_probe(train_x: np.ndarray, train_y: np.ndarray, val_x: np.ndarray, val_y: np.ndarray,
               cfg: ProbeConfig) -> dict[str, Any]:
    """Ridge regression of lateral offsets ``y`` on features ``x`` (standardised on the training rows);
    scores of the held-out rows: ``turn_agreement`` (sign agreement where ``|y| > turn_threshold_m``,
    None without such rows), ``correlation``, ``turn_share`` and the counts."""
    if len(train_y) < 2 or len(val_y) < 1:
        raise ValueError(f"the probe needs >= 2 training and >= 1 held-out samples, got {len(train_y)} and {len(val_y)}")
    mu, sd = train_x.mean(0), train_x.std(0) + 1e-6
    a = np.c_[(train_x - mu) / sd, np.ones(len(train_x))]
    b = np.c_[(val_x - mu) / sd, np.ones(len(val_x))]
    reg = cfg.ridge * np.eye(a.shape[1])
    reg[-1, -1] = 0.0  # the intercept is not shrunk
    w = np.linalg.solve(a.T @ a + reg, a.T @ train_y)
    pred = b @ w
    turn = np.abs(val_y) > cfg.turn_threshold_m
    agreement = float(np.mean(np.sign(pred[turn]) == np.sign(val_y[turn]))) if turn.any() else None
    corr = float(np.corrcoef(pred, val_y)[0, 1]) if len(val_y) > 1 and pred.std() > 0 and val_y.std() > 0 else None
    return {"train_samples": int(len(train_y)), "val_samples": int(len(val_y)), "val_turning": int(turn.sum()),
            "turn_share": float(turn.mean()), "turn_agreement": agreement, "correlation": corr}


def dataset_features(ds: StoredDataset, val_blocks: list[list[int]], cfg: ProbeConfig
                     ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per split (``train``, ``val``): histogram features and last-waypoint lateral offsets of every anchor
    whose scan is non-empty."""
    block = int((ds.manifest.get("split") or {}).get("block_frames", 40))
    masks = split_masks(ds, val_blocks, block)
    out: dict[str, tuple[list, list]] = {"train": ([], []), "val": ([], [])}
    for shard, is_val in zip(ds.shards, masks):
        valid = np.asarray(shard.array("waypoint_valid"))
        if not shard.has("points"):
            continue
        off = np.asarray(shard.array("point_offsets"))
        pts, wp = shard.array("points"), shard.array("waypoints")
        for k in np.nonzero(valid)[0]:
            a, b = int(off[k]), int(off[k + 1])
            if b <= a:
                continue
            xs, ys = out["val" if is_val[k] else "train"]
            xs.append(obstacle_histogram(pts[a:b], cfg))
            ys.append(float(wp[k, min(cfg.horizon, wp.shape[1]) - 1, 1]))
    return {s: (np.array(x, np.float64).reshape(len(x), -1), np.array(y, np.float64)) for s, (x, y) in out.items()}


def explain_dataset(path: str | Path, split_seed: int = 0, val_fraction: float = 0.15, split_unit: str = "shard",
                    cfg: ProbeConfig | None = None) -> dict[str, Any]:
    """Run the probe on a stored dataset folder with its (stored or new) split; returns the scores and
    the settings."""
    cfg = cfg or ProbeConfig()
    ds = open_dataset(path)
    if not any(sh.has("points") for sh in ds.shards):
        raise ValueError(f"{path}: the dataset stores no LiDAR points, so there is nothing to probe")
    feats = dataset_features(ds, load_or_make_split(ds, split_seed, val_fraction, split_unit), cfg)
    (tx, ty), (vx, vy) = feats["train"], feats["val"]
    return {"dataset": str(path), "split_unit": split_unit, "val_fraction": val_fraction,
            **turn_probe(tx, ty, vx, vy, cfg), "settings": asdict(cfg)}
