"""Where is the turn lost? A linear probe of the fused context beside what the heads make of it.

``mammoth-probe RUN_DIR`` loads a run's checkpoint and data config, encodes goal-masked contexts (every
available sensor, as exploration drives) of training and held-out samples, and reports for the label's turn
(the last waypoint's lateral offset):

* ``ridge``: a ridge readout fitted on the *training* contexts (standardised with their statistics), scored
  on the held-out worlds: how much of the turn the context carries, linearly, where nothing was memorised;
* ``chosen`` / ``mean``: the correlation of the diffusion head's chosen sample and of its samples' mean;
* ``plan``: the training-only plan head's, where the run has one;
* ``mlp``: a small MLP readout of the same contexts (does the context carry the turn non-linearly?);
* ``geometry``: the reference of :mod:`mammoth.evaluation.scan_geometry`, ridge and MLP readouts of
  hand-made scan features (nearest obstacle per sector) of the same samples, from the current scan and
  from the whole context window: what a LiDAR encoder could hand the heads without learning anything.

A context that carries the turn (ridge r well above 0) while the heads' r stays near 0 says the heads do not
read it; a ridge r near 0 says the encoders or the fusion never got it. The untrained policy of the same
architecture (``--untrained``) is the floor of the ridge figure: random features fitted on a few hundred
samples overfit the training worlds and score about 0 on held-out ones. Writes ``RUN_DIR/context_probe.json``.
"""

from __future__ import annotations

import argparse
import json
import logging
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import torch
from tqdm import tqdm

from mammoth.evaluation.scan_geometry import GeometrySettings, batch_geometry, current_scan_columns
from mammoth.training.callbacks import atomic_write_text
from mammoth.training.metrics import side_agreement
from mammoth.training.run_dir import load_run

log = logging.getLogger(__name__)


def pearson(a: torch.Tensor, b: torch.Tensor) -> float:
    """Pearson correlation of two 1-D tensors (0 when either is constant)."""
    a, b = a.double() - a.double().mean(), b.double() - b.double().mean()
    denom = float(a.norm() * b.norm())
    return float((a * b).sum()) / denom if denom > 0 else 0.0


def ridge_probe(x_train: torch.Tensor, y_train: torch.Tensor, x_val: torch.Tensor, y_val: torch.Tensor,
                lam: float) -> dict[str, float]:
    """Ridge regression of ``y`` on ``x`` (features standardised with the training statistics, plus a bias),
    fitted on the training rows: its correlation with the labels on the training and the held-out rows."""
    if lam <= 0:
        raise ValueError(f"ridge penalty {lam} must be > 0")
    mu, sd = x_train.mean(0), x_train.std(0).clamp_min(1e-6)

    def design(x: torch.Tensor) -> torch.Tensor:
        return torch.cat([(x.double() - mu.double()) / sd.double(), torch.ones(x.shape[0], 1, dtype=torch.double)], 1)

    a = design(x_train)
    w = torch.linalg.solve(a.T @ a + lam * torch.eye(a.shape[1], dtype=torch.double), a.T @ y_train.double())
    return {"train_r": pearson(a @ w, y_train), "val_r": pearson(design(x_val) @ w, y_val)}


@dataclass(frozen=True)
class MLPSettings:
    """The non-linear readout: one hidden GELU layer with dropout, AdamW, a fixed number of epochs (no early
    stopping on the held-out rows, which would fit them)."""

    hidden: int = 128
    dropout: float = 0.2
    epochs: int = 40
    batch_size: int = 128
    lr: float = 1e-3
    weight_decay: float = 1e-2
    seed: int = 0


def mlp_probe(x_train: torch.Tensor, y_train: torch.Tensor, x_val: torch.Tensor, y_val: torch.Tensor,
              settings: MLPSettings = MLPSettings()) -> dict[str, float]:
    """An MLP regression of ``y`` on ``x`` (features standardised with the training statistics) fitted on
    the training rows: its correlation with the labels on the training and the held-out rows."""
    s = settings
    mu, sd = x_train.float().mean(0), x_train.float().std(0).clamp_min(1e-6)
    xt, xv = (x_train.float() - mu) / sd, (x_val.float() - mu) / sd
    y_mu, y_sd = y_train.float().mean(), y_train.float().std().clamp_min(1e-6)
    yt = (y_train.float() - y_mu) / y_sd
    g = torch.Generator().manual_seed(s.seed)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(s.seed)
        net = torch.nn.Sequential(torch.nn.Linear(xt.shape[1], s.hidden), torch.nn.GELU(), torch.nn.Dropout(s.dropout),
                                  torch.nn.Linear(s.hidden, 1))
        opt = torch.optim.AdamW(net.parameters(), lr=s.lr, weight_decay=s.weight_decay)
        with torch.enable_grad():
            for _ in range(s.epochs):
                net.train()
                for idx in torch.randperm(xt.shape[0], generator=g).split(s.batch_size):
                    loss = torch.nn.functional.mse_loss(net(xt[idx]).squeeze(-1), yt[idx])
                    opt.zero_grad()
                    loss.backward()
                    opt.step()
        net.eval()
        return {"train_r": pearson(net(xt).squeeze(-1).detach(), y_train),
                "val_r": pearson(net(xv).squeeze(-1).detach(), y_val)}


def readouts(train_x: torch.Tensor, train_y: torch.Tensor, val_x: torch.Tensor, val_y: torch.Tensor,
             lambdas: Sequence[float], mlp: MLPSettings) -> dict[str, Any]:
    """Ridge at each penalty and the MLP, fitted on the training rows, scored on both."""
    return {"ridge": {f"{lam:g}": ridge_probe(train_x, train_y, val_x, val_y, lam) for lam in lambdas},
            "mlp": mlp_probe(train_x, train_y, val_x, val_y, mlp)}


@torch.no_grad()
def collect(module: Any, policy: Any, loader: Any, max_batches: int | None, seed: int = 0,
            desc: str = "probe", modalities: Sequence[str] | None = None,
            geometry: GeometrySettings | None = GeometrySettings()) -> dict[str, torch.Tensor]:
    """Goal-masked contexts ``ctx [N, D]`` and the lateral end of the label and of each head's output
    (``label``, ``chosen``, ``mean``, ``plan`` where the module has a plan head) for samples with a valid action,
    and (unless ``geometry`` is None) their scan features ``geo`` (:func:`~mammoth.evaluation.scan_geometry.batch_geometry`).
    ``modalities``: keep only these sensors (default: every available one, as exploration drives)."""
    rows_kept = None
    if modalities is not None:
        unknown = [m for m in modalities if m not in policy.modalities]
        if unknown or not modalities:
            raise ValueError(f"probe modalities {list(modalities)}: this policy has {policy.modalities}")
        rows_kept = policy.subset_rows(list(modalities))
    rows: dict[str, list[torch.Tensor]] = {k: [] for k in ("ctx", "label", "chosen", "mean", "plan", "geo")}
    total = len(loader) if max_batches is None else min(len(loader), max_batches)
    for i, batch in enumerate(tqdm(loader, total=total, desc=desc, leave=False)):
        if i >= total:
            break
        valid = batch["action_valid"]
        if not bool(valid.any()):
            continue
        keep = policy.availability(batch)
        if rows_kept is not None:
            keep = keep & rows_kept.to(keep.device)
        fused = policy.condition(batch, keep, torch.zeros_like(batch["goal_available"]))
        scale = module._action_scale(batch)
        pred = policy.predict_from_context(fused, module.num_samples, generator=torch.Generator().manual_seed(seed + i),
                                           action_scale=scale)
        rows["ctx"].append(fused.context[valid].float())
        rows["label"].append(batch["waypoints"][valid][:, -1, 1].float())
        rows["chosen"].append(pred.chosen[valid][:, -1, 1].float())
        rows["mean"].append(pred.trajectories[valid][:, :, -1, 1].float().mean(1))
        if geometry is not None and "lidar" in policy.modalities:
            rows["geo"].append(batch_geometry(batch, policy.context, geometry)[valid])
        if module.plan_head is not None:
            z = module.plan_head(fused.context).view(valid.shape[0], policy.horizon, policy.codec.dim)
            rows["plan"].append(policy.codec.decode(z, scale)[0][valid][:, -1, 1].float())
    if not rows["ctx"]:
        raise ValueError(f"{desc}: no sample with a valid action in {total} batches")
    return {k: torch.cat(v) for k, v in rows.items() if v}


def probe_run(run_dir: str | Path, checkpoint: str | Path | None = None, train_batches: int = 100,
              lambdas: Sequence[float] = (1.0, 10.0, 100.0), weights: str = "ema", untrained: bool = False,
              turn_threshold_m: float = 0.3, modalities: Sequence[str] | None = None,
              geometry: GeometrySettings | None = GeometrySettings(), mlp: MLPSettings = MLPSettings()) -> dict[str, Any]:
    """Probe one training run (its config, :func:`~mammoth.training.run_dir.run_config_path`, and checkpoint,
    default ``checkpoints/last.ckpt``);
    ``modalities`` keeps only those sensors in every context (default: all available); ``geometry`` None
    skips the scan-geometry reference."""
    run = Path(run_dir)
    module, policy, datamodule, ckpt = load_run(run, checkpoint, weights, untrained)
    train = collect(module, policy, datamodule.train_dataloader(), train_batches, desc="probe train",
                    modalities=modalities, geometry=geometry)
    val = collect(module, policy, datamodule.val_dataloader(), None, desc="probe val", modalities=modalities,
                  geometry=geometry)
    turning = val["label"].abs() > turn_threshold_m
    heads = {}
    for name in ("chosen", "mean", "plan"):
        if name in val:
            side = side_agreement(val[name], val["label"], turn_threshold_m)
            heads[name] = {"val_r": pearson(val[name], val["label"]), "train_r": pearson(train[name], train["label"]),
                           "val_turn_agreement": float(side.mean()) if side.numel() else None,
                           "val_std_m": float(val[name].std())}
    return {
        "run": str(run), "checkpoint": None if untrained else str(ckpt), "weights": "untrained" if untrained else weights,
        "modalities": list(modalities) if modalities is not None else "all available",
        "samples": {"train": int(train["label"].numel()), "val": int(val["label"].numel()),
                    "val_turning": int(turning.sum())},
        "label_std_m": {"train": float(train["label"].std()), "val": float(val["label"].std())},
        **readouts(train["ctx"], train["label"], val["ctx"], val["label"], lambdas, mlp),
        "heads": heads,
        "geometry": geometry_reference(train, val, policy.context, geometry, lambdas, mlp) if "geo" in train else None,
    }


def geometry_reference(train: Mapping[str, torch.Tensor], val: Mapping[str, torch.Tensor], context: int,
                       geometry: GeometrySettings, lambdas: Sequence[float], mlp: MLPSettings) -> dict[str, Any]:
    """Readouts of the scan features: the current scan + speed, and the whole context window + speed."""
    cur = current_scan_columns(context, geometry)
    return {"settings": asdict(geometry),
            "current_scan": readouts(train["geo"][:, cur], train["label"], val["geo"][:, cur], val["label"], lambdas, mlp),
            "context": readouts(train["geo"], train["label"], val["geo"], val["label"], lambdas, mlp)}


def main(argv: list[str] | None = None) -> None:
    """Entry point of ``mammoth-probe``."""
    parser = argparse.ArgumentParser(prog="mammoth-probe", description=__doc__.split("\n\n")[0])
    parser.add_argument("run_dir", help="a train.py run directory (holds config.yaml and checkpoints/)")
    parser.add_argument("--checkpoint", default=None, help="default: RUN_DIR/checkpoints/last.ckpt")
    parser.add_argument("--train-batches", type=int, default=100, help="training batches whose contexts fit the ridge")
    parser.add_argument("--weights", choices=("ema", "live"), default="ema")
    parser.add_argument("--untrained", action="store_true", help="the same architecture at its initialisation")
    parser.add_argument("--modalities", default=None,
                        help="comma-separated sensors to keep, e.g. lidar,velocity (default: every available one)")
    parser.add_argument("--no-geometry", action="store_true", help="skip the scan-geometry reference")
    parser.add_argument("--mlp-epochs", type=int, default=MLPSettings.epochs, help="epochs of the MLP readouts")
    parser.add_argument("--out", default=None, help="default: RUN_DIR/context_probe[_untrained][_<sensors>].json")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    modalities = [m.strip() for m in args.modalities.split(",") if m.strip()] if args.modalities else None
    result = probe_run(args.run_dir, args.checkpoint, args.train_batches, weights=args.weights, untrained=args.untrained,
                       modalities=modalities, geometry=None if args.no_geometry else GeometrySettings(),
                       mlp=MLPSettings(epochs=args.mlp_epochs))
    name = "context_probe" + ("_untrained" if args.untrained else "") + ("_" + "_".join(modalities) if modalities else "")
    out = Path(args.out) if args.out else Path(args.run_dir) / f"{name}.json"
    atomic_write_text(out, json.dumps(result, indent=2))
    print(summary_line(result) + f"\nwritten to {out}")


def _readout_text(r: Mapping[str, Any]) -> str:
    ridge = " / ".join(f"{v['val_r']:.3f}" for v in r["ridge"].values())
    return f"ridge (penalty {' / '.join(r['ridge'])}) {ridge}, MLP {r['mlp']['val_r']:.3f}"


def summary_line(result: Mapping[str, Any]) -> str:
    """The held-out figures of a :func:`probe_run` result in one line per reference."""
    heads = ", ".join(f"{k} {v['val_r']:.3f}" for k, v in result["heads"].items())
    lines = [f"held-out turn r ({result['samples']['val']} samples, {result['samples']['val_turning']} turning): "
             f"context {_readout_text(result)}; heads {heads}"]
    geo = result.get("geometry")
    if geo:
        lines.append(f"scan geometry reference: current scan {_readout_text(geo['current_scan'])}; "
                     f"context window {_readout_text(geo['context'])}")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
