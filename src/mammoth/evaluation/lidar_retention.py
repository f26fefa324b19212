"""Did the fused training keep what the LiDAR warm start taught? The run's LiDAR encoder beside its readout.

``mammoth-lidar-retention RUN_DIR`` reads a run that started its PointPillars encoder from a scan readout
(:mod:`mammoth.training.warm_start`: ``model.encoders.lidar.pretrained_path`` in the run's ``config.yaml``) and
scores four encoders on the same single scans of the run's own split (held-out worlds), one token per scan:

* ``readout``: the encoder as the warm start left it;
* ``trained_ema`` / ``trained_live``: the run's encoder after training (the EMA copy is the one that drives);
* ``untrained``: the same architecture at a seeded initialisation (the floor).

For each it reports the held-out r of the last waypoint's lateral offset (the turn) read two ways: by the
readout's own head (how much of the readout still works unchanged), and by a ridge fitted on the *training*
scans' tokens plus the speed (how much of the turn the token still carries, linearly, whatever the fused
training did to its coordinates). ``drift`` is each weight matrix's relative change from the readout
(``|W - W_readout| / |W_readout|``, median and per layer). A token that keeps a ridge r near the readout's
says the turn reaches the fusion and is lost after it; one near the untrained floor says the fused training
overwrote it. Writes ``RUN_DIR/lidar_retention.json``.
"""

from __future__ import annotations

import argparse
import logging
import statistics
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import OmegaConf

from mammoth.evaluation.context_probe import pearson, ridge_probe
from mammoth.evaluation.scan_ceiling import ScanReadout, ScanSamples

log = logging.getLogger(__name__)

#: where the policy's LiDAR encoder sits in a MammothModule checkpoint's state dict
CHECKPOINT_PREFIXES = {"trained_ema": "ema.shadow.encoders.lidar.", "trained_live": "policy.encoders.lidar."}


def encoder_state(state_dict: Mapping[str, torch.Tensor], prefix: str) -> dict[str, torch.Tensor]:
    """The entries of ``state_dict`` under ``prefix``, with the prefix dropped (cloned: loading them into a
    module later must not change the source)."""
    out = {k[len(prefix):]: v.detach().clone() for k, v in state_dict.items() if k.startswith(prefix)}
    if not out:
        raise ValueError(f"no LiDAR encoder weights under {prefix!r}: not a checkpoint of a policy with a LiDAR encoder")
    return out


def weight_drift(state: Mapping[str, torch.Tensor], reference: Mapping[str, torch.Tensor]) -> dict[str, float]:
    """Relative change ``|W - W_ref| / |W_ref|`` of every weight matrix and kernel (2 or more dimensions;
    normalisation vectors and buffers are left out: their scale is not comparable)."""
    missing = sorted(set(reference) - set(state))
    if missing:
        raise ValueError(f"the encoders do not match: {missing[:3]} missing")
    return {k: float((state[k].float() - v.float()).norm() / v.float().norm().clamp_min(1e-12))
            for k, v in reference.items() if v.dim() >= 2 and v.is_floating_point()}


@torch.no_grad()
def scan_tokens(readout: ScanReadout, samples: ScanSamples, rows: np.ndarray,
                batch: int = 64) -> tuple[torch.Tensor, torch.Tensor]:
    """The readout network's LiDAR tokens ``[N, D]`` of ``rows`` and its head's lateral end ``[N]`` (metres),
    in eval mode (BatchNorm running statistics)."""
    if samples.scans is None:
        raise ValueError("lidar retention needs the samples' scans (load_scan_samples(keep_scans=True))")
    net = readout.net.eval()
    speed = torch.from_numpy(samples.speed)
    tokens, lateral = [], []
    for chunk in np.array_split(rows, max(1, -(-len(rows) // batch))):
        tok = net.encoder(*net.scan_inputs([samples.scans[int(i)] for i in chunk]))
        out = net.head(torch.cat([tok, speed[chunk][:, None]], 1)) * readout.std + readout.mean
        tokens.append(tok)
        lateral.append(out.view(len(chunk), readout.horizon, 2)[:, -1, 1])
    return torch.cat(tokens), torch.cat(lateral)


def retention(readout: ScanReadout, encoders: Mapping[str, Mapping[str, torch.Tensor]], samples: ScanSamples,
              train_rows: np.ndarray, lambdas: Sequence[float] = (10.0, 100.0, 1000.0)) -> dict[str, Any]:
    """Score each encoder state (name -> state dict of the readout's encoder class) on ``samples``: the readout
    head's and a ridge's held-out r of the lateral end, and the weight drift from the readout's own encoder.
    The readout's weights are restored afterwards."""
    own = {k: v.detach().clone() for k, v in readout.net.encoder.state_dict().items()}
    val_rows = np.nonzero(samples.val)[0]
    lateral = torch.from_numpy(samples.waypoints[:, -1, 1].astype(np.float64))
    speed = torch.from_numpy(samples.speed)[:, None]
    out: dict[str, Any] = {}
    try:
        for name, state in encoders.items():
            readout.net.encoder.load_state_dict(state)
            tok_train, _ = scan_tokens(readout, samples, train_rows)
            tok_val, head_val = scan_tokens(readout, samples, val_rows)
            x_train, x_val = torch.cat([tok_train, speed[train_rows]], 1), torch.cat([tok_val, speed[val_rows]], 1)
            ridge = {f"{lam:g}": ridge_probe(x_train, lateral[train_rows], x_val, lateral[val_rows], lam)["val_r"]
                     for lam in lambdas}
            drift = weight_drift(state, own)
            out[name] = {"readout_head_val_r": pearson(head_val, lateral[val_rows]), "ridge_val_r": ridge,
                         "drift_median": statistics.median(drift.values()) if drift else 0.0, "drift": drift,
                         "token_std_median": float(tok_val.std(0).median())}
            log.info("%s: readout head r %.3f, ridge r %s, drift %.3f", name, out[name]["readout_head_val_r"],
                     ridge, out[name]["drift_median"])
    finally:
        readout.net.encoder.load_state_dict(own)
    return out


def untrained_state(readout: ScanReadout, seed: int) -> dict[str, torch.Tensor]:
    """A seeded initialisation of the readout's encoder class and settings."""
    from mammoth.models.encoders.pointpillars import PointPillarsEncoder

    torch.manual_seed(seed)
    return PointPillarsEncoder(**readout.net.encoder_config).state_dict()


def retention_run(run_dir: str | Path, checkpoint: str | Path | None = None, train_rows: int = 2000,
                  seed: int = 0) -> dict[str, Any]:
    """:func:`retention` of one run: its readout (from its config), its checkpoint's encoders (default
    ``checkpoints/last.ckpt``) and an untrained one, on the scans of every dataset the run trained on, split as
    the run split them; ``train_rows`` training scans (a seeded draw) fit the ridge."""
    from hydra.utils import instantiate

    from mammoth.evaluation.scan_ceiling import load_scan_samples
    from mammoth.training.run_dir import run_config_path
    from mammoth.training.warm_start import LidarWarmStart, training_datasets

    run = Path(run_dir)
    cfg = OmegaConf.load(run_config_path(run))
    lidar = (cfg.model.get("encoders") or {}).get("lidar") or {}
    if not lidar.get("pretrained_path"):
        raise ValueError(f"{run}: model.encoders.lidar.pretrained_path is not set in its config: the run did not start "
                         "its LiDAR encoder from a readout (lidar_warm_start or a readout file)")
    ckpt = Path(checkpoint) if checkpoint else run / "checkpoints" / "last.ckpt"
    if not ckpt.is_file():
        raise FileNotFoundError(f"checkpoint {ckpt} does not exist")
    readout = ScanReadout.load(lidar.pretrained_path)
    node = cfg.get("lidar_warm_start")
    settings = LidarWarmStart(**(OmegaConf.to_container(node, resolve=True) if node is not None else {}))
    datamodule = instantiate(cfg.data)
    datamodule.prepare_data()
    datasets = training_datasets(settings, datamodule)
    samples = load_scan_samples(datasets, readout.grid, readout.horizon, int(cfg.data.split_seed),
                                float(cfg.data.val_fraction), str(cfg.data.split_unit), keep_scans=True)
    pool = np.nonzero(~samples.val)[0]
    rows = np.sort(np.random.default_rng(seed).choice(pool, min(train_rows, len(pool)), replace=False))
    state = torch.load(ckpt, map_location="cpu", weights_only=False)["state_dict"]
    encoders = {"readout": {k: v.clone() for k, v in readout.net.encoder.state_dict().items()},
                **{name: encoder_state(state, prefix) for name, prefix in CHECKPOINT_PREFIXES.items()},
                "untrained": untrained_state(readout, seed)}
    scores = retention(readout, encoders, samples, rows)
    return {"run": str(run), "checkpoint": str(ckpt), "readout": str(lidar.pretrained_path),
            "datasets": [str(d) for d in datasets],
            "samples": {"train": int(len(rows)), "val": int(samples.val.sum())}, "encoders": scores}


def summary_lines(result: Mapping[str, Any]) -> list[str]:
    """One line per encoder: the held-out r of the readout head and of the ridges, and the drift."""
    lines = [f"held-out turn r on {result['samples']['val']} single scans (ridge fitted on {result['samples']['train']}):"]
    for name, s in result["encoders"].items():
        ridge = " / ".join(f"{v:.3f}" for v in s["ridge_val_r"].values())
        lines.append(f"  {name:13s} readout head {s['readout_head_val_r']:.3f}, ridge (penalty "
                     f"{' / '.join(s['ridge_val_r'])}) {ridge}, weight drift from the readout {s['drift_median']:.3f}")
    return lines


def main(argv: list[str] | None = None) -> None:
    """Entry point of ``mammoth-lidar-retention``."""
    from mammoth.data.storage import atomic_write_json

    parser = argparse.ArgumentParser(prog="mammoth-lidar-retention", description=__doc__.split("\n\n")[0])
    parser.add_argument("run_dir", help="a train.py run directory whose LiDAR encoder started from a readout")
    parser.add_argument("--checkpoint", default=None, help="default: RUN_DIR/checkpoints/last.ckpt")
    parser.add_argument("--train-rows", type=int, default=2000, help="training scans whose tokens fit the ridge")
    parser.add_argument("--seed", type=int, default=0, help="draw of the training scans and the untrained encoder")
    parser.add_argument("--out", default=None, help="default: RUN_DIR/lidar_retention.json")
    args = parser.parse_args(argv)
    if args.train_rows < 2:
        parser.error(f"--train-rows {args.train_rows} must be >= 2")
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    result = retention_run(args.run_dir, args.checkpoint, args.train_rows, args.seed)
    out = Path(args.out) if args.out else Path(args.run_dir) / "lidar_retention.json"
    atomic_write_json(out, result)
    print("\n".join(summary_lines(result)) + f"\nwritten to {out}")


if __name__ == "__main__":
    main()
