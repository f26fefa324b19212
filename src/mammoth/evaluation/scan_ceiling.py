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
0.449; ``reactive_left`` signed 0.471, magnitude 0.568 (report/cpu/left_run). ``--net pointpillars`` fits
the policy's own LiDAR encoder (:class:`PillarNet`) instead of the grid CNN: signed 0.501 after 500 steps.

``--save-model FILE`` keeps the signed readout; ``mammoth-eval checkpoint=FILE`` then drives it in closed loop
like any policy (:class:`ScanReadoutDriver`): whether the best single-scan imitation of the data drives at
all, measured in minutes instead of an hour of policy training. On ``reactive_left`` it does (6 held-out
worlds x 2 min): CR 0.34 [0.09, 0.87] (PointPillars) and 0.59 [0.24, 1.22] (grid CNN) per minute at 57 m/min,
against straight 1.98 [1.25, 2.97], untrained 0.59 [0.24, 1.21] at 15 m/min and expert 0.17 [0.02, 0.60]
(report/cpu/scan_readout).
Nothing here is part of a MAMMOTH policy.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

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
    net: str = "bev"               # bev: ScanNet on the grid | pointpillars: the policy's LiDAR encoder (PillarNet)


def returns_only(scan: np.ndarray) -> np.ndarray:
    """The rows of a scan that are returns: the env and the stored scans mark rays without one by all-zero rows."""
    return scan[np.linalg.norm(scan[:, :3], axis=1) > 0]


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
    scans: list[np.ndarray] | None = None   # each anchor's returns [P, 4] (for ``net=pointpillars``)

    def __post_init__(self) -> None:
        n = len(self.grids)
        if not (len(self.speed) == len(self.waypoints) == len(self.val) == n) or (
                self.scans is not None and len(self.scans) != n):
            raise ValueError(f"scan samples disagree in length: grids {n}, speed {len(self.speed)}, waypoints "
                             f"{len(self.waypoints)}, val {len(self.val)}, scans "
                             f"{'none' if self.scans is None else len(self.scans)}")
        for split, rows in (("training", ~self.val), ("held-out", self.val)):
            if int(rows.sum()) < 2:
                raise ValueError(f"scan ceiling needs at least 2 {split} anchors, got {int(rows.sum())}")


def load_scan_samples(roots: str | Path | Sequence[str | Path], grid: GridSettings, horizon: int = 8, seed: int = 0,
                      val_fraction: float = 0.15, split_unit: str = "shard", keep_scans: bool = False) -> ScanSamples:
    """The anchors of the preprocessed dataset(s) at ``roots`` (one folder or several, e.g. the expert's data
    and a DAgger round's), each with the split a training run with these ``data.*`` settings gives it
    (:func:`~mammoth.data.storage.load_or_make_split`), concatenated in the order given; ``keep_scans`` keeps
    each anchor's returns too (what ``net=pointpillars`` reads)."""
    folders = [roots] if isinstance(roots, (str, Path)) else list(roots)
    if not folders:
        raise ValueError("load_scan_samples: no dataset folder given")
    parts = [_dataset_scan_samples(Path(r), grid, horizon, seed, val_fraction, split_unit, keep_scans) for r in folders]
    if len(parts) == 1:
        return ScanSamples(*parts[0])
    grids, speed, waypoints, val, scans = (list(x) for x in zip(*parts))
    return ScanSamples(np.concatenate(grids), np.concatenate(speed), np.concatenate(waypoints), np.concatenate(val),
                       [s for part in scans for s in part] if keep_scans else None)


def _dataset_scan_samples(root: Path, grid: GridSettings, horizon: int, seed: int, val_fraction: float,
                          split_unit: str, keep_scans: bool) -> tuple:
    """One dataset's arrays for :class:`ScanSamples` (grids, speed, waypoints, val, scans or None)."""
    from mammoth.data.batch import MODALITIES
    from mammoth.data.storage import load_or_make_split, open_dataset, split_masks

    ds = open_dataset(root)
    if horizon > int(ds.manifest["num_waypoints"]):
        raise ValueError(f"{root}: stores {ds.manifest['num_waypoints']} waypoints, horizon {horizon} requested")
    blocks = load_or_make_split(ds, seed, val_fraction, split_unit)
    masks = split_masks(ds, blocks, int((ds.manifest.get("split") or {}).get("block_frames", 40)))
    grids, speed, waypoints, val, scans = [], [], [], [], []
    for shard, held_out in zip(ds.shards, masks):
        valid = np.asarray(shard.array("waypoint_valid"))
        wp, vel = np.asarray(shard.array("waypoints")), np.asarray(shard.array("velocity"))
        offsets, points = np.asarray(shard.array("point_offsets")), shard.array("points")
        lidar = np.asarray(shard.array("available"))[:, MODALITIES.index("lidar")]
        for i in np.nonzero(valid)[0]:
            scan = np.asarray(points[offsets[i]:offsets[i + 1]]) if lidar[i] else np.zeros((0, 4), np.float32)
            grids.append(bev_grid(scan, grid))
            if keep_scans:
                scans.append(returns_only(scan).astype(np.float32))
            speed.append(float(vel[i]))
            waypoints.append(wp[i, :horizon, :2])
            val.append(bool(held_out[i]))
    if not grids:
        raise ValueError(f"{root}: no anchor has a waypoint label")
    return (np.stack(grids), np.asarray(speed, np.float32), np.stack(waypoints).astype(np.float32),
            np.asarray(val, bool), scans if keep_scans else None)


class ScanNet(nn.Module):
    """Four conv-BN-ReLU-pool blocks over the grid, then an MLP with the speed appended."""

    def __init__(self, outputs: int, width: int = 64) -> None:
        super().__init__()

        def block(cin: int, cout: int) -> nn.Module:
            return nn.Sequential(nn.Conv2d(cin, cout, 3, padding=1), nn.BatchNorm2d(cout), nn.ReLU(), nn.MaxPool2d(2, ceil_mode=True))

        self.features = nn.Sequential(block(3, 16), block(16, 32), block(32, width), block(width, width),
                                      nn.AdaptiveAvgPool2d((3, 4)), nn.Flatten())
        self.head = nn.Sequential(nn.Linear(width * 12 + 1, 256), nn.ReLU(), nn.Linear(256, outputs))

    kind = "bev"

    def forward(self, grid: torch.Tensor, speed: torch.Tensor) -> torch.Tensor:
        return self.head(torch.cat([self.features(grid), speed[:, None]], 1))

    def inputs(self, samples: ScanSamples, rows: torch.Tensor) -> torch.Tensor:
        """The network input of ``rows`` of the samples: their grids."""
        return torch.from_numpy(samples.grids[rows.numpy()])

    def scan_inputs(self, scans: list[np.ndarray], grid: GridSettings) -> torch.Tensor:
        """The network input of raw scans ``[P, 4]`` (returns only): their grids."""
        return torch.from_numpy(np.stack([bev_grid(s, grid) for s in scans]))


def pillar_encoder_settings(encoder_cfg: Any) -> dict[str, Any]:
    """A LiDAR encoder config node (or mapping) as the constructor arguments :class:`PillarNet` builds: without
    its target and warm start."""
    from omegaconf import OmegaConf

    cfg = OmegaConf.to_container(encoder_cfg, resolve=True) if OmegaConf.is_config(encoder_cfg) else dict(encoder_cfg)
    cfg.pop("_target_", None)
    cfg.pop("pretrained_path", None)
    return cfg


def lidar_encoder_config() -> dict[str, Any]:
    """The policy's LiDAR encoder settings (``conf/encoder/lidar/pointpillars.yaml``) without its target or
    warm start, with the paper's 256-d token."""
    from omegaconf import OmegaConf

    from mammoth.resources import config_dir

    node = OmegaConf.load(Path(config_dir()) / "encoder" / "lidar" / "pointpillars.yaml")
    # the yaml interpolates ${model.embed_dim} and ${model.channels_last}, which a bare file cannot resolve
    node.embed_dim = 256
    node.channels_last = bool(OmegaConf.load(Path(config_dir()) / "config.yaml").model.channels_last)
    return pillar_encoder_settings(node)


class PillarNet(nn.Module):
    """The policy's LiDAR encoder (:class:`~mammoth.models.encoders.pointpillars.PointPillarsEncoder`, one
    token per scan) and the :class:`ScanNet` head: whether that encoder learns from a single scan what the
    grid CNN learns."""

    kind = "pointpillars"

    def __init__(self, outputs: int, encoder: Mapping[str, Any]) -> None:
        super().__init__()
        from mammoth.models.encoders.pointpillars import PointPillarsEncoder

        self.encoder_config = dict(encoder)
        self.encoder = PointPillarsEncoder(**self.encoder_config)
        dim = int(self.encoder_config.get("embed_dim", 256))
        self.head = nn.Sequential(nn.Linear(dim + 1, 256), nn.ReLU(), nn.Linear(256, outputs))

    def forward(self, scans: tuple[torch.Tensor, torch.Tensor, int], speed: torch.Tensor) -> torch.Tensor:
        return self.head(torch.cat([self.encoder(*scans), speed[:, None]], 1))

    def scan_inputs(self, scans: list[np.ndarray], grid: GridSettings | None = None) -> tuple[torch.Tensor, torch.Tensor, int]:
        """Flattened points ``[P, 4]``, their scan index ``[P]`` and the scan count."""
        points = torch.from_numpy(np.concatenate(scans)) if scans else torch.zeros((0, 4))
        frame = torch.repeat_interleave(torch.arange(len(scans)), torch.tensor([len(s) for s in scans], dtype=torch.long))
        return points, frame, len(scans)

    def inputs(self, samples: ScanSamples, rows: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, int]:
        if samples.scans is None:
            raise ValueError("net=pointpillars needs the samples' scans (load_scan_samples(keep_scans=True))")
        return self.scan_inputs([samples.scans[int(i)] for i in rows])


#: the readout networks (``FitSettings.net``)
NETS = ("bev", "pointpillars")


def make_net(kind: str, outputs: int, encoder: Mapping[str, Any] | None = None) -> nn.Module:
    """A fresh readout network of ``kind`` (:data:`NETS`)."""
    if kind == "bev":
        return ScanNet(outputs)
    if kind == "pointpillars":
        return PillarNet(outputs, encoder or lidar_encoder_config())
    raise ValueError(f"net={kind!r}; allowed {list(NETS)}")


#: the ``format`` key of a saved readout (``--save-model``), which :func:`is_scan_readout` looks for
READOUT_FORMAT = "mammoth-scan-readout/1"


@dataclass
class ScanReadout:
    """A fitted readout network (:class:`ScanNet` on the grid or :class:`PillarNet` on the points) with the
    label standardisation it was trained on: scan + speed -> waypoints."""

    net: nn.Module         # ScanNet or PillarNet
    mean: torch.Tensor     # [T * 2] label mean (metres)
    std: torch.Tensor      # [T * 2] label std
    grid: GridSettings
    horizon: int
    target: str = "signed"

    @torch.no_grad()
    def predict(self, grids: Any, speed: torch.Tensor) -> torch.Tensor:
        """The network's input (``[B, 3, X, Y]`` grids for ScanNet) and ``[B]`` speeds -> ``[B, T, 2]``
        waypoints in metres (eval mode)."""
        self.net.eval()
        return (self.net(grids, speed) * self.std + self.mean).view(-1, self.horizon, 2)

    def predict_scans(self, scans: list[np.ndarray], speed: torch.Tensor) -> torch.Tensor:
        """Raw scans (returns only, ``[P, 4]`` each) and ``[B]`` speeds -> ``[B, T, 2]`` waypoints."""
        return self.predict(self.net.scan_inputs(scans, self.grid), speed)

    def save(self, path: str | Path, meta: Mapping[str, Any] | None = None) -> Path:
        """Write the readout to ``path`` (a temporary name, then renamed: no half-written file)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        torch.save({"format": READOUT_FORMAT, "state_dict": self.net.state_dict(), "outputs": int(self.mean.numel()),
                    "mean": self.mean, "std": self.std, "grid": asdict(self.grid), "horizon": self.horizon,
                    "target": self.target, "net": self.net.kind,
                    "encoder": getattr(self.net, "encoder_config", None), "meta": dict(meta or {})}, tmp)
        tmp.replace(path)
        return path

    @classmethod
    def load(cls, path: str | Path) -> ScanReadout:
        """A readout written by :meth:`save`; a clear error for any other file."""
        path = Path(path)
        try:
            blob = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as e:
            raise ValueError(f"{path}: not a scan readout written by mammoth-scan-ceiling --save-model ({e})") from e
        if not isinstance(blob, dict) or blob.get("format") != READOUT_FORMAT:
            raise ValueError(f"{path}: not a scan readout (format {READOUT_FORMAT!r} expected)")
        grid = dict(blob["grid"])
        grid["heights"] = GeometrySettings(**grid["heights"])
        net = make_net(str(blob.get("net", "bev")), int(blob["outputs"]), blob.get("encoder"))
        net.load_state_dict(blob["state_dict"])
        return cls(net.eval(), blob["mean"], blob["std"], GridSettings(**grid), int(blob["horizon"]),
                   str(blob.get("target", "signed")))


def is_scan_readout(path: str | Path) -> bool:
    """Whether ``path`` names a file written by ``--save-model`` (by its suffix: Lightning checkpoints end in
    ``.ckpt``, readouts are saved as ``.pt``)."""
    return Path(path).suffix == ".pt"


class ScanReadoutDriver:
    """A :class:`ScanReadout` as a closed-loop driver (the :class:`~mammoth.evaluation.references.Driver`
    interface): at each control step the current scan's grid and the speed give the waypoints to track.
    Without a scan (LiDAR missing) it sees an empty grid, as the fit saw anchors without one."""

    modalities: tuple[str, ...] = ("lidar", "velocity")
    uses_sensors = True

    def __init__(self, readout: ScanReadout, name: str = "scan_readout") -> None:
        if readout.target != "signed":
            raise ValueError(f"only a signed readout gives waypoints to drive, got target {readout.target!r}")
        self.readout, self.name = readout, name

    def begin(self, env: Any, task: str, seed: int) -> None:
        if task != "explore":
            raise ValueError("a scan readout has no goal input: it drives the explore task only")

    def end(self) -> None:
        pass

    def act(self, obs: Mapping[str, np.ndarray], now: float, info: Mapping[str, Any]) -> Any:
        from mammoth.evaluation.references import DriverStep, observation_mask

        mask = observation_mask(obs)
        scan = returns_only(np.asarray(obs["lidar"], np.float32)) if mask["lidar"] else np.zeros((0, 4), np.float32)
        speed = float(obs["velocity"][0]) if mask["velocity"] else 0.0
        wp = self.readout.predict_scans([scan], torch.tensor([speed], dtype=torch.float32))[0].numpy()
        return DriverStep(wp, wp[None].copy())


def _pearson(a: np.ndarray, b: np.ndarray) -> float:
    if a.std() < 1e-9 or b.std() < 1e-9:  # a constant readout or label correlates with nothing
        return 0.0
    return float(np.corrcoef(a, b)[0, 1])


def fit_readout(samples: ScanSamples, target: str, fit: FitSettings, grid: GridSettings | None = None,
                progress: bool = False, encoder: Mapping[str, Any] | None = None) -> tuple[dict, ScanReadout]:
    """Train one readout network (``fit.net``) on the training anchors for ``target`` (:data:`TARGETS`) and score it on
    both splits every ``fit.eval_every`` steps: r of the last waypoint's lateral offset (signed, or its
    size), the spread of that prediction against the label's, and (signed) the share of held-out turns
    whose side it gets right. The summary is the last evaluation: nothing is chosen on held-out rows.
    Returns the summary and the readout as it ended (``grid``: the settings the samples were gridded with;
    ``encoder``: the PointPillars settings of ``net=pointpillars``, default :func:`lidar_encoder_config`)."""
    if target not in TARGETS:
        raise ValueError(f"target={target!r}; allowed {list(TARGETS)}")
    g = torch.Generator().manual_seed(fit.seed)
    torch.manual_seed(fit.seed)
    labels = torch.from_numpy(samples.waypoints.reshape(len(samples.waypoints), -1))
    if target == "magnitude":
        labels = labels.abs()
    speed = torch.from_numpy(samples.speed)
    train = torch.from_numpy(np.nonzero(~samples.val)[0])
    mean, std = labels[train].mean(0), labels[train].std(0).clamp_min(1e-6)
    net = make_net(fit.net, labels.shape[1], encoder)
    opt = torch.optim.AdamW(net.parameters(), lr=fit.lr, weight_decay=fit.weight_decay)
    lateral = labels.shape[1] - 1  # the last waypoint's y
    rows = {split: torch.from_numpy(np.nonzero(mask)[0][: fit.eval_rows]) for split, mask in
            (("train", ~samples.val), ("val", samples.val))}

    def evaluate(step: int) -> dict:
        net.eval()
        out: dict = {"step": step}
        with torch.no_grad():
            for split, idx in rows.items():
                pred = torch.cat([net(net.inputs(samples, chunk), speed[chunk]) for chunk in idx.split(256)])
                pred = (pred * std + mean)[:, lateral].numpy()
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
        loss = ((net(net.inputs(samples, pick), speed[pick]) - (labels[pick] - mean) / std) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step % fit.eval_every == 0 or step == fit.steps:
            curve.append(evaluate(step))
            bar.set_postfix(val_r=round(curve[-1]["val_r"], 3))
    readout = ScanReadout(net.eval(), mean, std, grid or GridSettings(), samples.waypoints.shape[1], target)
    return {"target": target, "final": curve[-1], "curve": curve}, readout


def scan_ceiling(samples: ScanSamples, fit: FitSettings, grid: GridSettings | None = None,
                 progress: bool = False, targets: tuple[str, ...] = TARGETS) -> tuple[dict, dict[str, ScanReadout]]:
    """The readouts ``targets`` (of :data:`TARGETS`), the samples they were fitted on, and the fitted readouts."""
    fitted = {t: fit_readout(samples, t, fit, grid, progress) for t in targets}
    summary = {"samples": {"train": int((~samples.val).sum()), "val": int(samples.val.sum())},
               "fit": asdict(fit), **{t: f[0] for t, f in fitted.items()}}
    return summary, {t: f[1] for t, f in fitted.items()}


def main(argv: list[str] | None = None) -> None:
    """``mammoth-scan-ceiling DATASET [DATASET ...]``: print and write the readouts' held-out scores."""
    from mammoth.data.storage import atomic_write_json

    parser = argparse.ArgumentParser(prog="mammoth-scan-ceiling", description=__doc__.split("\n\n")[0])
    parser.add_argument("dataset", nargs="+", help="preprocessed dataset folders (each holds manifest.json); several "
                        "are fitted on together, each split as a training run splits it")
    parser.add_argument("--steps", type=int, default=FitSettings.steps, help="training steps of each readout")
    parser.add_argument("--horizon", type=int, default=8, help="waypoints per label (model.horizon)")
    parser.add_argument("--seed", type=int, default=0, help="split and training seed (data.seed)")
    parser.add_argument("--val-fraction", type=float, default=0.15, help="data.val_fraction")
    parser.add_argument("--split-unit", default="shard", help="data.split_unit (shard: whole worlds held out)")
    parser.add_argument("--out", default=None, help="default: the first DATASET/scan_ceiling.json")
    parser.add_argument("--targets", nargs="+", default=list(TARGETS), choices=TARGETS,
                        help="which readouts to fit (signed: the one --save-model keeps and mammoth-eval drives)")
    parser.add_argument("--net", default=FitSettings.net, choices=NETS,
                        help="bev: a small CNN on the scan's grid; pointpillars: the policy's LiDAR encoder")
    parser.add_argument("--save-model", default=None, metavar="FILE.pt",
                        help="keep the signed readout; `mammoth-eval checkpoint=FILE.pt` drives it")
    args = parser.parse_args(argv)
    if args.steps < 1:
        parser.error(f"--steps {args.steps} must be >= 1")
    if args.save_model is not None and "signed" not in args.targets:
        parser.error("--save-model keeps the signed readout: add signed to --targets")
    if args.save_model is not None and not is_scan_readout(args.save_model):
        parser.error(f"--save-model {args.save_model}: the file name must end in .pt (mammoth-eval reads .ckpt as a policy)")
    t0 = time.time()
    grid = GridSettings()
    samples = load_scan_samples(args.dataset, grid, args.horizon, args.seed, args.val_fraction, args.split_unit,
                                keep_scans=args.net == "pointpillars")
    fit = FitSettings(steps=args.steps, seed=args.seed, eval_every=min(FitSettings.eval_every, args.steps), net=args.net)
    summary, readouts = scan_ceiling(samples, fit, grid, progress=True, targets=tuple(dict.fromkeys(args.targets)))
    datasets = [str(d) for d in args.dataset]
    result = {"dataset": datasets[0] if len(datasets) == 1 else datasets, "grid": asdict(grid), **summary}
    result["wall_s"] = round(time.time() - t0, 1)
    out = Path(args.out) if args.out else Path(datasets[0]) / "scan_ceiling.json"
    atomic_write_json(out, result)
    if args.save_model is not None:
        saved = readouts["signed"].save(args.save_model, meta={"dataset": result["dataset"], "steps": args.steps,
                                                               "val_r": result["signed"]["final"]["val_r"]})
        print(f"wrote the signed readout to {saved}")
    for t in readouts:
        f = result[t]["final"]
        print(f"{t:9s} held-out r {f['val_r']:.3f} (train {f['train_r']:.3f}) after {f['step']} steps"
              + (f", turn side agreement {f['val_side_agreement']:.2f} over {f['val_turns']} turns"
                 if t == "signed" and f.get("val_side_agreement") is not None else ""))
    print(f"wrote {out} ({result['wall_s']} s)")


if __name__ == "__main__":
    main()
