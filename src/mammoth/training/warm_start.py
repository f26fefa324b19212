"""LiDAR warm start: fit the policy's PointPillars encoder on single scans before the policy trains.

On 2 CPU cores and a 60-minute budget MAMMOTH's fused context did not learn the obstacle turn from a random
LiDAR start (context ridge r 0.31; its plan head drove no better than straight), while the same encoder,
trained alone on the current scan to the same labels (:mod:`mammoth.evaluation.scan_ceiling`, ``--net
pointpillars``), learns it in minutes and drives (CR 0.34 [0.09, 0.87] per minute against straight 1.98
[1.25, 2.97], an untrained policy 0.59 [0.24, 1.21] at 15 m/min and the expert 0.17 [0.02, 0.60]). Starting
MAMMOTH's LiDAR encoder from that readout took the context's r to 0.42 and, with the head stage, gave the
first trained MAMMOTH that drives better than straight (report/cpu/REPRODUCE.md, "A learned policy that
drives"); a repeat of the recipe on a fresh draw of the data did not (same file, "The recipe as one
command ..."). This module makes that one recipe stage instead of five commands: :func:`resolve_lidar_warm_start`
runs in ``train.py`` after the data are prepared and before the policy is built. It fits the readout on the
run's own training split of every dataset it trains on (never on their held-out worlds: a DAgger round's
data joins the expert's), caches it by datasets and settings, and sets
``model.encoders.lidar.pretrained_path``, so the run's ``config.yaml`` names the file its encoder started
from and the EMA copy starts from the same weights.

The paper trains every encoder end to end from the start; ``lidar_warm_start.enabled=false`` (the root
config's default; ``scale=cpu`` turns it on) is that.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf, open_dict

from mammoth.models.builder import ConfigError

log = logging.getLogger(__name__)

#: the encoder the warm start fits (``model.encoders.lidar._target_``)
POINTPILLARS_TARGET = "mammoth.models.encoders.pointpillars.PointPillarsEncoder"
#: bump when the fit changes in a way that should refit cached readouts
WARM_START_VERSION = 1


@dataclass(frozen=True)
class LidarWarmStart:
    """The ``lidar_warm_start`` config node (conf/config.yaml): whether and how the readout is fitted."""

    enabled: bool = False
    steps: int = 250               # AdamW steps of the readout (mammoth.evaluation.scan_ceiling.FitSettings)
    batch_size: int = 64           # scans per step
    lr: float = 1e-3
    weight_decay: float = 1e-4
    eval_every: int = 250          # held-out r of the lateral end is logged at these steps (nothing is chosen on it)
    dataset: str | None = None     # null: every dataset the run trains on; a path fits on that one alone
    cache_dir: str | None = None   # where fitted readouts are kept (null: beside the first dataset, in readouts/)

    def __post_init__(self) -> None:
        check_fit_settings(self, "lidar_warm_start", ("steps", "batch_size", "eval_every"))


def check_fit_settings(settings: Any, node: str, counts: Sequence[str]) -> None:
    """A warm start's settings: each of ``counts`` at least 1 and a positive ``lr``, else a ConfigError naming
    ``node.<key>``."""
    for name in counts:
        if int(getattr(settings, name)) < 1:
            raise ConfigError(f"{node}.{name}={getattr(settings, name)} must be >= 1")
    if float(settings.lr) <= 0:
        raise ConfigError(f"{node}.lr={settings.lr} must be > 0")


def readout_key(datasets: Sequence[Path], encoder: dict[str, Any], settings: LidarWarmStart,
                split: dict[str, Any], horizon: int, seed: int) -> str:
    """Hash of everything that decides the fitted readout: the datasets' manifests (their shards' checksums,
    in order, since the order decides the batches), the encoder's settings, the fit, the split and the label
    horizon. One dataset hashes as a string, as it did before several were allowed, so its cached readouts
    keep their keys."""
    hashes = [hashlib.sha1((d / "manifest.json").read_bytes()).hexdigest() for d in datasets]
    manifest: str | list[str] = hashes[0] if len(hashes) == 1 else hashes
    fit = {k: v for k, v in asdict(settings).items() if k not in ("enabled", "dataset", "cache_dir")}
    # the memory layout does not decide the fit (same maths to float32 rounding): readouts fitted either way are shared
    layout_free = {k: v for k, v in encoder.items() if k != "channels_last"}
    blob = {"version": WARM_START_VERSION, "manifest": manifest, "encoder": layout_free, "fit": fit, "split": split,
            "horizon": int(horizon), "seed": int(seed)}
    return hashlib.sha1(json.dumps(blob, sort_keys=True).encode()).hexdigest()[:12]


def training_datasets(settings: LidarWarmStart, datamodule: Any) -> list[Path]:
    """The dataset folders the readout is fitted on: ``lidar_warm_start.dataset``, else all the run's."""
    if settings.dataset:
        path = Path(settings.dataset).expanduser()
        if not (path / "manifest.json").is_file():
            raise ConfigError(f"lidar_warm_start.dataset={path}: no manifest.json there (a preprocessed dataset folder)")
        return [path]
    if not hasattr(datamodule, "all_entries"):
        raise ConfigError(f"lidar_warm_start: {type(datamodule).__name__} does not list its datasets; set "
                          "lidar_warm_start.dataset=PATH or lidar_warm_start.enabled=false")
    entries = list(datamodule.all_entries())
    if not entries:
        raise ConfigError("lidar_warm_start: the run trains on no dataset (data.datasets is empty)")
    weights = {float(e.get("weight", 1.0)) for e in entries}
    if len(weights) > 1:  # the readout draws every anchor alike; the policy's sampler follows data.datasets' weights
        log.info("lidar_warm_start: the readout draws the anchors of all %d datasets alike (their training "
                 "weights %s apply to the policy only)", len(entries), sorted(weights))
    return [Path(e["path"]) for e in entries]


def fit_lidar_readout(datasets: Sequence[Path], encoder: dict[str, Any], settings: LidarWarmStart,
                      split: dict[str, Any], horizon: int, seed: int, out: Path,
                      progress: bool = True) -> dict[str, Any]:
    """Fit the signed PointPillars readout on the training split of ``datasets`` and save it to ``out``
    (atomically); returns the fit's summary (held-out r of the lateral end at each evaluation), which is
    also written beside it as ``<out>.json``."""
    from mammoth.data.storage import atomic_write_json
    from mammoth.evaluation.scan_ceiling import FitSettings, GridSettings, fit_readout, load_scan_samples

    t0 = time.time()
    grid = GridSettings()
    named: str | list[str] = str(datasets[0]) if len(datasets) == 1 else [str(d) for d in datasets]
    samples = load_scan_samples(datasets, grid, horizon, int(split["seed"]), float(split["val_fraction"]),
                                str(split["unit"]), keep_scans=True)
    fit = FitSettings(steps=settings.steps, batch_size=settings.batch_size, lr=settings.lr,
                      weight_decay=settings.weight_decay, eval_every=min(settings.eval_every, settings.steps),
                      seed=seed, net="pointpillars")
    summary, readout = fit_readout(samples, "signed", fit, grid, progress=progress, encoder=encoder)
    summary.update({"dataset": named, "samples": {"train": int((~samples.val).sum()), "val": int(samples.val.sum())},
                    "split": split, "wall_s": round(time.time() - t0, 1)})
    readout.save(out, meta={"dataset": named, "steps": settings.steps, "val_r": summary["final"]["val_r"]})
    atomic_write_json(out.with_name(out.name + ".json"), summary)
    return summary


def resolve_lidar_warm_start(cfg: DictConfig, datamodule: Any) -> Path | None:
    """Fit (or reuse) the LiDAR readout and point ``model.encoders.lidar.pretrained_path`` at it.

    Does nothing (returns None) when ``lidar_warm_start.enabled`` is false, when the model has no PointPillars
    LiDAR encoder (NoMaD's RGB-only rows), when the encoder already names its weights, and when the policy's
    weights come from elsewhere (``init_from``: a fine-tuning row; ``ckpt_path``: a resumed run)."""
    node = cfg.get("lidar_warm_start")
    settings = LidarWarmStart(**(OmegaConf.to_container(node, resolve=True) if node is not None else {}))
    if not settings.enabled:
        return None
    lidar = cfg.model.get("encoders", {}).get("lidar") if "lidar" in cfg.model.get("modalities", []) else None
    if lidar is None or lidar.get("_target_") != POINTPILLARS_TARGET:
        log.info("lidar_warm_start: this model has no PointPillars LiDAR encoder; nothing to warm-start")
        return None
    if lidar.get("pretrained_path"):
        log.info("lidar_warm_start: model.encoders.lidar.pretrained_path=%s is set; it is used as given",
                 lidar.pretrained_path)
        return None
    for key in ("init_from", "ckpt_path"):
        if cfg.get(key):
            log.info("lidar_warm_start: the policy's weights come from %s=%s; no warm start", key, cfg.get(key))
            return None
    datasets = [d.resolve() for d in training_datasets(settings, datamodule)]
    split = {"seed": int(cfg.data.split_seed), "val_fraction": float(cfg.data.val_fraction),
             "unit": str(cfg.data.split_unit)}
    from mammoth.evaluation.scan_ceiling import pillar_encoder_settings

    encoder = pillar_encoder_settings(lidar)
    key = readout_key(datasets, encoder, settings, split, int(cfg.model.horizon), int(cfg.seed))
    root = Path(settings.cache_dir).expanduser() if settings.cache_dir else datasets[0].parent / "readouts"
    out = root / f"lidar-{key}.pt"
    if out.is_file():
        log.info("lidar_warm_start: reusing the readout %s", out)
    else:
        log.info("lidar_warm_start: fitting the PointPillars readout (%d steps) on %s -> %s", settings.steps,
                 ", ".join(map(str, datasets)), out)
        summary = fit_lidar_readout(datasets, encoder, settings, split, int(cfg.model.horizon), int(cfg.seed), out)
        f = summary["final"]
        log.info("lidar_warm_start: held-out lateral r %.3f (train %.3f) after %d steps, %.0f s",
                 f["val_r"], f["train_r"], f["step"], summary["wall_s"])
    with open_dict(cfg.model.encoders.lidar):
        cfg.model.encoders.lidar.pretrained_path = str(out)
    return out
