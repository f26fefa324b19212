"""How much of a dataset's turn its current LiDAR scans show: a small CNN trained on the scan alone.

``mammoth-scan-ceiling DATASET`` grids every anchor's current scan into a bird's-eye view (log point counts
of obstacle-height, ground and canopy returns per cell), trains a small CNN from that grid and the current
speed to the waypoint label, and scores it on the held-out worlds (the shard split that ``scale=cpu``
validates on). It does so twice:

* ``signed``: the waypoints themselves. Its held-out r on the last waypoint's lateral offset is what any
  policy trained on these labels can hope to read from a single scan.
* ``magnitude``: the absolute waypoints. Its r on the size of the last lateral offset says whether the scan
  shows *that* the driver turns.

A magnitude r well above the signed r means the scans show when the driver turns but not to which side:
the side comes from something no input shows (the reactive driver's ``expert.reactive.side=last`` is such
a thing), and a policy fitted to such labels averages left and right into straight ahead. Measured on the
40-minute cpu-recipe data with plan labels, after 1,000 steps: side ``last`` signed 0.103, magnitude
0.449; ``reactive_left`` signed 0.471, magnitude 0.568 (report/cpu/left_run). Nothing here is part of a
policy.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from mammoth.evaluation.scan_geometry import GeometrySettings, height_above_ground

#: The two readouts :func:`scan_ceiling` trains (see the module docstring)
TARGETS = ("signed", "magnitude")


@dataclass(frozen=True)
class GridSettings:
    """The bird's-eye grid of one scan (robot frame: x forward, y left, z up; metres). The local ground and
    the obstacle height band are the scan-geometry reference's (``heights``)."""

    forward_m: float = 12.0         # x in [0, forward_m)
    half_width_m: float = 8.0       # y in [-half_width_m, half_width_m)
    cell_m: float = 0.25
    heights: GeometrySettings = field(default_factory=GeometrySettings)

    def __post_init__(self) -> None:
        if self.cell_m <= 0 or self.forward_m < self.cell_m or self.half_width_m * 2 < self.cell_m:
            raise ValueError(f"bad grid settings {self}: cell_m > 0 and the grid at least one cell each way")

    @property
    def shape(self) -> tuple[int, int]:
        """Cells along x and y."""
        return int(self.forward_m / self.cell_m), int(2 * self.half_width_m / self.cell_m)


@dataclass(frozen=True)
class FitSettings:
    """How each readout is trained (AdamW on random mini-batches of the training anchors)."""

    steps: int = 1000
    batch_size: int = 64
    lr: float = 1e-3
    weight_decay: float = 1e-4
    eval_every: int = 250
    eval_rows: int = 1500          # rows of each split scored at an evaluation (all when fewer)
    turn_m: float = 0.5            # |last lateral offset| above this counts as a turn (side agreement)
    seed: int = 0


def bev_grid(points: np.ndarray, s: GridSettings) -> np.ndarray:
    """One scan ``[P, >=3]`` -> ``[3, X, Y]`` float32: ``log1p`` of the returns per cell at obstacle height,
    on the ground and in the canopy, relative to the scan's local ground height."""
    nx, ny = s.shape
    grid = np.zeros((3, nx, ny), np.float32)
    if len(points) == 0:
        return grid
    p = np.asarray(points, np.float32)
    height = height_above_ground(torch.tensor(p), s.heights).numpy()  # a copy: scans may be read-only memmaps
    ix = np.floor(p[:, 0] / s.cell_m).astype(np.int64)
    iy = np.floor((p[:, 1] + s.half_width_m) / s.cell_m).astype(np.int64)
    inside = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
    bands = (
        (height > s.heights.obstacle_height_m) & (height < s.heights.obstacle_max_height_m),
        height <= s.heights.obstacle_height_m,
        height >= s.heights.obstacle_max_height_m,
    )
    for c, band in enumerate(bands):
        sel = inside & band
        np.add.at(grid[c], (ix[sel], iy[sel]), 1.0)
    return np.log1p(grid)


@dataclass
class ScanSamples:
    """Every labelled anchor's current-scan grid, speed and waypoints, and which are held out."""

    grids: np.ndarray      # [N, 3, X, Y] float32
    speed: np.ndarray      # [N] float32, m/s
    waypoints: np.ndarray  # [N, T, 2] float32, metres, robot frame
    val: np.ndarray        # [N] bool

    def __post_init__(self) -> None:
        n = len(self.grids)
        if not (len(self.speed) == len(self.waypoints) == len(self.val) == n):
            raise ValueError(f"scan samples disagree in length: grids {n}, speed {len(self.speed)}, waypoints "
                             f"{len(self.waypoints)}, val {len(self.val)}")
        for split, rows in (("training", ~self.val), ("held-out", self.val)):
            if int(rows.sum()) < 2:
                raise ValueError(f"scan ceiling needs at least 2 {split} anchors, got {int(rows.sum())}")


def load_scan_samples(root: str | Path, grid: GridSettings, horizon: int = 8, seed: int = 0,
                      val_fraction: float = 0.15, split_unit: str = "shard") -> ScanSamples:
    """The anchors of the preprocessed dataset at ``root`` with the split a training run with these
    ``data.*`` settings uses (:func:`~mammoth.data.storage.load_or_make_split`)."""
    from mammoth.data.batch import MODALITIES
    from mammoth.data.storage import load_or_make_split, open_dataset, split_masks

    ds = open_dataset(root)
    if horizon > int(ds.manifest["num_waypoints"]):
        raise ValueError(f"{root}: stores {ds.manifest['num_waypoints']} waypoints, horizon {horizon} requested")
    blocks = load_or_make_split(ds, seed, val_fraction, split_unit)
    masks = split_masks(ds, blocks, int((ds.manifest.get("split") or {}).get("block_frames", 40)))
    grids, speed, waypoints, val = [], [], [], []
    for shard, held_out in zip(ds.shards, masks):
        valid = np.asarray(shard.array("waypoint_valid"))
        wp, vel = np.asarray(shard.array("waypoints")), np.asarray(shard.array("velocity"))
        offsets, points = np.asarray(shard.array("point_offsets")), shard.array("points")
        lidar = np.asarray(shard.array("available"))[:, MODALITIES.index("lidar")]
        for i in np.nonzero(valid)[0]:
            scan = np.asarray(points[offsets[i]:offsets[i + 1]]) if lidar[i] else np.zeros((0, 4), np.float32)
            grids.append(bev_grid(scan, grid))
            speed.append(float(vel[i]))
            waypoints.append(wp[i, :horizon, :2])
            val.append(bool(held_out[i]))
    if not grids:
        raise ValueError(f"{root}: no anchor has a waypoint label")
    return ScanSamples(np.stack(grids), np.asarray(speed, np.float32), np.stack(waypoints).astype(np.float32),
                       np.asarray(val, bool))


class ScanNet(nn.Module):
    """Four conv-BN-ReLU-pool blocks over the grid, then an MLP with the speed appended."""

    def __init__(self, outputs: int, width: int = 64) -> None:
        super().__init__()

        def block(cin: int, cout: int) -> nn.Module:
            return nn.Sequential(nn.Conv2d(cin, cout, 3, padding=1), nn.BatchNorm2d(cout), nn.ReLU(), nn.MaxPool2d(2, ceil_mode=True))

        self.features = nn.Sequential(block(3, 16), block(16, 32), block(32, width), block(width, width),
                                      nn.AdaptiveAvgPool2d((3, 4)), nn.Flatten())
        self.head = nn.Sequential(nn.Linear(width * 12 + 1, 256), nn.ReLU(), nn.Linear(256, outputs))

    def forward(self, grid: torch.Tensor, speed: torch.Tensor) -> torch.Tensor:
        return self.head(torch.cat([self.features(grid), speed[:, None]], 1))


def _pearson(a: np.ndarray, b: np.ndarray) -> float:
    if a.std() < 1e-9 or b.std() < 1e-9:  # a constant readout or label correlates with nothing
        return 0.0
    return float(np.corrcoef(a, b)[0, 1])


def fit_readout(samples: ScanSamples, target: str, fit: FitSettings, progress: bool = False) -> dict:
    """Train one :class:`ScanNet` on the training anchors for ``target`` (:data:`TARGETS`) and score it on
    both splits every ``fit.eval_every`` steps: r of the last waypoint's lateral offset (signed, or its
    size), the spread of that prediction against the label's, and (signed) the share of held-out turns
    whose side it gets right. The summary is the last evaluation: nothing is chosen on held-out rows."""
    if target not in TARGETS:
        raise ValueError(f"target={target!r}; allowed {list(TARGETS)}")
    g = torch.Generator().manual_seed(fit.seed)
    torch.manual_seed(fit.seed)
    labels = torch.from_numpy(samples.waypoints.reshape(len(samples.waypoints), -1))
    if target == "magnitude":
        labels = labels.abs()
    grids, speed = torch.from_numpy(samples.grids), torch.from_numpy(samples.speed)
    train = torch.from_numpy(np.nonzero(~samples.val)[0])
    mean, std = labels[train].mean(0), labels[train].std(0).clamp_min(1e-6)
    net = ScanNet(labels.shape[1])
    opt = torch.optim.AdamW(net.parameters(), lr=fit.lr, weight_decay=fit.weight_decay)
    lateral = labels.shape[1] - 1  # the last waypoint's y
    rows = {split: torch.from_numpy(np.nonzero(mask)[0][: fit.eval_rows]) for split, mask in
            (("train", ~samples.val), ("val", samples.val))}

    def evaluate(step: int) -> dict:
        net.eval()
        out: dict = {"step": step}
        with torch.no_grad():
            for split, idx in rows.items():
                pred = (net(grids[idx], speed[idx]) * std + mean)[:, lateral].numpy()
                true = labels[idx, lateral].numpy()
                out[f"{split}_r"] = _pearson(pred, true)
                out[f"{split}_pred_std_m"], out[f"{split}_label_std_m"] = float(pred.std()), float(true.std())
                if target == "signed":
                    turns = np.abs(true) > fit.turn_m
                    out[f"{split}_turns"] = int(turns.sum())
                    out[f"{split}_side_agreement"] = (float((np.sign(pred[turns]) == np.sign(true[turns])).mean())
                                                      if turns.any() else None)
        net.train()
        return out

    from tqdm.auto import tqdm

    curve = []
    bar = tqdm(range(1, fit.steps + 1), desc=f"scan ceiling ({target})", disable=not progress)
    for step in bar:
        pick = train[torch.randint(0, len(train), (fit.batch_size,), generator=g)]
        loss = ((net(grids[pick], speed[pick]) - (labels[pick] - mean) / std) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step % fit.eval_every == 0 or step == fit.steps:
            curve.append(evaluate(step))
            bar.set_postfix(val_r=round(curve[-1]["val_r"], 3))
    return {"target": target, "final": curve[-1], "curve": curve}


def scan_ceiling(samples: ScanSamples, fit: FitSettings, progress: bool = False) -> dict:
    """Both readouts of :data:`TARGETS` and the samples they were fitted on."""
    return {"samples": {"train": int((~samples.val).sum()), "val": int(samples.val.sum())},
            "fit": asdict(fit), **{t: fit_readout(samples, t, fit, progress) for t in TARGETS}}


def main(argv: list[str] | None = None) -> None:
    """``mammoth-scan-ceiling DATASET``: print and write the two readouts' held-out scores."""
    from mammoth.data.storage import atomic_write_json

    parser = argparse.ArgumentParser(prog="mammoth-scan-ceiling", description=__doc__.split("\n\n")[0])
    parser.add_argument("dataset", help="a preprocessed dataset folder (holds manifest.json)")
    parser.add_argument("--steps", type=int, default=FitSettings.steps, help="training steps of each readout")
    parser.add_argument("--horizon", type=int, default=8, help="waypoints per label (model.horizon)")
    parser.add_argument("--seed", type=int, default=0, help="split and training seed (data.seed)")
    parser.add_argument("--val-fraction", type=float, default=0.15, help="data.val_fraction")
    parser.add_argument("--split-unit", default="shard", help="data.split_unit (shard: whole worlds held out)")
    parser.add_argument("--out", default=None, help="default: DATASET/scan_ceiling.json")
    args = parser.parse_args(argv)
    if args.steps < 1:
        parser.error(f"--steps {args.steps} must be >= 1")
    t0 = time.time()
    grid = GridSettings()
    samples = load_scan_samples(args.dataset, grid, args.horizon, args.seed, args.val_fraction, args.split_unit)
    fit = FitSettings(steps=args.steps, seed=args.seed, eval_every=min(FitSettings.eval_every, args.steps))
    result = {"dataset": str(args.dataset), "grid": asdict(grid), **scan_ceiling(samples, fit, progress=True)}
    result["wall_s"] = round(time.time() - t0, 1)
    out = Path(args.out) if args.out else Path(args.dataset) / "scan_ceiling.json"
    atomic_write_json(out, result)
    for t in TARGETS:
        f = result[t]["final"]
        print(f"{t:9s} held-out r {f['val_r']:.3f} (train {f['train_r']:.3f}) after {f['step']} steps"
              + (f", turn side agreement {f['val_side_agreement']:.2f} over {f['val_turns']} turns"
                 if t == "signed" and f.get("val_side_agreement") is not None else ""))
    print(f"wrote {out} ({result['wall_s']} s)")


if __name__ == "__main__":
    main()
